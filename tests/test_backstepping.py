"""The RBFSMESO derivation: alpha-dot by AD, the s1 dynamics, the adaptive-law signs."""

import math

import casadi as ca
import numpy as np
import pytest

from ehopt import Simulator
from ehopt.controllers import get_controller
from ehopt.derive import derive
from ehopt.params import PlantParams
from ehopt.plant import design_f1


@pytest.fixture(scope="module")
def trajectory(plant, scenarios):
    """Corrected law on the high-speed scenario, recorded every 0.1 ms for 6 s (load from 5 s)."""
    sim = Simulator("rbfsmeso-corrected", dt=2e-5, output_dt=1e-4, chunk=2000)
    gains = sim.loop.controller.default_gains()
    res = sim.run(plant, gains, scenarios["high-speed"], duration=6.0)
    assert res.ok, res.message
    return res


def test_alpha_dot_matches_finite_difference_of_alpha(trajectory):
    t, alpha = trajectory.t, trajectory["alpha"]
    h = t[1] - t[0]
    fd = (alpha[2:] - alpha[:-2]) / (2 * h)
    ad = trajectory["alpha_dot_true"][1:-1]
    scale = np.max(np.abs(ad))
    assert scale > 1e4  # alpha moves: the test is not comparing zeros
    assert np.max(np.abs(fd - ad)) < 2e-3 * scale


def test_estimated_alpha_dot_differs_only_by_the_d1_term(trajectory):
    # alpha' used by the controller replaces d1 by its estimate; the gap is (d alpha/d x2) d1~
    gap = trajectory["alpha_dot_true"] - trajectory["alpha_dot"]
    predicted = trajectory["dalpha_dx2"] * (trajectory["d1"] - trajectory["d1_hat"])
    assert np.max(np.abs(trajectory["d1"] - trajectory["d1_hat"])) > 1e-3  # load is on
    np.testing.assert_allclose(gap, predicted, rtol=1e-8, atol=1e-6 * np.max(np.abs(gap)))


def _random_point(rng, d, plant):
    pm = 0.5 * (plant.supply_pressure + plant.return_pressure)
    vals = {}
    for name, sym in zip(("y", "v", "p1", "p2"), ca.vertsplit(d.inputs["x"])):
        vals[sym] = {"y": rng.uniform(-0.015, 0.015), "v": rng.uniform(-0.1, 0.1),
                     "p1": pm + rng.uniform(-5e6, 5e6), "p2": pm + rng.uniform(-5e6, 5e6)}[name]
    return vals


def test_s1_dynamics_contain_the_e3_over_m_coupling(plant):
    """s1' = -mu s1 - (2/pi) eta1 atan(K1 s1) + d1~ + e3/m: the paper's eq. (21) drops e3/m."""
    d = derive("rbfsmeso")
    T, ctx_x = d.law.terms, d.inputs["x"]
    d1 = ca.SX.sym("d1")
    N = dict(zip(PlantParams.names(), ca.vertsplit(d.inputs["nominal"])))
    G = dict(zip(d.controller.gains_type.names(), ca.vertsplit(d.inputs["gains"])))
    x2_dot_true = T["x3"] / N["mass"] - design_f1(ctx_x[1], N) + d1
    r = ca.vertsplit(d.inputs["reference"])
    deps = ca.vertcat(ctx_x[0], ctx_x[1], *r[:4])
    s1_dot = ca.jtimes(T["s1"], deps, ca.vertcat(ctx_x[1], x2_dot_true, *r[1:5]))
    claimed = -G["mu"] * T["s1"] - (2 / math.pi) * G["eta1"] * ca.atan(G["K1"] * T["s1"]) \
        + (d1 - T["d1_hat"]) + T["e3"] / N["mass"]
    paper_21 = claimed - T["e3"] / N["mass"]
    f = ca.Function("f", [ca.vertcat(*ca.symvar(ca.vertcat(s1_dot, claimed)))],
                    [s1_dot - claimed, s1_dot - paper_21, T["e3"] / N["mass"]])
    syms = ca.symvar(ca.vertcat(s1_dot, claimed))
    rng = np.random.default_rng(0)
    gains = d.controller.default_gains().to_dict()
    nominal = plant.to_dict()
    for _ in range(20):
        point = _random_point(rng, d, plant)
        vals = []
        for s in syms:
            name = s.name()
            if s in point:
                vals.append(point[s])
            elif name.startswith("nominal."):
                vals.append(nominal[name.split(".")[1]])
            elif name.startswith("gains."):
                vals.append(gains[name.split(".")[1]])
            else:
                vals.append(rng.normal() * {"x1d": 0.01, "d1": 0.5, "d1_hat": 0.5}.get(name, 0.1))
        ours, paper, coupling = (float(v) for v in f(vals))
        assert abs(ours) <= 1e-9 * max(1.0, abs(coupling))
        assert abs(paper - coupling) <= 1e-9 * max(1.0, abs(coupling))
        assert abs(coupling) > 1e-3  # the dropped term is not negligible at these states


