"""ehopt tune: formulation, derivations (AD against finite differences), LMI bounds, CLI."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ehopt import PlantParams, load_scenario
from ehopt.cli import main
from ehopt.controllers import CorrectedGains
from ehopt.errors import InputError
from ehopt.rig import RigParams
from ehopt.tune import TuningProblem
from ehopt.tune.certify import predicted_bound, s1_radius
from ehopt.tune.formulation import parse_vary
from ehopt.tune.linear import OperatingPoint, build_linear_model, crossover, loop_gain
from ehopt.tune.nlp import _s1_radius

CTRL = "rbfsmeso-corrected"


# -- formulation -------------------------------------------------------------------------------
def test_parse_vary_bounds_and_errors():
    d = parse_vary("k1, c_e1=1:50", CorrectedGains())
    assert [(x.name, x.lo, x.hi) for x in d] == [("k1", 0.03, 300.0), ("c_e1", 1.0, 50.0)]
    for bad in ("nope", "k1,k1", "k1=5:1", "k1=a:b", "k1=0:10", ","):
        with pytest.raises(InputError):
            parse_vary(bad, CorrectedGains())


@settings(max_examples=25, deadline=None)
@given(st.text(max_size=30))
def test_parse_vary_never_crashes(text):
    try:
        out = parse_vary(text, CorrectedGains())
    except InputError:
        return
    assert all(0 < x.lo <= x.hi for x in out)


def test_problem_rejects_bad_requests():
    with pytest.raises(InputError, match="--bound"):
        TuningProblem.create(CTRL, bound=-1.0)
    with pytest.raises(InputError, match="--objective"):
        TuningProblem.create(CTRL, bound=1e-5, objective="speed")
    with pytest.raises(InputError, match="--controller"):
        TuningProblem.create("pid", bound=1e-5)
    with pytest.raises(InputError, match="--vary"):
        TuningProblem.create(CTRL, bound=1e-5, objective="omega", vary="k1")


# -- certified-bound formulas ------------------------------------------------------------------
# ESO noise L1 norms: from the ESO's own matrices in tests/test_tune_answers.py


def test_s1_radius_newton_matches_bisection():
    G = CorrectedGains()
    for rhs in (1e-3, 0.1, 3.0):
        r = s1_radius(G.mu, G.eta1, G.K1, rhs)
        assert G.mu * r + 2 / math.pi * G.eta1 * math.atan(G.K1 * r) == pytest.approx(rhs)
        assert float(_s1_radius(G.mu, G.eta1, G.K1, rhs)) == pytest.approx(r, rel=1e-9)


# -- linear model: AD against finite differences of the closed loop ------------------------------
def test_linear_model_matches_finite_differences():
    from ehopt.closedloop import build_closed_loop

    loop = build_closed_loop(CTRL)
    lm = build_linear_model(CTRL)
    P, G, sc = PlantParams(), CorrectedGains(), load_scenario("high-speed")
    pv = lm.loop.pack(P, G, sc, RigParams())
    from ehopt import Simulator

    res = Simulator(loop, dt=1e-4).run(P, G, sc, duration=0.8)  # a state the loop visits
    x, t = res.states[-1], float(res.t[-1])
    assert abs(res["u"][-1]) < P.input_limit  # the linear model is the unsaturated one
    s = np.asarray(lm.loop.functions["signals"](t, pv)).ravel()
    m = lm.at(OperatingPoint(t, x, s), pv)
    p = loop.pack(P, G, sc)
    keep = list(lm.keep)
    for j, i in enumerate(keep[:7]):
        h = 1e-7 * max(1.0, abs(x[i]))
        xp, xm = x.copy(), x.copy()
        xp[i] += h
        xm[i] -= h
        fd = (np.asarray(loop.rhs(xp, t, p)) - np.asarray(loop.rhs(xm, t, p))).ravel() / (2 * h)
        scale = np.abs(m["A"][:, j]).max() + 1e-300
        assert np.allclose(fd[keep], m["A"][:, j], atol=1e-5 * scale, rtol=1e-4), i
    # the recorded e3's row (the certified bound's e3 input follows it in the LMI route)
    k3 = loop.output_names.index("e3")
    row = m["C_e3"].ravel()
    for j, i in enumerate(keep[:7]):
        h = 1e-6 * max(1.0, abs(x[i]))
        xp, xm = x.copy(), x.copy()
        xp[i] += h
        xm[i] -= h
        fd = float(np.asarray(loop.outputs(xp, t, p))[k3, 0]
                   - np.asarray(loop.outputs(xm, t, p))[k3, 0]) / (2 * h)
        assert fd == pytest.approx(row[j], rel=1e-4, abs=1e-6 * np.abs(row).max()), i


def test_crossover_is_where_the_loop_gain_is_one():
    m = {"A_ol": np.array([[-1.0]]), "B_u": np.array([[1.0]]), "C_ol": np.array([[100.0]])}
    w = crossover(m)  # |100/(jw + 1)| = 1 at w = sqrt(100^2 - 1)
    assert w == pytest.approx(math.sqrt(100**2 - 1), rel=2e-3)
    assert loop_gain(m, np.array([w]))[0] == pytest.approx(1.0, rel=5e-3)


# -- LMI bounds on a system with a known answer ------------------------------------------------
def test_peak_and_h2_bounds_on_a_first_order_system():
    from ehopt.tune.bounds import _PeakSDP, h2_bound, peak_bound
    from ehopt.tune.models import Models

    a, b = 2.0, 3.0  # x' = -a x + b w, |w| <= 1: sup |x| = b/a exactly
    A, B = np.array([[-a]]), np.array([[b]])
    m = Models(A=[A], B_pk=[B], c_pk=[np.array([[1.0]])], A_h2=[A], B_h2=B,
               C_h2=[np.array([[1.0]])], dc_part=0.0, loop_peak=0.0, stable=True)
    pk, alpha, _, _ = peak_bound(m)  # closed form: b^2/(alpha (2a - alpha)), least at alpha = a
    assert pk == pytest.approx(b / a, rel=1e-6) and alpha == pytest.approx(a, rel=1e-2)
    assert b / a <= peak_bound(m, sdp=_PeakSDP(1, 1, 1))[0] <= 1.05 * b / a
    # H2 of b/(s + a) is b / sqrt(2 a); the module reports it in 1/TIME_SCALE units
    from ehopt.tune.models import TIME_SCALE

    assert h2_bound(m)[0] == pytest.approx(TIME_SCALE * b / math.sqrt(2 * a), rel=1e-9)


def test_closed_form_p_step_equals_the_sdp_and_satisfies_its_lmi():
    """The P-step's closed form (Lyapunov + Cauchy-Schwarz on the multipliers) against the SDP
    it replaces, at the same alpha, on random stable systems with several inputs and points."""
    from ehopt.tune.bounds import _PeakSDP, peak_bound, peak_bound_sdp
    from ehopt.tune.models import Models

    rng = np.random.default_rng(3)
    n, m, count = 4, 3, 2
    As, Bs, cs = [], [], []
    for _ in range(count):
        M = rng.normal(size=(n, n))
        As.append(M - (np.linalg.eigvals(M).real.max() + 1.0) * np.eye(n))
        Bs.append(rng.normal(size=(n, m)))
        cs.append(rng.normal(size=(1, n)))
    mods = Models(A=As, B_pk=Bs, c_pk=cs, A_h2=As, B_h2=Bs[0], C_h2=cs, dc_part=0.0,
                  loop_peak=0.0, stable=True)
    pk, alpha, Qs, Ms = peak_bound(mods)
    for A, B, c, Q, mu in zip(As, Bs, cs, Qs, Ms):
        lmi = np.block([[A @ Q + Q @ A.T + alpha * Q, B], [B.T, -np.diag(mu)]])
        assert np.linalg.eigvalsh(0.5 * (lmi + lmi.T)).max() <= 1e-9 * np.abs(lmi).max()
        assert mu.sum() <= alpha * (1 + 1e-12) and np.all(mu > 0)
        assert (c @ Q @ c.T).item() <= pk**2 * (1 + 1e-9)
    sdp = peak_bound_sdp(_PeakSDP(n, m, count), mods, alpha)[0]
    assert sdp == pytest.approx(pk, rel=1e-3)
    # the closed form's alpha search is at least as good as the SDP's own line search
    assert pk <= peak_bound_sdp(_PeakSDP(n, m, count), mods)[0] * (1 + 1e-3)


def test_predicted_bound_unrounded_is_smooth_and_below_the_rounded():
    G = CorrectedGains()
    P = PlantParams()
    D, E = 1.234567, 2345.678
    r = predicted_bound(G, D, E, P.mass)
    u = predicted_bound(G, D, E, P.mass, rounded=False)
    assert u <= r <= 1.1 * u  # E is rounded up to two significant digits
    h = 1e-6  # the staircase of the rounded bound has a zero difference quotient here
    g2 = G.replace(mu=G.mu * (1 + h))
    assert predicted_bound(g2, D, E, P.mass, rounded=False) < u


# -- command line ------------------------------------------------------------------------------
@pytest.mark.parametrize("argv, field", [
    (["tune", "--bound", "-1"], "--bound"),
    (["tune", "--bound", "1e-5", "--method", "gradient"], "--method"),
    (["tune", "--bound", "1e-5", "--vary", "zeta"], "--vary"),
    (["tune", "--bound", "1e-5", "--duration", "0"], "--duration"),
    (["tune", "--bound", "1e-5", "--input-limit", "1.2"], "--input-limit"),
    (["tune", "--bound", "1e-5", "--input-limit", "0"], "--input-limit"),
])
def test_cli_bad_input_is_one_line_exit_2(argv, field, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert field in err and "\n" not in err


def test_cli_out_is_checked_before_computing(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    assert main(["tune", "--bound", "1e-5", "--out", str(f)]) == 2
    assert "--out" in capsys.readouterr().err


RIG_START = Path(__file__).resolve().parents[1] / "studies" / "rig_start_gains.toml"
RIG_BOUND = 6e-3


@pytest.fixture(scope="module")
def rig_tuned(tmp_path_factory):
    """``ehopt tune --params rig`` from the study's start gains, 1 s of high-speed (~10 s)."""
    import contextlib
    import io

    out = tmp_path_factory.mktemp("tune") / "t"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = main(["tune", "--bound", str(RIG_BOUND), "--method", "lmi", "--params", "rig",
                     "--gains", str(RIG_START), "--duration", "1", "--scenario", "high-speed",
                     "--out", str(out), "--json"])
    return code, json.loads(buf.getvalue()), out


