"""Step-1 bounds certified over a parameter box (issue 13 point 4): ehopt.tune.certify."""

from __future__ import annotations

import copy
import json

import casadi as ca
import numpy as np
import pytest

from ehopt.cli import main
from ehopt.errors import InputError
from ehopt.params import PlantParams
from ehopt.plant import design_f1
from ehopt.robust.spreads import SpreadSet
from ehopt.tune import TuningProblem
from ehopt.tune.certify import (
    box_from_spread,
    box_inputs,
    certify,
    check_box,
    model_error_d1,
    signal_maxima,
    step1_claim,
    write_claims,
)
from ehopt.tune.formulation import Evaluator
from ehopt.verify.check import verify_claim
from ehopt.verify.claims import claim_from_dict
from ehopt.verify.identity import is_identically_zero

CTRL = "rbfsmeso-corrected"
M = PlantParams().mass
BOX = {"mass": (0.8 * M, 1.2 * M)}


@pytest.fixture(scope="module")
def setup():
    pr = TuningProblem.create(CTRL, scenarios=("high-speed",), bound=1e-3, duration=0.3)
    ev = Evaluator(pr)
    return pr, ev, ev(pr.start)


@pytest.fixture(scope="module")
def boxed(setup):
    pr, _, evals = setup
    return certify(pr, pr.start, evals, box=BOX)


def _verify(data):
    return verify_claim(claim_from_dict(copy.deepcopy(data)), "sound")


def test_without_box_the_claim_is_the_one_plant_claim(setup):
    pr, _, evals = setup
    (b,) = certify(pr, pr.start, evals)
    assert b.box is None and b.model_inputs == {}
    assert set(b.claim["inputs"]) == {"d1_tilde", "e3"}
    assert set(b.to_dict()) == {"scenario", "status", "bound_m", "d1_tilde_bound", "e3_bound",
                                "e3_source", "wall_s"}
    assert b.status == "certified"


def test_mass_box_claim_is_certified_and_its_reduction_proven(setup, boxed):
    pr, _, evals = setup
    (b,) = boxed
    (nominal,) = certify(pr, pr.start, evals)
    assert b.status == "certified", b.result.message
    assert b.claim["inputs"]["true_mass"] == [0.8 * M, 1.2 * M]
    assert b.model_inputs["acc_f"][1] > 0
    # the box costs something: the bound over every plant is above the one-plant bound
    assert b.bound_m > nominal.bound_m
    checks = b.result.problem.system.checks["error_dynamics"]
    assert checks["proven"] == ["e1'", "s1'", "d1_eff"] and checks["evidence_only"] == []
    assert checks["uncertain_parameters"] == ["mass"]
    assert b.plants_simulated == 3  # the nominal run and the two mass extremes
    d = b.to_dict()
    assert d["box"] == {"mass": [0.8 * M, 1.2 * M]} and "worst plants" in d["e3_source"]
    json.dumps(d)


# rig-like inputs (the rig preset's start gains: D ~ 2.3 m/s^2, E ~ 3000 N, acc_f ~ 4 m/s^2),
# where the mass term matters; the ideal plant's is 1 % of D
RIG_LIKE = {"D": 2.28, "E": 3000.0,
            "model": {"true_mass": (0.8 * M, 1.2 * M), "acc_f": (-4.1, 4.1)}}


def _rig_like_claim(model=RIG_LIKE["model"]):
    from ehopt.controllers import CorrectedGains
    from ehopt.records import read_toml

    G = CorrectedGains.from_dict(read_toml("studies/rig_start_gains.toml")["gains"])
    return step1_claim(CTRL, G, PlantParams(), RIG_LIKE["D"], RIG_LIKE["E"], model=model)


