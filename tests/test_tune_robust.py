"""Robust ``ehopt tune`` (issue 13 points 1, 2, 3, 5, 8): bad input, the pieces of the outer
loop, the stabilising start, the API, and one short end-to-end run through the command."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from ehopt import PlantParams
from ehopt.cli import main
from ehopt.controllers import CorrectedGains
from ehopt.robust.spreads import SpreadSet
from ehopt.tune import Goals, InputLimit, Problem, TrackingError, TuningProblem
from ehopt.tune.formulation import designed_rates
from ehopt.tune.robust import (
    FAILED_SCORE,
    Plant,
    Uncertainty,
    analysis_seed,
    score_rows,
    validation_seed,
)
from ehopt.tune.start import ESO_RATIO, capped, slowed
from ehopt.tune.validation import epsilon

SHORT = ["--duration", "0.3", "--vary", "k1,c_e1,mu", "--max-iter", "1"]


@pytest.mark.parametrize("extra, field", [
    (["--spread", "1.2"], "spread.bulk_modulus.relative"),
    (["--spread", "0.2", "--validate", "0"], "--validate"),
    (["--spread", "0.2", "--samples", "3"], "--samples"),
    (["--validate", "10"], "--validate"),
    (["--spread", "0.2", "--method", "nlp"], "--method"),
    (["--spread", "-0.1"], "spread.bulk_modulus.relative"),
])
def test_bad_robust_input_is_one_line_exit_2_before_any_work(extra, field, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["tune", "--bound", "1e-3", "--out", str(out), *extra]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and field in err[0], err
    assert not out.exists()


def test_empty_and_non_positive_spread_files_exit_2(tmp_path, capsys):
    empty = tmp_path / "empty.toml"
    empty.write_text("[spread]\n")
    assert main(["tune", "--bound", "1e-3", "--spread-file", str(empty)]) == 2
    assert "--spread-file" in capsys.readouterr().err
    blank = tmp_path / "blank.toml"
    blank.write_text("")
    assert main(["tune", "--bound", "1e-3", "--spread-file", str(blank)]) == 2
    assert capsys.readouterr().err.count("\n") == 1
    neg = tmp_path / "neg.toml"  # a normal spread of 0.4 reaches -20 % of the mass at 3 sigma
    neg.write_text('[spread]\nmass = { relative = 0.4, distribution = "normal" }\n')
    assert main(["tune", "--bound", "1e-3", "--spread-file", str(neg)]) == 2
    assert "spread.mass" in capsys.readouterr().err


def test_box_points_are_the_montecarlo_plants():
    spreads = SpreadSet.uniform(0.2).merged(SpreadSet.from_dict({"valve_bandwidth": 0.2,
                                                                 "noise_pressure": 0.5}))
    from ehopt.rig import load_params

    pre = load_params("rig")
    for i in range(3):
        z = spreads.draws(7, i)
        seed = int(np.random.SeedSequence([7, i, 1]).generate_state(1)[0])
        plant, rig = Plant(tuple(z), seed).params(spreads, pre.plant, pre.rig)
        assert plant == spreads.sample(pre.plant, 7, i)
        assert rig == spreads.sample_rig(pre.rig, 7, i)
    lo = spreads.apply(pre.plant, -np.ones(len(spreads.spreads)))
    assert lo.mass == pytest.approx(0.8 * pre.plant.mass)


def test_validation_seed_is_never_a_tuning_seed_and_epsilon():
    for seed in range(20):
        used = {analysis_seed(seed, r) for r in range(64)} | {seed}
        assert validation_seed(seed) not in used
    assert epsilon(1000) == pytest.approx(math.log(1000) / 1000)
    assert epsilon(1000) == pytest.approx(0.006908, rel=1e-3)


def test_score_is_the_worst_normalised_violation():
    pb = TuningProblem.create("rbfsmeso-corrected", bound=1e-3, duration=0.1)
    ok = {"status": "ok", "max_abs_error_m": 5e-4, "max_abs_u": 4.0}
    big_u = {"status": "ok", "max_abs_error_m": 1e-4, "max_abs_u": 9.6}
    failed = {"status": "failed", "max_abs_error_m": 1e-5, "max_abs_u": 1.0}
    s = score_rows(pb, [[ok, ok], [ok, big_u], [ok, failed]])
    assert s[0] == pytest.approx(0.5)
    assert s[1] == pytest.approx(9.6 / 8.0)
    assert s[2] == FAILED_SCORE


def test_slowed_scales_every_designed_rate_by_the_factor():
    g = CorrectedGains()
    r0, r1 = designed_rates(g.to_dict()), designed_rates(slowed(g, 0.1).to_dict())
    for k in r0:
        assert r1[k] == pytest.approx(0.1 * r0[k])
    assert slowed(g, 0.1).omega_e == pytest.approx(0.1 * g.omega_e)
    assert slowed(g, 0.1).rho_s2 == pytest.approx(100 * g.rho_s2)


def test_goals_compose_and_refuse_a_field_set_twice():
    goals = TrackingError(1e-3) & InputLimit(0.7)
    assert goals.settings() == {"bound": 1e-3, "u_margin": 0.7}
    from ehopt.errors import InputError

    with pytest.raises(InputError):
        (goals & TrackingError(2e-3)).settings()
    pb = Problem(goals=goals, duration=0.1).tuning_problem()
    assert pb.bound == 1e-3 and pb.u_margin == 0.7
    with pytest.raises(InputError):
        Problem(goals=Goals((InputLimit(0.7),))).tuning_problem()  # no TrackingError


def test_uncertainty_checks_its_budget():
    from ehopt.errors import InputError

    with pytest.raises(InputError):
        Uncertainty(SpreadSet.uniform(0.2), validate=0)
    with pytest.raises(InputError):
        Uncertainty(SpreadSet())


@pytest.mark.slow
def test_model_union_is_the_worst_case_over_its_plants():
    from dataclasses import replace

    from ehopt.rig import load_params
    from ehopt.tune.bounds import peak_bound
    from ehopt.tune.formulation import Evaluator
    from ehopt.tune.linear import build_linear_model
    from ehopt.tune.models import ModelSet, ModelUnion
    from ehopt.tune.start import slowed as slow

    pre = load_params("rig")
    pb = TuningProblem.create("rbfsmeso-corrected", bound=1e-3, plant=pre.plant, rig=pre.rig,
                              duration=0.3, scenarios=("high-speed",))
    g = slow(pb.start, 0.02)
    pb = replace(pb, start=g)
    other = pb.at(pre.plant.replace(mass=0.8 * pre.plant.mass, spool_gain=8e-5), pre.rig)
    assert other.nominal == pre.plant and other.model == pre.plant
    ev, lm = Evaluator(pb), build_linear_model(pb.controller, pb.rig)
    sets = [ModelSet(q, ev(g, q), lm) for q in (pb, other)]
    parts = [peak_bound(s(g))[0] for s in sets]
    union = ModelUnion(sets)(g)
    assert len(union.A) == sum(len(s(g).A) for s in sets)
    assert peak_bound(union)[0] == pytest.approx(max(parts), rel=1e-6)


@pytest.mark.slow
def test_robust_cli_end_to_end_short(tmp_path, capsys):
    """Rig preset, 0.3 s, 16 samples, 2 rounds, 16 validation plants: every output of a robust
    run and the validation's worst plant re-running to its figure (a few minutes under load)."""
    out = tmp_path / "t"
    start = Path(__file__).resolve().parents[1] / "studies" / "rig_start_gains.toml"
    code = main(["tune", "--params", "rig", "--bound", "5e-3", "--certified-bound", "0.09",
                 "--gains", str(start),
                 "--objective", "error", "--spread", "0.2", "--samples", "16", "--rounds", "2",
                 "--validate", "16", "--out", str(out), "--json", *SHORT])
    data = json.loads(capsys.readouterr().out)
    assert code in (0, 1)
    rb = data["robust"]
    assert rb["rounds"] and rb["rounds"][0]["working_set_size"] == 1
    assert {"tune_s", "analysis_s"} <= set(rb["phases_s"])
    assert (out / "tuning.png").exists() and (out / "tuning.json").exists()
    if code == 0:
        v = data["validation"]
        assert v["n"] == 16 and v["seed"] == validation_seed(0)
        assert v["epsilon_if_no_violation"] == pytest.approx(math.log(1000) / 16)
        assert len(v["worst"]) == 3 and (out / v["worst"][0]["params_file"]).exists()
        from ehopt import Simulator, load_scenario
        from ehopt.records import read_toml
        from ehopt.rig import load_params

        w = v["worst"][0]
        p = load_params(str(out / w["params_file"]))
        gains = CorrectedGains().replace(**read_toml(out / "gains.toml")["gains"])
        r = Simulator("rbfsmeso-corrected", dt=1e-4, rig=p.rig).run(
            p.plant, gains, load_scenario(w["scenario"]), nominal=p.nominal, duration=0.3,
            rig=p.rig)
        assert r.metrics["max_abs_error_m"] == pytest.approx(
            w["scenarios"][w["scenario"]]["max_abs_error_m"], rel=1e-6)
        assert (out / "claims").is_dir()
    else:
        assert (out / "worst-plant.toml").exists() and not (out / "gains.toml").exists()
        assert data["worst_plant"]["command"].startswith("ehopt simulate")