def test_cli_tune_lmi_writes_gains_usable_by_simulate_and_claims(rig_tuned, capsys):
    """On the rig preset the start gains miss the certified bound (12 mm > 6 mm): a solver that
    returns them is infeasible here; the tuned gains must cut the activity, every varied gain
    must reach simulate --gains, and its full-horizon re-simulation must equal "after"."""
    code, data, out = rig_tuned
    assert code == 0, data["outer_iterations"]
    assert {p.name for p in out.iterdir() if not p.name.startswith(".")} == {
        "gains.toml", "tuning.json", "tuning.png", "claims"}
    assert main(["verify", str(out / "claims")]) == 0  # the claims behind the bound re-prove
    capsys.readouterr()
    sc = data["scenarios"]["high-speed"]
    for k in ("before", "after"):
        assert {"max_abs_error_m", "activity", "max_abs_u"} <= set(sc[k])
    assert sc["before"]["certified_bound_m"] > RIG_BOUND  # the start is not a solution
    assert sc["after"]["activity"] < 0.5 * sc["before"]["activity"]
    # simulated <= certified <= bound (the certified bound is an ultimate bound on |e1|)
    assert sc["after"]["max_abs_error_m"] <= sc["after"]["certified_bound_m"] <= RIG_BOUND
    assert data["certified_bound_m"] == sc["after"]["certified_bound_m"]
    changed = [n for n in data["vary"] if data["gains"][n] != data["gains_before"][n]]
    assert len(changed) >= 3, changed
    # the gains file: simulate --gains reads every varied gain and re-simulates "after"
    assert main(["simulate", "--controller", CTRL, "--scenario", "high-speed", "--duration",
                 "1", "--params", "rig", "--gains", str(out / "gains.toml"), "--json"]) == 0
    sim = json.loads(capsys.readouterr().out)
    for n in data["vary"]:
        assert sim["gains"][n] == pytest.approx(data["gains"][n], rel=1e-12), n
    assert sim["max_abs_error_m"] == pytest.approx(sc["after"]["max_abs_error_m"], rel=1e-9)
    assert sim["rms_du_dt"] == pytest.approx(sc["after"]["activity"], rel=1e-9)
    assert sim["max_abs_u"] == pytest.approx(sc["after"]["max_abs_u"], rel=1e-9)
    # ... and a claim with its [gains] table certifies, at the bound tuning.json reports
    from ehopt.records import read_toml
    from ehopt.tune.certify import step1_claim
    from ehopt.verify.check import verify_claim
    from ehopt.verify.claims import claim_from_dict

    claim = dict(sc["certificate"])
    G = CorrectedGains.from_dict(read_toml(out / "gains.toml")["gains"])
    table = step1_claim(CTRL, G, PlantParams(), claim["d1_tilde_bound"], claim["e3_bound"])
    table["gains"] = read_toml(out / "gains.toml")["gains"]
    assert verify_claim(claim_from_dict(table), "sound").status == "certified"
    from ehopt.rig import load_params

    noise_peak = 3.0 * load_params("rig").rig.noise_position  # NoiseModel.peak_factor sigma_y
    assert predicted_bound(G, claim["d1_tilde_bound"], claim["e3_bound"], 2000.0) \
        + noise_peak == pytest.approx(sc["after"]["certified_bound_m"], rel=1e-9)


