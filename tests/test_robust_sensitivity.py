"""Issue 13 point 6 (studies/robust_sensitivity.py) and point 4's study, in their short modes;
the Morris elementary effects against functions whose effects are known."""

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


def _module():
    spec = importlib.util.spec_from_file_location("robust_sensitivity",
                                                  ROOT / "studies" / "robust_sensitivity.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_morris_trajectories_stay_on_the_grid_and_move_one_factor_per_step():
    m = _module()
    pts, order, steps = m.morris_trajectories(5, 7, np.random.default_rng(1))
    assert pts.shape == (7, 6, 5)
    grid = np.arange(4) / 3
    assert np.all(np.isclose(pts[..., None], grid).any(axis=-1))
    moved = np.abs(np.diff(pts, axis=1)) > 1e-12
    assert np.all(moved.sum(axis=2) == 1)  # one factor per step
    assert np.all(np.sort(order, axis=1) == np.arange(5))  # each factor once per trajectory
    assert np.allclose(np.abs(steps), 2 / 3)


def test_morris_indices_of_a_linear_and_an_interacting_function():
    m = _module()
    a = np.array([3.0, -2.0, 0.0, 0.5])
    pts, order, steps = m.morris_trajectories(4, 10, np.random.default_rng(2))
    lin = m.morris_indices(pts @ a, order, steps, 4)
    assert np.allclose(lin["mu"], a) and np.allclose(lin["mu_star"], np.abs(a))
    assert np.allclose(lin["sigma"], 0)
    inter = m.morris_indices(pts[..., 0] * pts[..., 1], order, steps, 4)
    assert inter["sigma"][0] > 0 and inter["sigma"][1] > 0  # x0 x1: effects depend on the other
    assert np.allclose(inter["mu_star"][2:], 0)


def test_robust_sensitivity_study_short(tmp_path):
    gains = tmp_path / "g.toml"
    gains.write_text((ROOT / "studies" / "rig_start_gains.toml").read_text())
    subprocess.run([sys.executable, str(ROOT / "studies" / "robust_sensitivity.py"),
                    str(tmp_path / "out"), "--short", "--robust-gains", str(gains)],
                   check=True, capture_output=True, text=True, timeout=600)
    data = json.loads((tmp_path / "out" / "robust_sensitivity.json").read_text())
    assert set(data["gain_sets"]) == {"nominal-tuned", "robust-tuned"}
    res = data["gain_sets"]["nominal-tuned"]
    # 1 nominal + 3 factors x 2 levels, on both scenarios
    assert len(res["oat"]) == 2 * 7 and {r["scenario"] for r in res["oat"]} == {
        "low-speed", "high-speed"}
    for name in ("low-speed", "high-speed"):
        m = res["morris"][name]
        assert m["runs"] == 2 * 4 and [f["factor"] for f in m["factors"]] == data["factors"]
    # the same gains in both sets: the same numbers (common random numbers, same plants)
    assert res == data["gain_sets"]["robust-tuned"]
    # spool gain +20 % makes the start gains' linearised loop unstable, and its run fails
    row = next(r for r in res["oat"] if r["factor"] == "spool_gain" and r["change"] > 0
               and r["scenario"] == "high-speed")
    assert row["spectral_abscissa"] > 0 and row["status"] == "failed"
    nominal = next(r for r in res["oat"] if r["factor"] == "nominal")
    assert nominal["spectral_abscissa"] < 0 and nominal["status"] == "ok"
    assert (tmp_path / "out" / "robust_sensitivity.png").stat().st_size > 1000
    assert "| high-speed | spool_gain |" in (tmp_path / "out" / "robust_sensitivity.md").read_text()


@pytest.mark.slow  # fine-step rig runs of 5 plants x 2 scenarios and 2 proofs (about 1 min)
def test_box_certificate_study_short(tmp_path, capsys):
    subprocess.run([sys.executable, str(ROOT / "studies" / "box_certificate.py"),
                    str(tmp_path / "out"), "--short"],
                   check=True, capture_output=True, text=True, timeout=600)
    data = json.loads((tmp_path / "out" / "box_certificate.json").read_text())
    rows = {(r["box"], r["scenario"]): r for r in data["rows"]}
    for s in ("low-speed", "high-speed"):
        assert rows[("nominal", s)]["status"] == "certified"
        assert rows[("mass-20", s)]["status"] == "certified"
        assert rows[("mass-20", s)]["bound_m"] > rows[("nominal", s)]["bound_m"]
    from ehopt.cli import main

    assert main(["verify", str(tmp_path / "out" / "mass-20" / "claims")]) == 0