@pytest.mark.slow  # a 0.3 s robust round, its analysis and the re-run: 7-13 s loaded
def test_infeasible_worst_plant_command_reproduces_the_binding_figure(tmp_path, capsys):
    """Exit 1: the re-run command written for the worst plant (params file and the gains it was
    judged with) gives the binding constraint's figure; without the gains file, ``simulate``
    would run the controller's defaults, which limit-cycle on the rig."""
    import shlex

    out = tmp_path / "t"
    start = Path(__file__).resolve().parents[1] / "studies" / "rig_start_gains.toml"
    # 0.15 mm: the nominal plant passes at 0.3 s (0.098 mm), the analysis finds violators
    code = main(["tune", "--params", "rig", "--bound", "1.5e-4", "--no-certificate",
                 "--gains", str(start), "--objective", "error", "--spread", "0.2",
                 "--samples", "8", "--rounds", "1", "--validate", "8", "--scenario",
                 "high-speed", "--out", str(out), "--json", *SHORT])
    data = json.loads(capsys.readouterr().out)
    assert code == 1 and not (out / "gains.toml").exists()
    w = data["worst_plant"]
    assert w["unit"] == "m" and w["binding_constraint"].startswith("simulated max |e1|")
    argv = shlex.split(w["command"])
    assert argv[:2] == ["ehopt", "simulate"] and str(out / w["gains_file"]) in argv
    assert main([*argv[1:], "--json"]) == 0
    sim = json.loads(capsys.readouterr().out)
    assert sim["max_abs_error_m"] == pytest.approx(w["value"], rel=1e-6)
    assert w["value"] > w["limit"]


