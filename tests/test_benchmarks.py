"""The simulation benchmark runs in short mode; its independent numpy model agrees with ehopt.

This is an accuracy check, not a timing test: wall times depend on the machine and its load and
are never asserted on.
"""

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

# the benchmark compares with python-control: looked up, not imported (~3 s at collection,
# paid by every pytest-xdist worker whether it runs this file or not)
pytestmark = pytest.mark.skipif(importlib.util.find_spec("control") is None,
                                reason="needs python-control")

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_simulation.py"


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    proc = subprocess.run([sys.executable, str(SCRIPT), "--short", "--out", str(out)],
                          check=True, timeout=300, capture_output=True, text=True)
    data = json.loads((out / "simulation_benchmark.json").read_text())
    return data, (out / "simulation_benchmark.md").read_text(), proc.stdout


def test_json_has_the_expected_keys(short_run):
    data, _, _ = short_run
    assert data["mode"] == "short"
    for key in ("date", "machine", "repeats", "pid", "rbfsmeso_corrected", "memory", "targets"):
        assert key in data
    for key in ("platform", "cpu_count", "python", "numpy", "scipy", "casadi", "control"):
        assert data["machine"][key]
    pid = data["pid"]
    assert pid["scenario"] == "high-speed" and pid["gains"] == {"kp": 1500.0, "ki": 10.0,
                                                               "kd": 0.0}
    for key in ("ehopt_rk4_dt1e-4", "ehopt_rk4_dt1e-5", "solve_ivp_lsoda_numpy",
                "solve_ivp_lsoda_casadi", "python_control_lsoda_numpy"):
        run = pid["runs"][key]
        assert run["wall_s"] > 0 and run["max_abs_dy_um"] is not None
    for key in ("ehopt_rk4_dt1e-4", "ehopt_rk4_dt1e-5"):
        assert pid["runs"][key]["status"] == "ok"
        assert {"compile_s", "setup_s", "setup_cached_s"} <= set(pid["runs"][key])
    assert "solve_ivp_lsoda_numpy/ehopt_rk4_dt1e-4" in pid["ratios"]
    assert "python_control_lsoda_numpy/ehopt_rk4_dt1e-4" in pid["ratios"]
    rbf = data["rbfsmeso_corrected"]
    assert rbf["states"] == 61 and rbf["duration_s"] == pytest.approx(1.0)
    assert {"ehopt_rk4_dt1e-4", "solve_ivp_lsoda_casadi"} <= set(rbf["runs"])
    mem = data["memory"]
    assert mem["pid_dt1e-5"]["status"] == "ok" and mem["pid_dt1e-5"]["peak_rss_mb"] > 0
    assert mem["import_only"]["peak_rss_mb"] > 0


def test_numpy_model_agrees_with_ehopt(short_run):
    data, _, _ = short_run
    check = data["pid"]["model_check"]
    assert data["pid"]["runs"]["solve_ivp_lsoda_numpy"]["status"] == 0
    assert check["numpy_vs_ehopt_max_abs_dy_um"] < 5.0
    assert check["reference_vs_ehopt_dt1e-5_max_abs_dy_um"] < 5.0
    assert data["pid"]["runs"]["ehopt_rk4_dt1e-4"]["max_abs_dy_um"] < 5.0
    # the right-hand sides agree pointwise along the reference trajectory (measured <= 4e-13
    # relative to each derivative's peak; a 1 % parameter error gives ~1e-2); the full 20-s
    # trajectory comparison is tests/test_accuracy.py
    rel = check["rhs_max_rel_diff"]
    assert len(rel) == 5, rel  # every state of the PID loop
    assert check["rhs_points"] > 1000
    assert all(value <= 1e-11 for value in rel.values()), rel


def test_the_hand_written_c_limit_computes_ehopt_s_trajectory(short_run):
    """The C limit of issue 17 is the same loop: every recorded value agrees (measured ~2e-13 of
    its scale; a 1 % parameter error gives ~1e-2); ratios are reported, never asserted."""
    data, markdown, _ = short_run
    lim = data["c_limit"]
    assert set(lim["runs"]) == {"1e-3", "1e-4"} and "The C limit" in markdown
    for r in lim["runs"].values():
        assert r["status"] == "ok" and len(r["max_rel_diff_by_column"]) == 11
        assert r["max_rel_diff"] < 1e-9, r["max_rel_diff_by_column"]
        assert r["c_wall_s"] > 0 and r["ehopt_over_c"] > 0


def test_markdown_is_written_and_printed(short_run):
    _, markdown, stdout = short_run
    assert "| Simulator |" in markdown and "rbfsmeso-corrected" in markdown
    assert markdown.strip() in stdout
