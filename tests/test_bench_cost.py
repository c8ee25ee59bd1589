"""benchmarks/bench_cost.py (the cost model's calibration) runs in its short mode (never rots)."""

import json
import subprocess
import sys
from pathlib import Path

from ehopt.runplan import STEP_COST_S

ROOT = Path(__file__).resolve().parents[1]


def test_cost_benchmark_short(tmp_path):
    subprocess.run([sys.executable, str(ROOT / "benchmarks" / "bench_cost.py"), "--short",
                    "--out", str(tmp_path)], check=True, capture_output=True, text=True,
                   timeout=600)
    data = json.loads((tmp_path / "cost_benchmark.json").read_text())
    assert data["short"] is True
    rows = {(r["controller"], r["engine"]): r for r in data["rows"]}
    assert set(rows) == {("pid", "single"), ("pid", "batch")}
    for r in rows.values():  # figures, not timings: the fit is there and finite
        assert r["s_per_step_run"] >= 0 and r["s_per_run"] >= 0
        assert r["runplan_step"] == STEP_COST_S[("pid", "ideal", r["engine"])]
    assert rows[("pid", "batch")]["runs"] == 64
    ident = data["identify"]["no_fields"]  # the identify case's first step, on tiny logs
    assert [p["rows"] for p in ident["points"]] == [301, 601]
    assert all(p["iterations"] >= 1 for p in ident["points"]) and ident["s_per_row_step"] >= 0
