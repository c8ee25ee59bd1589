"""Tuning answers a wrong implementation would get wrong (issue 16 points 2, 3, 8, 10).

The constraints of a tuning problem on constructed evaluations, the rig preset's derived limits,
the ESO noise terms of the certified bound from the ESO's own matrices, the Pareto study's
dominance marking on points of known dominance, and the rig's linear model (spool, ZOH delay)
against finite differences of the sampled loop's own functions. Where it is cheap, each check is
also run on a deliberately wrong version and must fail there.
"""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from scipy.linalg import expm

from ehopt import PlantParams, load_scenario
from ehopt.errors import InputError
from ehopt.rig import load_params
from ehopt.tune import TuningProblem
from ehopt.tune.formulation import ScenarioEval, violations

ROOT = Path(__file__).resolve().parents[1]
CTRL = "rbfsmeso-corrected"


@pytest.fixture(scope="module")
def rig_problem():
    preset = load_params("rig")
    return TuningProblem.create(CTRL, scenarios=("high-speed",), bound=6e-3, plant=preset.plant,
                                rig=preset.rig)


# -- point 2: the preset's limits and every constraint of violations() ------------------------
def test_rig_preset_problem_limits(rig_problem):
    pr = rig_problem
    assert pr.omega_max == pytest.approx(3000.0)  # 1.5 x the 2 kHz sample rate (Euler ESO)
    assert pr.valve_bandwidth == pytest.approx(2 * math.pi * 100.0)  # the preset's 100 Hz valve
    assert pr.loop_bandwidth_max == pytest.approx(math.pi * 100.0)  # half of it: ~314 rad/s
    assert {d.name: d.hi for d in pr.vary}["omega_e"] == pytest.approx(3000.0)
    assert pr.noise.sigma_y == 1e-6 and pr.noise.sigma_p == 5e4
    assert pr.noise.bandwidth == pytest.approx(2 * math.pi * 1000.0)  # Nyquist of 2 kHz
    ideal = TuningProblem.create(CTRL, bound=6e-3)
    assert ideal.omega_max == 5000.0 and ideal.loop_bandwidth_max is None
    start = pr.start.replace(omega_e=3100.0)
    with pytest.raises(InputError, match="gains.omega_e.*<= 3000"):
        TuningProblem.create(CTRL, bound=6e-3, start=start, rig=pr.rig)


def _ev(**kw) -> ScenarioEval:
    base = dict(scenario="high-speed", status="ok", message="", max_abs_error_m=1e-3,
                activity=10.0, max_abs_u=1.0, pressure_min=1e6, pressure_max=2e7,
                max_abs_e3=1.0)
    return ScenarioEval(**{**base, **kw})


def _check_violations(viol, pr):
    """Each constraint named when (just) violated, silent when (just) met; the limits are the
    rig preset's: |u| <= 0.8 x 10 V, pressures in [p_r, p_s], loop rate <= pi 100 rad/s."""
    P = pr.plant
    u_lim = 0.8 * P.input_limit
    wl = math.pi * 100.0
    ok_extra = {"loop_bandwidth": 0.99 * wl, "certified_bound": 0.99 * pr.bound}

    def names(ev, extra=ok_extra):
        return [v[0] for v in viol(pr, [ev], extra)]
    assert names(_ev(max_abs_error_m=0.99 * pr.bound, max_abs_u=0.99 * u_lim,
                     pressure_min=1.01 * P.return_pressure,
                     pressure_max=0.99 * P.supply_pressure)) == []
    assert names(_ev(max_abs_error_m=1.01 * pr.bound)) == ["simulated max |e1| (high-speed)"]
    v = viol(pr, [_ev(max_abs_u=1.01 * u_lim)], ok_extra)
    assert [x[0] for x in v] == ["max |u| (high-speed)"] and v[0][2] == pytest.approx(8.0)
    assert names(_ev(pressure_min=0.99 * P.return_pressure)) == ["pressures (high-speed)"]
    assert names(_ev(pressure_max=1.01 * P.supply_pressure)) == ["pressures (high-speed)"]
    assert names(_ev(status="failed", message="pressure")) == ["simulation (high-speed)"]
    assert names(_ev(), {**ok_extra, "loop_bandwidth": 1.01 * wl}) == ["loop bandwidth"]
    assert names(_ev(), {**ok_extra, "certified_bound": 1.01 * pr.bound}) == [
        "certified |e1| bound"]
    assert names(_ev(), {**ok_extra, "certified_bound": None}) == ["certified |e1| bound"]


def test_violations_each_constraint(rig_problem):
    _check_violations(violations, rig_problem)


