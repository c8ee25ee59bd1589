"""The adaptive law's simulated weight rates are projected(derived - sigma W) (issue 16 point 7).

The closed loop's own state derivatives of the weights are compared, at random states, with the
derived rate (the same loop at sigma = 0, weights inside the box: the rate tests/test_adaptive.py
derives from the Lyapunov function), minus sigma W, then projected onto the box
|W_f,j| <= w_f2_max, |W_g,j| <= g_ref: inside, at the edge pointing out (stopped) and pointing
in (kept). A build with +sigma W or without projection fails
(``python tests/mutants.py adaptive-plus-sigma-no-projection``).
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from ehopt import PlantParams, build_closed_loop, load_scenario
from ehopt.controllers.rbf import nominal_g_reference


def _project(w, rate, bound):
    return np.where((np.abs(w) < bound) | (w * rate < 0), rate, 0.0)


@pytest.fixture(scope="module")
def loop():
    return build_closed_loop("rbfsmeso-adaptive")


@pytest.fixture(scope="module")
def derived(loop):
    """``D(x, t, p)``: the derived weight rates [W_f' ; W_g'] (no leak, no projection) of the
    law's own terms, with the applied (saturated) command and the scenario's signals of t."""
    sym, T = loop.symbols, loop.law.terms
    e = ca.vertcat(T["w_f2_dot_derived"], T["w_g_dot_raw"])
    e = ca.substitute(e, sym["u_applied"], sym["u"])
    sig = sym["scenario"]
    free = {v.name(): v for v in ca.symvar(e)}
    pairs = list(zip(sym["reference"], sig.reference))
    pairs += [(free[n], x) for n, x in (("rod_force", sig.rod_force), ("load", sig.load))
              if n in free]
    e = ca.substitute(e, ca.vertcat(*[a for a, _ in pairs]), ca.vertcat(*[b for _, b in pairs]))
    f = ca.Function("derived", [sym["x"], sym["t"], sym["p"]], [e])
    assert not f.has_free()
    return f


def test_weight_rates_are_projected_derived_minus_sigma_w(loop, derived):
    names = list(loop.state_names)
    jf = [i for i, n in enumerate(names) if n.startswith("w_f2_")]
    jg = [i for i, n in enumerate(names) if n.startswith("w_g_")]
    assert len(jf) == len(jg) > 0
    G = loop.controller.default_gains().replace(sigma_f2=0.5, sigma_g=0.3)
    bf, bg = G.w_f2_max, nominal_g_reference(PlantParams().to_dict())
    sc = load_scenario("high-speed")
    p = loop.pack(PlantParams(), G, sc)
    rng = np.random.default_rng(4)
    stops = kept = 0
    for trial in range(12):
        x = loop.initial_state(PlantParams(), G, sc)
        x[:4] = [rng.uniform(-0.01, 0.01), rng.uniform(-0.05, 0.05),
                 14e6 + rng.uniform(-3e6, 3e6), 14e6 + rng.uniform(-3e6, 3e6)]
        x[4:7] += rng.normal(size=3) * [1e-5, 1e-3, 1e-1]
        x[jf] = rng.uniform(-0.5, 0.5, len(jf)) * bf
        x[jg] = rng.uniform(-0.5, 0.5, len(jg)) * bg
        t = rng.uniform(0.1, 5.0)
        # inside the box; then every other weight on the edge along its rate (stopped unless
        # the leak turns it), the others on the edge against it (kept)
        d = np.asarray(derived(x, t, p)).ravel()
        xe = x.copy()
        for j_set, dj, bound in ((jf, d[:len(jf)], bf), (jg, d[len(jf):], bg)):
            sgn = np.where(dj >= 0, 1.0, -1.0)
            out_ = np.arange(len(j_set)) % 2 == trial % 2
            xe[j_set] = np.where(out_, sgn, -sgn) * bound
        for state in (x, xe):
            d = np.asarray(derived(state, t, p)).ravel()
            got = np.asarray(loop.rhs(state, t, p)).ravel()
            for j_set, dj, bound, sigma in ((jf, d[:len(jf)], bf, G.sigma_f2),
                                            (jg, d[len(jf):], bg, G.sigma_g)):
                assert np.abs(dj).max() > 0
                w = state[j_set]
                want = _project(w, dj - sigma * w, bound)
                np.testing.assert_allclose(got[j_set], want, rtol=1e-9,
                                           atol=1e-12 * np.abs(dj).max())
                if state is xe:
                    stops += int(np.sum(want == 0))
                    kept += int(np.sum(want != 0))
    assert stops > 20 and kept > 20  # both sides of the projection were exercised
