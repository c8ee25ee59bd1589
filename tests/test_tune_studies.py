"""The tuning study and benchmark run in their short modes (ideal plant, 0.3-1 s, lmi)."""

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_tune_pareto_short(tmp_path):
    proc = subprocess.run([sys.executable, str(ROOT / "studies" / "tune_pareto.py"), "--short",
                           "--out", str(tmp_path)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    data = json.loads((tmp_path / "tune_pareto.json").read_text())
    front = data["fronts"][0]["points"]
    assert len(front) == 2 and all(p["feasible"] for p in front)
    assert all(p["dominated"] in (True, False) for p in front)  # the front is marked
    assert not all(p["dominated"] for p in front)
    assert all(p["certified_bound_m"] <= p["bound_m"] for p in front)
    assert {"paper, noise x1", "defaults, noise x1"} <= set(data["points"])
    assert (tmp_path / "pareto.png").stat().st_size > 0


def test_bench_tune_short(tmp_path):
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "bench_tune.py"), "--short",
                           "--out", str(tmp_path)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    data = json.loads((tmp_path / "bench_tune.json").read_text())
    run = data["runs"][0]
    assert run["exit"] == 0 and run["targets"]["target_ii"]
    assert run["command_wall_s"] > 0
