"""The Monte Carlo benchmark and the robustness studies run in their short modes (never rot).

Accuracy and structure checks only: wall times depend on the (shared) machine and are never
asserted on.
"""

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _run(script: str, out: Path) -> None:
    subprocess.run([sys.executable, str(ROOT / script), "--short", "--out", str(out)],
                   check=True, capture_output=True, text=True, timeout=600)


def test_montecarlo_benchmark_short(tmp_path):
    _run("benchmarks/bench_montecarlo.py", tmp_path)
    data = json.loads((tmp_path / "montecarlo_benchmark.json").read_text())
    assert data["mode"] == "short" and data["machine"]["cpu_count"] >= 1
    t = data["targets"]["pid"]
    assert t["n"] == 16 and t["failed"] == 0 and t["workers"] == 2
    assert [r["n"] for r in data["scaling_n"]] == [8, 16]
    assert [r["workers"] for r in data["scaling_workers"]] == [1, 2]
    # the same samples give the same worst case whatever the worker count
    w1, w2 = data["scaling_workers"]
    assert w1["max_abs_error_m_max"] == w2["max_abs_error_m_max"]
    assert "| pid |" in (tmp_path / "montecarlo_benchmark.md").read_text()


def test_rbf_adaptation_study_short(tmp_path):
    _run("studies/rbf_adaptation.py", tmp_path)
    data = json.loads((tmp_path / "rbf_adaptation.json").read_text())
    adaptive, ablation = data["rows"]
    assert adaptive["changes"] == {} and ablation["changes"] == {"gamma_f2": 0.0, "gamma_g": 0.0}
    share = data["network_share"]
    assert share["f2_network_rms_over_f2_hat_rms"] > 0  # the networks moved
    assert share["max_abs_error_m"] > 0
    # adaptation removes most of the worst-case error the frozen networks leave (0.95 measured
    # in short mode), recomputed from the two rows
    removed = 1 - adaptive["max_m"] / ablation["max_m"]
    assert share["worst_error_removed_by_adaptation"] == pytest.approx(removed, rel=1e-12)
    assert removed > 0.8
    assert adaptive["median_m"] < ablation["median_m"]
    assert (tmp_path / "rbf_adaptation.png").stat().st_size > 1000


def test_rig_effects_study_short(tmp_path):
    _run("studies/rig_effects.py", tmp_path)
    data = json.loads((tmp_path / "rig_effects.json").read_text())
    effects = {r["effect"] for r in data["effects"]}
    assert effects == {"ideal", "valve", "sampling"}
    assert all(r["status"] == "ok" for r in data["effects"])
    # each rig effect alone raises the error of the ideal loop (same controller and scenario)
    ideal = {(r["controller"], r["scenario"]): r["max_abs_error_m"] for r in data["effects"]
             if r["effect"] == "ideal"}
    worse = [r for r in data["effects"] if r["effect"] != "ideal"]
    assert len(worse) >= 2
    for r in worse:
        assert r["max_abs_error_m"] > ideal[(r["controller"], r["scenario"])], r["label"]
    assert {q["rig"] for q in data["spread_quantiles"]} == {"ideal", "preset"}
    assert (tmp_path / "rig_effects.png").stat().st_size > 1000


def test_adaptive_gains_short(tmp_path):
    """studies/adaptive_gains.py (issue 13 point 7) in its short mode: both scales on both plants
    and scenarios, the table written; a negative scale exits 2 before any work."""
    script = ROOT / "studies" / "adaptive_gains.py"
    bad = subprocess.run([sys.executable, str(script), str(tmp_path / "bad"), "--scales", "-1"],
                         capture_output=True, text=True)
    assert bad.returncode == 2 and "--scales" in bad.stderr and not (tmp_path / "bad").exists()
    subprocess.run([sys.executable, str(script), str(tmp_path / "out"), "--short"], check=True,
                   capture_output=True)
    data = json.loads((tmp_path / "out" / "adaptive_gains.json").read_text())
    assert [s["gamma_g"] for s in data["settings"]] == [0.0, 300.0]
    for s in data["settings"]:
        assert set(s["plants"]) == {"nominal", "low flow gain"}
        for per in s["plants"].values():
            assert set(per) == {"low-speed", "high-speed"}
            assert all(r["status"] == "ok" and r["max_abs_error_m"] > 0 for r in per.values())
    assert (tmp_path / "out" / "adaptive_gains.md").read_text().count("\n| ") == 3
