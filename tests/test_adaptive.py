"""The learning RBFSMESO law: its adaptive laws follow from its Lyapunov function (by AD)."""

import casadi as ca
import numpy as np
import pytest

from ehopt import PlantParams, build_closed_loop, load_scenario
from ehopt.controllers import AdaptiveGains, controller_names
from ehopt.plant import design_f2, design_g


def _lyapunov_gradient(name: str):
    """d L2'/d W* for L2 = s2^2/2 + |W_f - W_f*|^2/(2 gf) + |W_g - W_g*|^2/(2 gg), evaluated
    along the design model whose residuals the networks can represent exactly:
    f2 = f2_model + W_f*' h, g = g_model + W_g*' h, d1 = d1_hat, d2 = 0 (no saturation)."""
    loop = build_closed_loop(name)
    T, sym = loop.law.terms, loop.symbols
    N, G = sym["nominal"], sym["gains"]
    x, ref, u_app = sym["x_plant"], sym["reference"], sym["u_applied"]
    n = T["h"].numel()
    wf_star, wg_star = ca.SX.sym("wf_star", n), ca.SX.sym("wg_star", n)
    u = T["u"]
    x3 = N["area"] * (x[2] - x[3])
    f2_true = design_f2(x[0], x[1], x3, N) + ca.dot(wf_star, T["h"])
    g_true = design_g(u, x[0], x[2], x[3], N) + ca.dot(wg_star, T["h"])
    x3_dot = g_true * u - f2_true
    p_rate = x3_dot / (2 * N["area"])
    deps = ca.vertcat(x, T["eso_state"], *ref[:-1], sym["t"])
    rates = ca.vertcat(x[1], T["x2_dot_estimate"], p_rate, -p_rate,
                       ca.substitute(T["eso_dot"], u_app, u), *ref[1:], 1)
    flip = ca.SX.sym("flip")  # -1 flips the adaptive-law signs: the check must then fail
    s2 = T["s2"]
    s2_dot = ca.jtimes(s2, deps, rates)
    wf_rate = T.get("w_f2_dot_derived", T["w_f2_dot"])
    wg_rate = ca.substitute(T["w_g_dot_raw"], u_app, u)
    L_dot = (s2 * s2_dot
             + flip * ca.dot(T["w_f2"] - wf_star, wf_rate) / G["gamma_f2"]
             + flip * ca.dot(T["w_g"] - wg_star, wg_rate) / G["gamma_g"])
    grad = ca.vertcat(ca.gradient(L_dot, wf_star), ca.gradient(L_dot, wg_star))
    scale = ca.vertcat(ca.fabs(s2) * ca.vertcat(T["h"], ca.fabs(u) * T["h"]))
    ins = [x, T["eso_state"], ca.vertcat(*ref), T["w_f2"], T["w_g"], wf_star, wg_star, sym["p"],
           sym["t"], flip]
    return loop, ca.Function("grad", ins, [grad, scale, T["g_hat"],
                                           design_g(u, x[0], x[2], x[3], N)])


@pytest.fixture(scope="module")
def adaptive():
    return _lyapunov_gradient("rbfsmeso-adaptive")


def test_weight_errors_cancel_from_the_lyapunov_derivative(adaptive):
    loop, grad = adaptive
    rng = np.random.default_rng(7)
    gains = loop.controller.default_gains()
    p = loop.pack(PlantParams(), gains, load_scenario("high-speed"))
    n = loop.law.terms["h"].numel()
    checked = 0
    for _ in range(20):
        pm = 14e6
        x = np.array([rng.uniform(-0.015, 0.015), rng.uniform(-0.09, 0.09),
                      pm + rng.uniform(-4e6, 4e6), pm + rng.uniform(-4e6, 4e6)])
        eso = rng.normal(size=3) * [1e-4, 1e-3, 1e-2]
        ref = rng.normal(size=5) * [0.01, 0.05, 0.3, 2.0, 10.0]
        wf, wg = rng.normal(size=n) * 1e5, rng.normal(size=n) * 1e8
        ws_f, ws_g = rng.normal(size=n) * 1e5, rng.normal(size=n) * 1e8
        g, scale, g_hat, g_model = (np.asarray(v).ravel() for v in
                                    grad(x, eso, ref, wf, wg, ws_f, ws_g, p, 0.3, 1.0))
        if g_hat[0] <= 1.0001 * max(0.2 * g_model[0], 0):  # floor of g_hat active: skip
            continue
        assert np.all(np.abs(g) <= 1e-9 * (scale + 1.0))
        checked += 1
    assert checked >= 10


def test_the_check_fails_with_the_wrong_signs(adaptive):
    loop, grad = adaptive
    p = loop.pack(PlantParams(), loop.controller.default_gains(), load_scenario("high-speed"))
    n = loop.law.terms["h"].numel()
    x = np.array([0.004, 0.05, 16e6, 12e6])
    z = np.zeros(n)
    g, scale, *_ = (np.asarray(v).ravel() for v in
                    grad(x, np.zeros(3), [0.003, 0.04, 0.1, 1, 1], z, z, z, z, p, 0.3, -1.0))
    assert np.max(np.abs(g) / (scale + 1.0)) > 0.5


def test_projection_stops_outward_rates_only():
    from ehopt.controllers.adaptive import _project

    w, r = ca.SX.sym("w"), ca.SX.sym("r")
    f = ca.Function("f", [w, r], [_project(w, r, 2.0)])
    assert float(f(1.0, 5.0)) == 5.0  # inside: unchanged
    assert float(f(2.0, 5.0)) == 0.0  # at the bound, outwards: stopped
    assert float(f(2.5, -5.0)) == -5.0  # outside, inwards: allowed back
    assert float(f(-2.0, -1.0)) == 0.0
    assert "rbfsmeso-adaptive" in controller_names()
    g = AdaptiveGains()
    assert g.sigma_f2 > 0 and g.sigma_g > 0 and g.w_f2_max > 0