def test_plant_params_of_a_point_keep_the_nominal_model():
    p = PlantParams()
    spreads = SpreadSet.uniform(0.1)
    plant, rig = Plant(tuple(np.ones(7)), 3).params(spreads, p, __import__(
        "ehopt.rig", fromlist=["RigParams"]).RigParams())
    assert plant.mass == pytest.approx(1.1 * p.mass) and rig.is_ideal


def test_capped_slows_only_the_loops_above_the_cap():
    g = CorrectedGains()
    r0 = designed_rates(g.to_dict())
    c = capped(g, 283.0)
    r1 = designed_rates(c.to_dict())
    for k in r0:
        assert r1[k] == pytest.approx(min(r0[k], 283.0))
    assert c.k1 == g.k1 and c.c_e1 == g.c_e1  # the e1 loop (8 1/s) was below the cap
    assert c.omega_e == pytest.approx(min(g.omega_e, ESO_RATIO * 283.0))
    f2 = 283.0 / r0["s2"]
    assert c.rho_s2 == pytest.approx(g.rho_s2 / f2**2)


@pytest.mark.slow
def test_bench_tune_robust_short(tmp_path):
    import subprocess
    import sys

    script = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_tune.py"
    subprocess.run([sys.executable, str(script), "--robust", "--short", "--out", str(tmp_path)],
                   check=True, timeout=1200, capture_output=True, text=True)
    data = json.loads((tmp_path / "bench_tune_robust.json").read_text())
    entry = data["laws"]["rbfsmeso-corrected"]
    assert entry["tries"] and {"bound_m", "feasible", "phases_s"} <= set(entry["tries"][0])
    assert (tmp_path / "bench_tune_robust.md").read_text().startswith("| law |")