def _l2_dot_weight_gradients(name: str):
    """dL2/dW~ for the law ``name``, with u held as the applied signal (the paper's argument).

    With f2 = W_f*' h + eps_f and g = g_floor + W_g*' h + eps_g, substituting the law in the form
    g_hat u = bracket gives s2' = R + bracket - (g_hat - g) u - f2 + d2, where R collects the
    terms that the bracket cancels. L2' = s2 s2' + W_f~' W_f' / gamma_f2 + W_g~' W_g' / gamma_g.
    """
    d = derive(name)
    T = d.law.terms
    n = T["w_f2"].numel()
    wf_star, wg_star = ca.SX.sym("wf_star", n), ca.SX.sym("wg_star", n)
    wf_tilde, wg_tilde = ca.SX.sym("wf_tilde", n), ca.SX.sym("wg_tilde", n)
    eps_f, eps_g, d2, R, u = (ca.SX.sym(s) for s in ("eps_f", "eps_g", "d2", "R", "u"))
    G = dict(zip(d.controller.gains_type.names(), ca.vertsplit(d.inputs["gains"])))
    h = T["h"]
    g_floor = T["g_hat"] - ca.dot(ca.fmax(T["w_g"], 0), h)  # the paper variant's offset
    hat = ca.vertcat(T["w_f2"], T["w_g"])
    tilde_sub = ca.vertcat(wf_star + wf_tilde, wg_star + wg_tilde)

    def sub(e):
        return ca.substitute(ca.substitute(e, d.inputs["u_applied"], u), hat, tilde_sub)

    f2_true = ca.dot(wf_star, h) + eps_f
    g_true = g_floor + ca.dot(wg_star, h) + eps_g
    s2 = T["s2"]
    bracket = sub(T["bracket"])
    s2_dot = R + bracket - (sub(T["g_hat"]) - g_true) * u - f2_true + d2
    l2_dot = s2 * s2_dot + ca.dot(wf_tilde, sub(T["w_f2_dot"])) / G["gamma_f2"] \
        + ca.dot(wg_tilde, sub(T["w_g_dot_raw"])) / G["gamma_g"]
    grad = ca.vertcat(ca.gradient(l2_dot, wf_tilde), ca.gradient(l2_dot, wg_tilde))
    return d, grad, (wf_star, wg_star, wf_tilde, wg_tilde, eps_f, eps_g, d2, R, u)


def _values_by_name(names, rng, d, plant):
    """Random but physically sensible values for symbols, keyed by name."""
    gains = d.controller.default_gains().to_dict()
    nominal = plant.to_dict()
    pm = 0.5 * (plant.supply_pressure + plant.return_pressure)
    ranges = {"y": 0.015, "v": 0.1, "x1d": 0.015, "x1d_1": 0.1, "x1d_2": 1.0, "d1_hat": 0.5,
              "u": 5.0}
    out = {}
    for nm in names:
        if nm.startswith("nominal."):
            out[nm] = nominal[nm.split(".")[1]]
        elif nm.startswith("gains."):
            out[nm] = gains[nm.split(".")[1]]
        elif nm in ("p1", "p2"):
            out[nm] = pm + rng.uniform(-5e6, 5e6)
        elif nm.startswith("wg"):
            out[nm] = abs(rng.normal()) * 1e6  # inside the projection set W_g >= 0
        elif nm in ranges:
            out[nm] = rng.uniform(-ranges[nm], ranges[nm])
        else:
            out[nm] = rng.normal() * 1e3
    return out


def test_derived_adaptive_laws_cancel_the_weight_terms_of_l2_dot_and_printed_ones_do_not(plant):
    derived, g_derived, _ = _l2_dot_weight_gradients("rbfsmeso")
    _, g_printed, _ = _l2_dot_weight_gradients("rbfsmeso-printed")
    funcs = []
    for grad in (g_derived, g_printed):
        syms = ca.symvar(grad)
        funcs.append((ca.Function("grad", syms, [grad]), [s.name() for s in syms]))
    names = sorted({n for _, ns in funcs for n in ns})
    rng = np.random.default_rng(1)
    for _ in range(10):
        values = _values_by_name(names, rng, derived, plant)
        gd, gp = (np.asarray(f(*[values[n] for n in ns])).ravel() for f, ns in funcs)
        assert np.max(np.abs(gp)) > 1.0  # printed signs leave 2 s2 h and -2 s2 h u
        assert np.max(np.abs(gd)) <= 1e-12 * np.max(np.abs(gp))


def test_alpha_does_not_depend_on_chamber_pressures():
    d = derive("rbfsmeso")
    x = d.inputs["x"]
    assert not ca.depends_on(d.law.terms["alpha"], x[2])
    assert not ca.depends_on(d.law.terms["alpha"], x[3])
    assert ca.depends_on(d.law.terms["alpha_dot"], x[2])  # through x2' = x3/m - ...


@pytest.mark.parametrize("name", ["rbfsmeso", "rbfsmeso-corrected"])
def test_g_hat_is_bounded_away_from_zero(name, plant):
    d = derive(name)
    T = d.law.terms
    f = ca.Function("g", [ca.vertcat(*ca.symvar(T["g_hat"]))], [T["g_hat"]])
    syms = ca.symvar(T["g_hat"])
    rng = np.random.default_rng(2)
    nominal = plant.to_dict()
    gains = d.controller.default_gains().to_dict()
    layout = d.controller.layout
    floor = layout.g_floor_fraction * 0.99
    from ehopt.controllers.rbf import nominal_g_reference

    g_ref = nominal_g_reference(nominal)
    for _ in range(200):
        vals = []
        for s in syms:
            nm = s.name()
            if nm.startswith("nominal."):
                vals.append(nominal[nm.split(".")[1]])
            elif nm.startswith("gains."):
                vals.append(gains[nm.split(".")[1]])
            elif nm.startswith("w_g"):
                vals.append(rng.normal() * 1e7)  # even weights of either sign, far off
            elif nm in ("p1", "p2"):
                vals.append(rng.uniform(0, 3e7))
            else:
                vals.append(rng.normal() * 10)
        assert float(f(vals)) >= floor * g_ref


def test_registry_lists_all_variants():
    from ehopt.controllers import controller_names

    assert {"pid", "rbfsmeso", "rbfsmeso-corrected", "rbfsmeso-printed"} <= set(controller_names())
    assert get_controller("rbfsmeso-corrected").gains_type.__name__ == "CorrectedGains"