def test_box_too_wide_or_e3_too_large_for_the_level_is_not_certified():
    good = _rig_like_claim()
    assert _verify(good).status == "certified"
    wide = copy.deepcopy(good)  # the same level, a mass box it was not computed for
    wide["inputs"]["true_mass"] = [0.4 * M, 1.6 * M]
    assert _verify(wide).status == "refuted"
    big_e3 = copy.deepcopy(good)  # or an e3 above the E it was computed for
    big_e3["inputs"]["e3"] = [-1.5 * RIG_LIKE["E"], 1.5 * RIG_LIKE["E"]]
    assert _verify(big_e3).status == "refuted"


def test_claim_generated_at_the_nominal_mass_is_never_certified_on_the_box():
    good = _rig_like_claim()
    false = copy.deepcopy(good)  # the box's inputs, the level of the nominal-mass claim
    false["claim"]["level"] = _rig_like_claim(model={})["claim"]["level"]
    false["claim"]["expect"] = "refuted"
    res = _verify(false)
    assert res.status == "refuted"
    pt = res.counterexample["point"]
    assert abs(1 - pt["true_mass"] / M) * abs(pt["acc_f"]) > 0.1  # a plant off nominal


def test_ideal_plant_box_extremes_raise_e3(setup, boxed):
    pr, _, evals = setup
    (nominal,) = certify(pr, pr.start, evals)
    # E comes from the worst plants simulated: here the mass extremes, not the nominal run
    assert boxed[0].e3_bound >= nominal.e3_bound


def test_the_d1_decomposition_is_proven_and_a_wrong_one_is_not():
    v, pl, f, m, B, Af = (ca.SX.sym(n) for n in ("v", "pl", "f", "m", "B", "Af"))
    N = PlantParams().to_dict()
    N.update(mass=ca.SX.sym("m_n"), viscous_damping=ca.SX.sym("B_n"),
             friction_amplitude=ca.SX.sym("Af_n"))
    x3 = N["area"] * pl
    S = ca.tanh(v / N["friction_velocity"])
    acc = (x3 - B * v - Af * S + f) / m
    d1_eff = acc - (x3 / N["mass"] - design_f1(v, N))
    right = f / N["mass"] + (1 - m / N["mass"]) * acc + (
        (N["viscous_damping"] - B) * v + (N["friction_amplitude"] - Af) * S) / N["mass"]
    assert is_identically_zero(d1_eff - right)
    assert not is_identically_zero(d1_eff - (right - f / N["mass"] + f / m))  # f/m_t: wrong


def test_eso_error_on_an_off_nominal_plant_is_the_filtered_mass_term(setup):
    """The derivation, tested by simulation: on a light plant (m_t = 0.8 m) the ESO error minus
    the nominal run's (the load part G f/m, the same signal in both runs) is (1 - m_t/m) G v'
    with G = 1 - w^3/(s + w)^3, and it stays within the claim's bound of that term."""
    from scipy import signal

    pr, ev, _ = setup
    scen, w = pr.scenarios[0], pr.start.omega_e
    light = pr.plant.replace(mass=0.8 * M)
    runs = [ev.sim.run(pl, pr.start, scen, duration=1.0, nominal=pr.plant)
            for pl in (pr.plant, light)]
    err = [r["d1"] - r["d1_hat"] for r in runs]
    diff = err[1] - err[0]
    res, t = runs[1], runs[1].t
    v, pl = res["v"], res["p1"] - res["p2"]
    acc = (light.area * pl - light.viscous_damping * v + res["load"]
           - light.friction_amplitude * np.tanh(v / light.friction_velocity)) / light.mass
    G = signal.lti([1, 3 * w, 3 * w**2, 0], [1, 3 * w, 3 * w**2, w**3])
    _, predicted, _ = signal.lsim(G, acc, t)
    predicted = (1 - light.mass / M) * predicted
    scale = float(np.max(np.abs(diff)))
    assert scale > 0
    assert np.max(np.abs(diff - predicted)) <= 0.05 * scale
    # the claim's input (1.5 x the sampled min(2 sup|v'|, 3/w sup|v''|)) covers it; without the
    # 1.5 the sampled bound is tight here (within 0.1 %: the jerk is sampled at 1 ms)
    sig = signal_maxima(light, res, w)
    model = box_inputs({"mass": (0.8 * M, 0.8 * M)}, pr.plant, sig, w)
    assert 0.9 * model_error_d1(model, pr.plant) / 1.5 <= scale <= model_error_d1(model, pr.plant)