def test_set_start_caps_the_round_start_until_every_plant_works(monkeypatch):
    """A robust round's start is slowed only as far as the hardest plant of the set needs."""
    import ehopt.tune.start as st
    from ehopt.tune.formulation import loop_bandwidth

    g = CorrectedGains()
    bw = loop_bandwidth(g)
    # plant 0 works at any rate, plant 1 only below a fifth of the start's fastest loop
    limits = {0: math.inf, 1: 0.2 * bw}
    working = [type("P", (), {"k": k, "controller": "rbfsmeso-corrected"})() for k in limits]
    monkeypatch.setattr(st, "replace", lambda pb, start: pb)
    monkeypatch.setattr(st, "start_works",
                        lambda pb, gains, ev, lm: (loop_bandwidth(gains) <= limits[pb.k], {}))
    out, rep = st.set_start(working, g, evaluator=None, lm=object())
    assert rep.changed and loop_bandwidth(out) <= 0.2 * bw
    # the largest cap of the halving sequence that works: one more halving was not needed
    assert loop_bandwidth(out) > 0.1 * bw
    assert designed_rates(out.to_dict())["e1"] == pytest.approx(designed_rates(g.to_dict())["e1"])
    limits[1] = math.inf
    same, rep = st.set_start(working, g, evaluator=None, lm=object())
    assert same == g and not rep.changed
    limits[1] = 0.0  # nothing works: the start is kept and the report says so
    same, rep = st.set_start(working, g, evaluator=None, lm=object())
    assert same == g and not rep.changed and "no loop-rate cap" in rep.message



def test_input_limit_option_sets_the_u_constraint():
    import argparse

    from ehopt.tune.cli import _problem, add_parser

    sub = argparse.ArgumentParser().add_subparsers()
    add_parser(sub)
    parse = sub.choices["tune"].parse_args
    assert _problem(parse(["--bound", "5e-3", "--input-limit", "0.95"])).u_margin == 0.95
    assert _problem(parse(["--bound", "5e-3"])).u_margin == 0.8



