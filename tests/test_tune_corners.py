"""The robust analysis' corners (issue 13 point 2): one sensitivity fit per constraint, so the
corner that is unfavourable for |u| is tried even when the tracking error dominates the combined
score and points the other way. A fake plant runner with synthetic figures (no simulation)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from ehopt.robust.spreads import SpreadSet
from ehopt.tune import TuningProblem
from ehopt.tune.robust import (
    FAILED_SCORE,
    Uncertainty,
    _corners,
    analyse,
    constraint_names,
    constraint_scores,
    corner_set,
)

SPREADS = SpreadSet.uniform(0.2).merged(SpreadSet.from_dict(
    {"valve_bandwidth": 0.2, "noise_position": 0.5, "noise_pressure": 0.5}))
N = len(SPREADS.spreads)
E_SLOPE = 0.02 * np.ones(N)
"""log(max|e1| / bound) per standard draw: every parameter up makes the error (slightly) worse."""
U_SLOPE = -0.08 * np.ones(N)
"""log(max|u| / u_lim): every parameter down asks for more input, at a steeper rate."""
E0, U0 = 0.8, 0.5
"""Normalised error and input at the nominal plant: the error dominates the combined score."""


class FakeRunner:
    """A :class:`ehopt.tune.robust.PlantRunner` whose figures are smooth functions of ``z``:
    ``e = E0 exp(E_SLOPE z) bound``, ``u = U0 exp(U_SLOPE z) u_lim`` (both scenarios alike)."""

    def __init__(self, problem, fail=None, e0=E0, u0=U0):
        self.problem, self.fail, self.e0, self.u0 = problem, fail, e0, u0
        self.ulim = problem.u_margin * problem.plant.input_limit
        self.runs = 0

    def _row(self, z, name):
        z = np.asarray(z, float)
        ok = self.fail is None or not self.fail(z)
        return {"max_abs_error_m": float(self.e0 * np.exp(E_SLOPE @ z) * self.problem.bound),
                "max_abs_u": float(self.u0 * np.exp(U_SLOPE @ z) * self.ulim), "rms_du_dt": 1.0,
                "status": "ok" if ok else "failed", "message": "" if ok else "pressure",
                "scenario": name}

    def montecarlo(self, gains, n, seed, progress=False):
        out = []
        for scen in self.problem.scenarios:
            rows = [self._row(SPREADS.draws(seed, i), scen.name) for i in range(n)]
            out.append(SimpleNamespace(
                metrics={k: np.array([r[k] for r in rows])
                         for k in ("max_abs_error_m", "max_abs_u", "rms_du_dt")},
                status=[r["status"] for r in rows], message=[r["message"] for r in rows],
                spec=SimpleNamespace(scenario=scen)))
        return out

    def run(self, gains, plants):
        self.runs += len(plants)
        return [[self._row(p.z, s.name) for s in self.problem.scenarios] for p in plants]


@pytest.fixture(scope="module")
def problem():
    return TuningProblem.create("rbfsmeso-corrected", bound=1e-3, duration=0.1)


def _analysis(problem, **kw):
    unc = Uncertainty(SPREADS, samples=64, seed=3, **kw)
    runner = FakeRunner(problem)
    return analyse(problem, unc, None, 0, runner), runner


def test_combined_fit_misses_the_input_corner_the_per_constraint_fit_finds(problem):
    an, _ = _analysis(problem)
    uniform = np.ones(N, bool)
    u_corner = tuple(np.sign(U_SLOPE))  # every parameter at its low end
    # the Monte Carlo alone finds no violator, and the combined score's fit points to the
    # error's corner (the old analysis' only corners), where nothing is violated either
    samples = [i for i, p in enumerate(an.plants) if p.source == "sample"]
    assert max(an.scores[i] for i in samples) < 1.0
    old = {tuple(c) for c in corner_set([np.array(an.sensitivity)], uniform)}
    assert u_corner not in old and tuple(np.sign(E_SLOPE)) in old
    runner = FakeRunner(problem)
    from ehopt.tune.robust import Plant

    old_rows = runner.run(None, [Plant(c, 0, "corner") for c in old])
    assert constraint_scores(problem, old_rows).max() < 1.0
    # the fit per constraint has the signs of the synthetic slopes
    sens = an.sensitivity_by_constraint
    assert set(sens) == set(constraint_names(problem)) == set(an.constraints)
    for name, slope in sens.items():
        want = E_SLOPE if name.startswith("max |e1|") else U_SLOPE
        assert np.allclose(list(slope.values()), want, atol=1e-6)
    # and the new analysis tries the |u| corner and reports it as a violator, bound by |u|
    hits = [i for i in an.violators() if an.plants[i].z == u_corner]
    assert hits, [an.plants[i].z for i in an.violators()]
    i = hits[0]
    assert an.plants[i].source == "corner"
    assert an.scores[i] == pytest.approx(U0 * np.exp(-U_SLOPE.sum()))
    assert an.binding(i).startswith("max |u|")


def test_corners_are_tried_without_refinement_and_are_in_the_box_and_distinct(problem):
    an, runner = _analysis(problem, refine=0)
    corners = [p.z for p in an.plants if p.source == "corner"]
    assert corners and runner.runs == len(corners)  # no pattern search, the corners still run
    assert len(set(corners)) == len(corners)
    assert all(set(z) <= {-1.0, 0.0, 1.0} and any(z) for z in corners)
    assert not [p for p in an.plants if p.source == "refined"]
    assert len({(p.z, p.noise_seed) for p in an.plants}) == len(an.plants)


@pytest.mark.parametrize("e0, u0, slope", [(E0, U0, E_SLOPE), (0.2, 0.9, U_SLOPE)])
def test_pattern_search_follows_the_binding_constraint(problem, e0, u0, slope):
    unc = Uncertainty(SPREADS, samples=64, seed=3, refine=1)
    an = analyse(problem, unc, None, 0, FakeRunner(problem, e0=e0, u0=u0))
    samples = [i for i, p in enumerate(an.plants) if p.source == "sample"]
    worst = an.plants[max(samples, key=lambda i: an.scores[i])]
    refined = [p for p in an.plants if p.source == "refined"]
    # the first move of the worst sample: a step along the sign of its binding constraint's fit
    step = np.clip(np.array(worst.z) + 0.5 * np.sign(slope), -1.0, 1.0)
    assert refined and np.allclose(refined[0].z, step)
    assert all(-1.0 <= v <= 1.0 for p in refined for v in p.z)


def test_corner_set_dedupes_and_keeps_the_box():
    uniform = np.array([True, True, True, False])
    b1 = np.array([0.5, -0.1, 0.02, 0.9])  # the normal parameter stays nominal
    b2 = np.array([1.0, -0.3, 0.01, -2.0])  # same signs: the same full corner
    cs = corner_set([b1, b2, np.zeros(4), np.array([0.0, 0.0, 0.0, 1.0])], uniform)
    keys = [tuple(c) for c in cs]
    assert len(keys) == len(set(keys))
    assert (1.0, -1.0, 1.0, 0.0) in keys and (1.0, 0.0, 0.0, 0.0) in keys
    assert (1.0, -1.0, 0.0, 0.0) in keys  # b2's large-slopes corner
    assert all(np.all(np.abs(c) <= 1.0) and c[3] == 0.0 and np.any(c) for c in cs)
    assert _corners(np.zeros(4), uniform) == []


def test_a_failed_run_counts_for_both_constraints_of_its_scenario(problem):
    ok = {"status": "ok", "max_abs_error_m": 5e-4, "max_abs_u": 4.0, "scenario": "low-speed"}
    bad = {"status": "failed", "max_abs_error_m": 0.0, "max_abs_u": 0.0,
           "scenario": "high-speed"}
    s = constraint_scores(problem, [[ok, bad]])
    names = constraint_names(problem)
    assert names == ["max |e1| (low-speed)", "max |u| (low-speed)",
                     "max |e1| (high-speed)", "max |u| (high-speed)"]
    ulim = problem.u_margin * problem.plant.input_limit
    assert s[0].tolist() == pytest.approx([0.5, 4.0 / ulim, FAILED_SCORE, FAILED_SCORE])


def test_a_failed_corner_is_a_violator(problem):
    unc = Uncertainty(SPREADS, samples=64, seed=3, refine=0)
    runner = FakeRunner(problem, fail=lambda z: bool(np.all(z == -1.0)))
    an = analyse(problem, unc, None, 0, runner)
    i = an.violators()[0]
    assert an.scores[i] == FAILED_SCORE and an.plants[i].z == tuple(-np.ones(N))


def test_adaptation_scale_search_keeps_the_largest_scale_that_passes(problem):
    """A fake evaluator: |u| grows with the learning (gamma_g), the error as it shrinks."""
    from dataclasses import replace as dc_replace

    from ehopt.controllers.adaptive import AdaptiveGains
    from ehopt.tune.adaptation import adaptation_names, removable, scale_adaptation
    from ehopt.tune.formulation import ScenarioEval

    g = AdaptiveGains(gamma_f2=10.0, gamma_g=300.0)
    ulim = problem.u_margin * problem.plant.input_limit

    def evaluator(gains, pb):
        learn = gains.gamma_g / 300.0
        return [ScenarioEval(s.name, "ok", "", problem.bound * (0.8 + 0.3 * (1 - learn) ** 4),
                             1.0, ulim * (0.9 + 0.15 * learn), problem.plant.return_pressure,
                             problem.plant.supply_pressure, 0.0) for s in pb.scenarios]

    working = [problem, dc_replace(problem)]
    found = scale_adaptation(working, g, evaluator)
    # 1: |u| 1.05 u_lim; 0.5: |u| 0.975, error 0.82 bound; both constraints hold from there
    assert found.scale == 0.5
    assert found.gains.gamma_f2 == pytest.approx(5.0) and found.gains.gamma_g == 150.0
    assert [t["scale"] for t in found.tries] == [1.0, 0.5]
    assert found.tries[0]["violations"][0].startswith("max |u|")
    assert "x0.5" in found.message and "\n" not in found.message
    d = found.to_dict()
    assert d["scale"] == 0.5 and d["gamma_g"] == 150.0
    # an error bound no scale meets: none kept, the gains unchanged
    tight = dc_replace(problem, bound=0.5 * problem.bound)
    none = scale_adaptation([tight], g, evaluator)
    assert none.scale is None and none.gains == g and len(none.tries) == 6
    assert adaptation_names(problem, g) == ("gamma_f2", "gamma_g")
    assert adaptation_names(problem, g.replace(gamma_f2=0.0, gamma_g=0.0)) == ()
    assert removable("max |u| (high-speed, plant 1)") and not removable("loop bandwidth")


def test_robust_loop_scales_the_adaptation_when_the_lmi_tune_cannot_remove_a_u_violator(
        monkeypatch):
    """The outer loop with its pieces faked (no simulation, no solve): round 1's analysis finds a
    corner where |u| is over the margin while gamma_g > 150; round 2's tune on the set is then
    infeasible on |u|, the loop scales the adaptation gains by 0.5 and tunes again, feasible."""
    from ehopt.controllers.adaptive import AdaptiveGains
    from ehopt.tune import outer
    from ehopt.tune.formulation import ScenarioEval
    from ehopt.tune.robust import Analysis, Plant
    from ehopt.tune.run import Infeasible
    from ehopt.tune.start import StartReport

    pb = TuningProblem.create("rbfsmeso-adaptive", bound=1e-3, duration=0.1,
                              start=AdaptiveGains(gamma_f2=10.0, gamma_g=300.0),
                              require_certificate=False)
    ulim = pb.u_margin * pb.plant.input_limit
    corner = tuple(-np.ones(N))

    def figures(g, plant_pb):
        hot = plant_pb.plant != pb.plant and g.gamma_g > 150.0  # the corner, learning fast
        return [ScenarioEval(s.name, "ok", "", 0.8e-3, 1.0, (1.05 if hot else 0.9) * ulim,
                             plant_pb.plant.return_pressure, plant_pb.plant.supply_pressure, 0.0)
                for s in plant_pb.scenarios]

    class FakeEvaluator:
        def __init__(self, problem):
            pass

        def __call__(self, g, plant_pb=None):
            return figures(g, plant_pb or pb)

    def fake_tune(current, method, working, **kw):
        evals = [figures(current.start, w) for w in working]
        out = SimpleNamespace(gains=current.start, working_after=evals, certified_bound_m=None,
                              certified_after=None, feasible=True)
        bad = [k for k, es in enumerate(evals) if es[1].max_abs_u > ulim]
        if bad:
            raise Infeasible((f"max |u| (high-speed, plant {bad[0]})", 10.0, ulim, "V"), out)
        return out

    def fake_analyse(problem, unc, gains, r, runner, progress=None):
        hot = gains.gamma_g > 150.0
        rows = [[{"scenario": s.name, "status": "ok", "max_abs_error_m": 0.8e-3,
                  "max_abs_u": (1.05 if hot and k == 1 else 0.9) * ulim}
                 for k, s in enumerate(problem.scenarios)]]
        S = constraint_scores(problem, rows)
        return Analysis([Plant(corner, 7, "corner")], S.max(axis=1), rows, [0.0] * N,
                        constraints=constraint_names(problem), by_constraint=S)

    monkeypatch.setattr(outer, "Evaluator", FakeEvaluator)
    monkeypatch.setattr(outer, "PlantRunner", lambda problem, unc: None)
    monkeypatch.setattr(outer, "tune", fake_tune)
    monkeypatch.setattr(outer, "analyse", fake_analyse)
    monkeypatch.setattr(outer, "set_start", lambda w, g, ev: (g, StartReport(False, 1.0, [],
                                                                             "as given")))
    monkeypatch.setattr(outer, "validate", lambda *a, **k: None)
    said = []
    unc = Uncertainty(SPREADS, samples=8, rounds=3)
    res = outer.robust_tune(pb, unc, report=lambda phase, msg: said.append(msg))
    assert res.gains.gamma_g == 150.0 and res.gains.gamma_f2 == pytest.approx(5.0)
    assert len(res.adaptation) == 1 and res.adaptation[0]["scale"] == 0.5
    assert res.adaptation[0]["binding_constraint"] == "max |u| (high-speed, plant 1)"
    assert [r["adaptation"] is not None for r in res.rounds] == [False, True]
    assert res.rounds[0]["worst"]["binding"] == "max |u| (high-speed)"
    assert res.rounds[1]["violators"] == 0
    assert res.rounds[0]["violators_by_constraint"] == {"max |u| (high-speed)": 1}
    assert res.rounds[0]["candidates_by_source"] == {"corner": 1}
    assert sum("adaptation gains x0.5" in m for m in said) == 1
    # without adaptation gains to scale, the same |u| violator ends the request (exit 1)
    pb0 = TuningProblem.create("rbfsmeso-adaptive", bound=1e-3, duration=0.1,
                               start=AdaptiveGains(gamma_f2=0.0, gamma_g=0.0),
                               require_certificate=False)
    hot = AdaptiveGains(gamma_g=300.0)
    monkeypatch.setattr(outer, "analyse", lambda problem, unc, gains, *a, **k: fake_analyse(
        problem, unc, hot, *a))

    def always_hot(current, method, working, **kw):
        from dataclasses import replace as dc_replace

        return fake_tune(dc_replace(current, start=hot) if len(working) > 1 else current,
                         method, working)

    monkeypatch.setattr(outer, "tune", always_hot)
    with pytest.raises(outer.RobustInfeasible) as err:
        outer.robust_tune(pb0, unc)
    assert err.value.binding[0] == "max |u| (high-speed, plant 1)"
    assert err.value.robust.adaptation == []


@pytest.mark.slow
@pytest.mark.parametrize("plant_file", ["adaptive-0.85mm-worst-plant.toml",
                                        "adaptive-1mm-10V-corner.toml"])
def test_the_corners_that_break_the_old_adaptive_gains_pass_with_the_tuned_ones(plant_file):
    """The real rig kernel (compiles the adaptive law): the 9.61 V and 10 V corners of
    docs/tuning.md, high speed, with the 1e-3 x default adaptation gains and with the halved ones
    the tune returns (docs/runs/issue13/adaptive-1mm-corners-gains.toml)."""
    from pathlib import Path

    from ehopt import Simulator, load_scenario
    from ehopt.controllers.gainsfile import controller_and_gains
    from ehopt.rig import load_params

    root = Path(__file__).resolve().parent.parent
    ps = load_params(root / "docs" / "runs" / "issue13" / plant_file)
    sim = Simulator("rbfsmeso-adaptive", dt=1e-4, rig=ps.rig)
    ulim = 0.95 * ps.plant.input_limit
    got = {}
    for name, gf in (("old", "studies/robust_adaptive_gains.toml"),
                     ("new", "docs/runs/issue13/adaptive-1mm-corners-gains.toml")):
        _, g = controller_and_gains("rbfsmeso-adaptive", str(root / gf))
        r = sim.run(ps.plant, g, load_scenario("high-speed"), nominal=ps.nominal, rig=ps.rig)
        assert r.status == "ok"
        got[name] = (r.metrics["max_abs_u"], r.metrics["max_abs_error_m"])
    assert got["old"][0] > ulim, got
    assert got["new"][0] < ulim and got["new"][1] < 1e-3, got


def test_adaptive_gains_study_reads_a_plant_file_as_its_box_point(tmp_path):
    """studies/adaptive_gains.py --plant-file: the 9.61 V plant of docs/tuning.md is the box
    corner with every parameter at its unfavourable end, with its own noise seed; a bad
    --noise-seeds exits 2 before any work."""
    import importlib.util
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    script = root / "studies" / "adaptive_gains.py"
    spec = importlib.util.spec_from_file_location("adaptive_gains_study", script)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    z, seed = mod.corner_of_file(root / "docs" / "runs" / "issue13" /
                                 "adaptive-0.85mm-worst-plant.toml", mod.spread_set())
    assert seed == 1728633870
    assert z == {"mass": -1.0, "viscous_damping": -1.0, "bulk_modulus": -1.0, "leakage": 1.0,
                 "spool_gain": -1.0, "supply_pressure": -1.0, "friction_amplitude": -1.0,
                 "valve_bandwidth": -1.0, "noise_position": -1.0, "noise_pressure": -1.0}
    bad = subprocess.run([sys.executable, str(script), str(tmp_path / "bad"), "--noise-seeds",
                          "1,x"], capture_output=True, text=True)
    assert bad.returncode == 2 and "--noise-seeds" in bad.stderr
    assert not (tmp_path / "bad").exists()


@pytest.mark.parametrize("refine", [0, 1, 3])
def test_the_cost_estimate_counts_every_plant_an_analysis_runs(problem, refine):
    from ehopt.tune.robust import candidates_max

    an, runner = _analysis(problem, refine=refine)
    n_scen = len(problem.scenarios)
    assert len(an.plants) <= candidates_max(an_unc := Uncertainty(SPREADS, samples=64, seed=3,
                                                                   refine=refine), n_scen)
    assert runner.runs + an_unc.samples == len(an.plants)