@pytest.mark.parametrize("drop", ["max |u|", "pressures", "loop bandwidth", "certified"])
def test_violations_check_fails_without_a_constraint(rig_problem, drop):
    def wrong(pr, evals, extra=None):
        return [v for v in violations(pr, evals, extra) if not v[0].startswith(drop)]
    with pytest.raises(AssertionError):
        _check_violations(wrong, rig_problem)


@pytest.mark.parametrize("change", [{"u_margin": 0.9}, {"bandwidth_fraction": 0.6},
                                    {"valve_bandwidth": 2 * math.pi * 120.0}])
def test_violations_check_fails_with_wrong_limits(rig_problem, change):
    from dataclasses import replace

    with pytest.raises(AssertionError):
        _check_violations(violations, replace(rig_problem, **change))


# -- point 3: the ESO's noise terms from the ESO's own matrices ---------------------------------
def _eso_noise_l1(omega: float, plant: PlantParams) -> tuple[float, float]:
    """||h||_1 of the ESO's d1_hat response to position noise and to the two pressure noises,
    by quadrature of C expm(A t) B with A, B the Jacobians of build_eso's own dynamics."""
    from ehopt.observer import build_eso

    x = ca.SX.sym("x", 4)
    eso = build_eso(x, plant.to_dict(), omega)
    A = np.asarray(ca.Function("A", [eso.state, x], [ca.jacobian(eso.state_dot, eso.state)])(
        0, [0, 0, 1.4e7, 1.4e7]))
    B = np.asarray(ca.Function("B", [eso.state, x], [ca.jacobian(eso.state_dot, x)])(
        0, [0, 0, 1.4e7, 1.4e7]))
    C = np.asarray(ca.Function("C", [eso.state], [ca.jacobian(eso.d1_hat, eso.state)])(0))
    n, horizon = 20_000, 40.0 / omega
    dt = horizon / n
    step = expm(A * dt)
    X = np.empty((n + 1, 3, 4))
    X[0] = B
    for k in range(n):
        X[k + 1] = step @ X[k]
    h = np.einsum("ij,kjl->kl", C, X)  # rows: time; columns: the inputs y, v, p1, p2
    l1 = np.trapezoid(np.abs(h), dx=dt, axis=0)
    return float(l1[0]), float(l1[2] + l1[3])


def _check_noise_terms(d1_bound):
    from ehopt.tune.formulation import NoiseModel

    P, sc = PlantParams(), load_scenario("high-speed")
    noise = NoiseModel(sigma_y=1e-6, sigma_p=5e4)
    for omega in (600.0,):
        l1_y, l1_p = _eso_noise_l1(omega, P)
        assert l1_p == pytest.approx(2 * P.area / P.mass, rel=1e-6)  # positive responses
        extra = d1_bound(omega, sc, P, noise) - d1_bound(omega, sc, P)
        want = l1_y * 3 * noise.sigma_y + l1_p * 3 * noise.sigma_p
        assert extra == pytest.approx(want, rel=1e-5), omega
        # each term on its own
        only_y = d1_bound(omega, sc, P, NoiseModel(sigma_y=1e-6, sigma_p=0.0))
        assert only_y - d1_bound(omega, sc, P) == pytest.approx(l1_y * 3e-6, rel=1e-5)


def test_eso_noise_terms_from_the_eso_matrices():
    from ehopt.tune.certify import d1_bound

    _check_noise_terms(d1_bound)


def test_eso_noise_check_fails_on_wrong_terms(monkeypatch):
    from ehopt.tune import certify

    def one_chamber(omega, scenario, plant, noise=None):  # pressure noise of one chamber only
        D = certify.error_bound(omega, scenario, plant.mass)
        if noise is not None:
            D += omega**2 * certify.ESO_POSITION_NOISE_L1 * 3 * noise.sigma_y \
                + plant.area * 3 * noise.sigma_p / plant.mass
        return D
    with pytest.raises(AssertionError):
        _check_noise_terms(one_chamber)
    # the L1 norm of the signed response (no absolute value) in place of ||h||_1
    monkeypatch.setattr(certify, "ESO_POSITION_NOISE_L1", 0.5)
    with pytest.raises(AssertionError):
        _check_noise_terms(certify.d1_bound)