def test_written_claims_are_reproven_by_ehopt_verify(tmp_path, boxed, capsys):
    paths = write_claims(tmp_path / "claims", boxed)
    assert sorted(p.name for p in paths) == ["tune-step1-high-speed.cert.json",
                                             "tune-step1-high-speed.toml"]
    cert = json.loads(paths[1].read_text())
    assert cert["status"] == "certified" and cert["claim"]["hash"] == boxed[0].result.claim.hash
    assert cert["claim"]["file"] == "tune-step1-high-speed.toml"
    assert main(["verify", str(tmp_path / "claims")]) == 0
    assert "certified" in capsys.readouterr().out
    assert json.loads(paths[1].read_text())["claim"]["hash"] == cert["claim"]["hash"]


@pytest.mark.slow  # ehopt report runs the reproduction too: 86 s on the shared machine
def test_report_builds_from_the_written_claims(tmp_path, boxed, capsys):
    write_claims(tmp_path / "claims", boxed)
    out = tmp_path / "report"
    assert main(["report", "--out", str(out), "--proofs", str(tmp_path / "claims"),
                 "--duration", "0.2"]) == 0
    md = (out / "report.md").read_text()
    assert "tune-step1-high-speed | certified" in md and "parameter box" in md
    # the claim's own gains on the rig: not compared with the reproduction's default-gain runs
    row = next(x for x in md.splitlines() if x.startswith("| high-speed | tune-step1-high-speed"))
    assert "rbfsmeso" not in row and "own gains" in row
    assert (out / "certificates" / "tune-step1-high-speed.cert.json").exists()


def test_a_failed_plant_gives_no_bound_and_no_claim_file(tmp_path, setup, boxed):
    import dataclasses
    from types import SimpleNamespace

    pr, _, evals = setup
    light = pr.plant.replace(mass=0.8 * M)
    bad = SimpleNamespace(status="failed", message="pressure p1 fell below the return pressure")
    (b,) = certify(pr, pr.start, evals, box=BOX, extremes=False, runs=[[(light, bad)]])
    assert b.status == "simulation failed" and b.bound_m is None and b.result is None
    assert "mass = 1600" in b.e3_source and "return pressure" in b.e3_source

    failed = dataclasses.replace(boxed[0], status="simulation failed", bound_m=None, result=None,
                                 e3_source="1 plant(s) of the box failed in simulation")
    (note,) = write_claims(tmp_path, [failed])
    assert note.name.endswith(".not-checked.txt") and "failed" in note.read_text()
    assert not list(tmp_path.glob("*.toml"))


def test_box_input_errors_and_box_from_spread():
    P = PlantParams()
    with pytest.raises(InputError, match="box.area"):
        check_box({"area": (0.009, 0.011)}, P)
    with pytest.raises(InputError, match="box.mass"):
        check_box({"mass": (2200.0, 1800.0)}, P)
    with pytest.raises(InputError, match="box.mass"):
        check_box({"mass": "heavy"}, P)
    box = box_from_spread(SpreadSet.uniform(0.2), P)
    assert box["mass"] == pytest.approx((0.8 * M, 1.2 * M))
    assert set(box) == set(SpreadSet.uniform(0.2).parameters)
    assert check_box(box, P) == box


def test_step1_claim_with_pressure_fields_only_has_no_model_inputs():
    from ehopt.controllers import CorrectedGains

    data = step1_claim(CTRL, CorrectedGains(), PlantParams(), 0.1, 10.0, model={})
    assert set(data["inputs"]) == {"d1_tilde", "e3"}