def test_cli_infeasible_exits_1_without_gains(tmp_path, capsys):
    from ehopt.outputs import ResultFolder

    out = tmp_path / "t"
    with ResultFolder(out, "tune") as tmp:  # a previous (feasible) run's result set
        for name in ("gains.toml", "tuning.json", "tuning.png"):
            (tmp / name).write_text("old")
    (out / "notes.txt").write_text("not of the set: kept")
    code = main(["tune", "--bound", "1e-9", "--method", "lmi", "--duration", "0.5",
                 "--scenario", "low-speed", "--vary", "k1", "--max-iter", "1", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 1
    assert "binds" in err and "constraint" in err
    assert not (out / "gains.toml").exists()  # the previous run's gains are gone
    assert json.loads((out / "tuning.json").read_text())["feasible"] is False
    assert (out / "tuning.png").read_bytes() != b"old" and (out / "notes.txt").exists()


def _check_nlp_jacobian(F, J, x, p):
    """The NLP's own Jacobian (the one IPOPT gets from the compiled library) against central
    differences of its objective and constraints in every decision variable."""
    f0, g0 = (np.asarray(v).ravel() for v in F(x, p))
    jf, _, jg, _ = (np.asarray(v) for v in J(x, p, f0, g0))
    for j in range(len(x)):
        h = 1e-4  # in log-gains; smaller steps meet the simulation's round-off (1e-6: 0.5 %)
        xp, xm = x.copy(), x.copy()
        xp[j] += h
        xm[j] -= h
        (fp, gp), (fm, gm) = F(xp, p), F(xm, p)
        dg = (np.asarray(gp) - np.asarray(gm)).ravel() / (2 * h)
        df = float(fp - fm) / (2 * h)
        assert df == pytest.approx(jf[0, j], rel=1e-4, abs=1e-9), j
        scale = np.abs(jg[:, j]).max() + 1e-12
        assert np.allclose(dg, jg[:, j], rtol=1e-3, atol=1e-5 * scale), j


def test_nlp_runs_decreases_the_objective_and_its_jacobian_is_exact(monkeypatch):
    import casadi as ca

    from ehopt.tune import nlp
    from ehopt.tune.formulation import Evaluator

    seen = {}
    real_compile, real_nlpsol = nlp.compile_functions, ca.nlpsol

    def compile_spy(functions, **kw):
        seen["F"], seen["J"] = functions
        return real_compile(functions, **kw)

    def nlpsol_spy(*a, **kw):
        solver = real_nlpsol(*a, **kw)

        def call(**args):
            seen["args"] = args
            return solver(**args)
        call.stats = solver.stats
        return call
    monkeypatch.setattr(nlp, "compile_functions", compile_spy)
    monkeypatch.setattr(nlp.ca, "nlpsol", nlpsol_spy)
    pr = TuningProblem.create(CTRL, scenarios=("high-speed",), bound=2e-5, vary="k1,c_e1",
                              duration=0.3)
    ev = Evaluator(pr)
    res = nlp.solve_nlp(pr, ev, ev(pr.start), width=0.02, count=1, max_iter=2, backend="vm")
    assert res.stats["iterations"] <= 2 and res.stats["constraints"] > 0
    lo = np.array([d.lo for d in pr.vary])
    hi = np.array([d.hi for d in pr.vary])
    assert np.all(res.values >= lo * (1 - 1e-9)) and np.all(res.values <= hi * (1 + 1e-9))
    assert len(res.history) >= 1 and np.isfinite(res.history[0]["objective"])
    # the (normalised) activity objective is 1 at the start and decreases
    assert res.history[0]["objective"] == pytest.approx(1.0, rel=1e-9)
    assert res.stats["objective"] < 0.99 * res.history[0]["objective"]
    x0, p = np.asarray(seen["args"]["x0"], float), np.asarray(seen["args"]["p"], float)
    _check_nlp_jacobian(seen["F"], seen["J"], x0, p)
    x1 = np.concatenate([np.log(res.values), x0[len(res.values):]])
    _check_nlp_jacobian(seen["F"], seen["J"], x1, p)
    # ... and the check fails on a wrong Jacobian (the objective's row with its sign flipped)
    ins = seen["J"].mx_in()
    outs = seen["J"].call(ins)
    wrong = ca.Function("jac_wrong", ins, [-outs[0], *outs[1:]])
    with pytest.raises(AssertionError):
        _check_nlp_jacobian(seen["F"], wrong, x0, p)