def test_readme_tuning_example_is_the_documented_command(monkeypatch):
    """The README's ``Problem`` request (issue 13 point 8) builds the same problem as the 2 mm
    command of docs/tuning.md, which was run and is feasible (studies/robust_gains.toml)."""
    import re

    from ehopt.cli import build_parser
    from ehopt.tune.cli import _problem
    from ehopt.tune.outer import robust_problem

    root = Path(__file__).resolve().parent.parent
    monkeypatch.chdir(root)  # the README's paths are relative to the repository
    block = re.search(r"```python\n(.*?)```", (root / "README.md").read_text(), re.S).group(1)
    code = block[block.index("from ehopt.robust import SpreadSet"):block.index(".solve()")]
    ns: dict = {}
    exec(code.replace("result = Problem(", "req = Problem(", 1), ns)
    req = ns["req"]
    unc = req.uncertainty()
    pb = robust_problem(req.tuning_problem(), unc)
    cmd = ("tune --controller rbfsmeso-corrected --params rig --scenario low-speed --scenario "
           "high-speed --spread-file studies/robust_spread.toml --objective error --method lmi "
           "--bound 2e-3 --certified-bound 5e-3 --valve-bandwidth 40 --input-limit 0.95 "
           "--gains studies/robust_start_gains.toml --samples 64 --rounds 5 --validate 1000")
    args = build_parser().parse_args(cmd.split())
    ref = _problem(args)
    assert pb.bound == ref.bound and pb.certified_limit == ref.certified_limit
    assert pb.u_margin == ref.u_margin and pb.objective == ref.objective
    assert pb.require_certificate and ref.require_certificate
    assert pb.loop_bandwidth_max == pytest.approx(ref.loop_bandwidth_max, rel=1e-9)
    assert pb.start.to_dict() == ref.start.to_dict() and pb.names == ref.names
    assert pb.scenarios == ref.scenarios
    assert (unc.samples, unc.rounds, unc.validate) == (args.samples, args.rounds, args.validate)
    file_spreads = SpreadSet.from_toml(root / args.spread_file)
    assert sorted(map(str, unc.spreads.to_list())) == sorted(map(str, file_spreads.to_list()))


def test_bench_tune_merge_evaluates_the_targets_across_runs(tmp_path):
    """Issue 13 point 9: the docs' headline runs are ``--skip-compare`` (robust row only) and
    ``--compare-only`` (nominal-tuned and PID rows, the same plants); ``--merge`` evaluates the
    targets from both, and a target without its data is None, not passed."""
    import subprocess
    import sys

    def row(median, p95, p99, mx, failed, bound):
        return {"median_m": median, "p95_m": p95, "p99_m": p99, "max_m": mx, "failed": failed,
                "activity_median_V_s": 90.0, "activity_p95_V_s": 120.0,
                "nominal_max_abs_error_m": 1e-4, "nominal_activity_V_s": 90.0,
                "p99_within_bound": p99 <= bound, "wall_s": 1.0}

    b = 1e-3
    robust = {"laws": {"rbfsmeso-adaptive": {
        "tries": [{"bound_m": b, "feasible": True, "wall_s": 412.0}],
        "robust": {"bound_m": b},
        "table": {"robust-tuned": {"low-speed": row(1e-4, 3e-4, 3.3e-4, 3.7e-4, 0, b),
                                   "high-speed": row(4e-4, 7e-4, 7.9e-4, 8.3e-4, 0, b)}}}}}
    compare = {"laws": {"rbfsmeso-corrected": {"tries": [], "robust": {"bound_m": b}, "table": {
        "pid": {"low-speed": row(4.5e-4, 5.7e-4, 6.1e-4, 6.5e-4, 0, b),
                "high-speed": row(3.4e-3, 4.59e-3, 5e-3, 5.5e-3, 0, b)}}}}}
    paths = []
    for name, data in (("r", robust), ("c", compare)):
        paths.append(tmp_path / f"{name}.json")
        paths[-1].write_text(json.dumps(data))
    script = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_tune.py"
    for files, ratio_ok in ((paths, True), (paths[:1], None)):
        out = tmp_path / f"out{len(files)}"
        subprocess.run([sys.executable, str(script), "--merge", *map(str, files), "--out",
                        str(out)], check=True, capture_output=True, text=True, timeout=120)
        t = json.loads((out / "bench_tune_robust.json").read_text())["laws"][
            "rbfsmeso-adaptive"]["targets"]
        assert t["zero_failures"] and t["p99_within_bound"] and t["robust_tune_under_10_min"]
        assert t["goal_bound_0_5_mm"] is False
        assert t["p95_high_speed_5x_below_pid"] is ratio_ok  # 4.59 / 0.7 = 6.6; no PID: None


