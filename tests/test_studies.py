"""Studies and the verification benchmark run in their short modes, so they never rot."""

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _run(script: str, *args: str, timeout: int = 600) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(ROOT / script), *args], check=True,
                          capture_output=True, text=True, timeout=timeout)


def test_calibration_study_short(tmp_path):
    _run("studies/calibrate_pid.py", "--out", str(tmp_path), "--short")
    report = json.loads((tmp_path / "pid_calibration.json").read_text())
    assert report["short"] is True
    for name in ("low-speed", "high-speed"):
        check = report["checks"][name]
        assert 1 / 1.5 <= check["ratio"] <= 1.5
        assert check["hydraulic_mode_max_real_per_s"] < 0  # no oscillation grows anywhere
    assert report["leakage_damping_per_s"] > report["velocity_gain_per_s"]
    assert (tmp_path / "pid_calibration_map.png").stat().st_size > 1000
    assert "friction amplitude" in (tmp_path / "pid_calibration.md").read_text()


def test_committed_claims_match_their_generator():
    proc = subprocess.run([sys.executable, str(ROOT / "studies" / "generate_claims.py"),
                           "--out", str(ROOT / "proofs"), "--check"], capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr


def test_claim_bounds_cover_the_eso_error_bound():
    from ehopt import load_scenario
    from ehopt.controllers import RBFSMESOGains
    from ehopt.observer import error_bound
    from ehopt.verify.claims import load_claim

    for name in ("low-speed", "high-speed"):
        claim = load_claim(ROOT / "proofs" / f"step1-{name}.toml")
        bound = error_bound(RBFSMESOGains().omega_e, load_scenario(name), 2000.0)
        assert claim.inputs["d1_tilde"][1] >= bound


def test_eso_error_bound_holds_in_simulation():
    from ehopt import PlantParams, Simulator, load_scenario
    from ehopt.observer import error_bound

    sim = Simulator("rbfsmeso-corrected", dt=1e-4)
    for name in ("low-speed", "high-speed"):
        sc = load_scenario(name)
        res = sim.run(PlantParams(), sim.loop.controller.default_gains(), sc)
        bound_N = 2000.0 * error_bound(2000.0, sc, 2000.0)
        assert abs(res["eso_error_N"]).max() <= bound_N


def test_verification_benchmark_short(tmp_path):
    _run("benchmarks/bench_verify.py", "--out", str(tmp_path), "--short")
    data = json.loads((tmp_path / "verify_benchmark.json").read_text())
    assert {r["claim"] for r in data["proofs"]} >= {"step1-paper-eq25", "combined-paper"}
    assert all(r["status"] == (r["expect"] or "certified") for r in data["proofs"])
    sizes = data["expression_size"]  # boxes/s against expression size (issue 14 point 7)
    assert [r["states"] for r in sizes] == [2, 4] and all(r["status"] == "certified"
                                                          for r in sizes)
    assert sizes[1]["instructions"] > sizes[0]["instructions"] > 0
    assert all(r["plain"]["status"] == r["filled"]["status"] == "certified"
               for r in data["narrow_frontier"])  # before and after issue 14 point 7, one run
    assert [r["status"] for r in data["dimensions"]] == ["certified"] * len(data["dimensions"])
    region = data["region"]
    assert region["certified"] <= region["true_level"] <= region["refuted"]