# -- point 8: the Pareto study's dominance marking ---------------------------------------------
def _pareto_module():
    spec = importlib.util.spec_from_file_location("tune_pareto", ROOT / "studies" /
                                                  "tune_pareto.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_pareto_dominance_marking_on_known_points():
    mark = _pareto_module().mark_dominated

    def pt(b, a, feasible=True):
        return {"certified_bound_m": b, "activity": a, "feasible": feasible}
    pts = {"A": pt(1.0, 1.0), "B": pt(2.0, 2.0), "C": pt(0.5, 3.0), "D": pt(1.0, 1.0),
           "E": pt(1.0, 2.0), "F": pt(2.0, 0.5), "G": pt(0.1, 0.1, feasible=False),
           "H": pt(None, 0.1)}
    mark(list(pts.values()))
    got = {k: p["dominated"] for k, p in pts.items()}
    # B by A; E by A (same bound, more activity); A and D tie (neither strictly better);
    # infeasible or uncertified points are not on the front at all and dominate nothing
    assert got == {"A": False, "B": True, "C": False, "D": False, "E": True, "F": False,
                   "G": None, "H": None}


# -- point 10: the rig's linear model (spool, ZOH delay) against finite differences -----------
def test_rig_linear_model_matches_finite_differences():
    from ehopt import Simulator
    from ehopt.records import read_toml
    from ehopt.tune.linear import OperatingPoint, build_linear_model

    preset = load_params("rig")
    rig, P = preset.rig, preset.plant
    lm = build_linear_model(CTRL, rig)
    L, fn = lm.loop, lm.loop.functions
    G = lm.loop.controller.default_gains().replace(
        **read_toml(ROOT / "studies" / "rig_start_gains.toml")["gains"])
    sc = load_scenario("high-speed")
    res = Simulator(CTRL, dt=1e-4, rig=rig).run(P, G, sc, duration=0.3, rig=rig)
    x, t = res.states[-1], float(res.t[-1])
    pv = L.pack(P, G, sc, rig)
    s = np.asarray(fn["signals"](t, pv)).ravel()
    m = lm.at(OperatingPoint(t, x, s), pv)
    n_p, n_k = lm.n_plant, lm.n_control
    keep_c = [i - n_p for i in lm.keep[n_p:]]
    Ts, force = 1.0 / rig.sample_rate, s[-2]

    def law(xv):  # the law on the noise-free measurement of the plant state
        xp, xc = xv[:n_p], _full_xc(xv)
        return float(fn["law"](fn["measure"](xp, np.zeros(3), pv), xc, s, pv))
    xc0 = x[n_p:n_p + n_k]

    def _full_xc(xv):
        xc = xc0.copy()
        xc[keep_c] = xv[n_p:n_p + len(keep_c)]
        return xc

    def rhs(xv):  # the continuous loop the model claims: ZOH as a Pade delay of Ts/2
        xp, lag = xv[:n_p], xv[-1]
        u = law(xv)
        xm = fn["measure"](xp, np.zeros(3), pv)
        fp = np.asarray(fn["plant"](xp, 2 * lag - u, force, pv)).ravel()
        fc = np.asarray(fn["control_dot"](xm, _full_xc(xv), s, u, pv)).ravel()[keep_c]
        return np.concatenate([fp, fc, [4 / Ts * (u - lag)]])

    x0 = np.concatenate([x[:n_p], xc0[keep_c], [law(np.concatenate([x[:n_p], xc0[keep_c],
                                                                       [0.0]]))]])
    A = m["A"]
    assert A.shape == (len(x0), len(x0)) and abs(law(x0)) < P.input_limit
    for j in range(len(x0)):
        h = 1e-6 * max(1.0, abs(x0[j]))
        xp_, xm_ = x0.copy(), x0.copy()
        xp_[j] += h
        xm_[j] -= h
        fd = (rhs(xp_) - rhs(xm_)) / (2 * h)
        scale = np.abs(A[:, j]).max() + 1e-300
        assert np.allclose(fd, A[:, j], atol=1e-5 * scale, rtol=1e-4), j
    # the spool rows are the preset's valve: w = 2 pi 100 rad/s, zeta = 0.7, driven by the
    # Pade output 2 lag - u; the lag row is the first-order Pade of the delay Ts/2
    w, z = 2 * math.pi * rig.valve_bandwidth, rig.valve_damping
    assert A[4, 5] == pytest.approx(1.0) and A[5, 5] == pytest.approx(-2 * z * w)
    assert A[5, 4] == pytest.approx(-w**2) and A[5, -1] == pytest.approx(2 * w**2)
    assert A[-1, -1] == pytest.approx(-4 / Ts)
    # u -> valve input 2 lag - u = (1 - s Ts/4) / (1 + s Ts/4): unit gain and, at low
    # frequency, the ZOH's phase -w Ts/2 (a delay of half a sample)
    a_lag = -A[-1, -1]
    for om in (2 * math.pi * 10.0, 2 * math.pi * 100.0):
        tf = 2 * a_lag / (1j * om + a_lag) - 1
        assert abs(tf) == pytest.approx(1.0) and np.angle(tf) == pytest.approx(
            -om * Ts / 2, rel=5e-3)