def test_validation_with_violations_claims_nothing_and_says_so(capsys):
    """Issue 13 point 3: violations in the validation are counted (above the bound, above the
    input limit, failed runs) and reported plainly; no epsilon is claimed then."""
    from types import SimpleNamespace

    from ehopt.tune.robust_output import _summary
    from ehopt.tune.validation import validate

    pb = TuningProblem.create("rbfsmeso-corrected", bound=1e-3, duration=0.1,
                              scenarios=("high-speed",))
    e = np.array([5e-4, 2e-3, 4e-4, 3e-4])  # plant 1 above the bound
    u = np.array([1.0, 1.0, 9.0, 1.0])  # plant 2 above 0.8 u_max
    ok = np.array([True, True, True, False])  # plant 3 failed
    res = SimpleNamespace(
        spec=SimpleNamespace(scenario=SimpleNamespace(name="high-speed"),
                             plant=lambda i: PlantParams(), rig_of=lambda i: None),
        quantiles=lambda: {"max_abs_error_m": {"median": 4.5e-4, "p95": 2e-3, "p99": 2e-3,
                                               "max": 2e-3},
                           "rms_du_dt": {"median": 1.0, "p95": 1.0, "p99": 1.0, "max": 1.0}},
        metrics={"max_abs_error_m": e, "max_abs_u": u}, ok=ok,
        status=["ok" if k else "failed" for k in ok], nominal={}, info={"wall_s": 0.0})
    runner = SimpleNamespace(montecarlo=lambda gains, n, seed, progress=False: [res])
    v = validate(pb, Uncertainty(SpreadSet.uniform(0.2), validate=4), pb.start, runner)
    s = v.per_scenario["high-speed"]
    assert (v.violations, v.failures) == (3, 1)
    assert (s["above_bound"], s["above_u_limit"], s["failed"]) == (1, 1, 1)
    assert v.epsilon is None and v.to_dict()["epsilon"] is None
    assert "3 of 4 fresh plants VIOLATE" in v.statement()
    assert "no probabilistic guarantee" in v.statement()
    assert [w["index"] for w in v.worst] == [3, 1, 2]  # failed, then e1 at 2x, then |u| at 1.125x
    robust = SimpleNamespace(outcome=SimpleNamespace(certified_bound_m=None, problem=pb,
                                                     gains=pb.start),
                             rounds=[{}], working=[None], phases={"tune_s": 1.0},
                             validation=v)
    _summary(robust, {})
    printed = capsys.readouterr().out
    assert "VIOLATE" in printed and "NOT supported: 3 violations" in printed


@pytest.mark.slow  # two 2 s rig scenarios through the start check and an LMI tune: 12 s loaded
def test_tune_on_the_rig_starts_from_the_defaults_and_says_so_in_one_line(tmp_path, capsys):
    """Issue 13 point 5: ``ehopt tune --params rig`` from the controller's defaults (which
    limit-cycle there) finds a stabilising start by itself, says what it did in one line, and
    tunes (2 s scenarios: the first loop-rate cap, 283 1/s, works, as on the 20 s ones)."""
    out = tmp_path / "t"
    code = main(["tune", "--params", "rig", "--bound", "6e-3", "--duration", "2",
                 "--max-iter", "3", "--out", str(out)])
    err = capsys.readouterr().err.splitlines()
    assert code == 0 and (out / "gains.toml").exists()
    said = [x for x in err if "start:" in x]
    assert len(said) == 1 and "slowed onto it" in said[0] and "runs pass" in said[0], err
    start = json.loads((out / "tuning.json").read_text())["start"]
    assert start["changed"] and not start["tries"][0]["runs_pass"]  # the defaults fail
    assert start["tries"][-1]["runs_pass"] and start["tries"][-1]["linear_stable"]
    assert start["tries"][-1]["cap_rad_s"] == pytest.approx(283, rel=0.01)
