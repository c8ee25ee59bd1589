"""Issue 14 point 1: the upper Dini derivative of a V with kinks (ehopt/verify/dini.py).

Properties: the point form is the one-sided difference quotient of V along the flow (at
generic points and at kinks and ties placed on purpose), and the interval form's enclosure over
a box (degenerate dimensions included) contains the point form at every sampled point."""

import casadi as ca
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from ehopt.verify.dini import dini
from ehopt.verify.expr import parse_expression
from ehopt.verify.interval import IntervalFunction

X = ca.SX.sym("x", 2)
NAMES = {"x": X[0], "y": X[1]}

leaf = st.sampled_from(["x", "y", "(x - 0.5)", "(y + 0.25)", "0.75", "(x*y)"])


def _expr(depth):
    if depth == 0:
        return leaf
    sub = _expr(depth - 1)
    return st.one_of(
        leaf,
        st.builds(lambda a: f"abs({a})", sub),
        st.builds(lambda a, b: f"max({a}, {b})", sub, sub),
        st.builds(lambda a, b: f"min({a}, {b})", sub, sub),
        st.builds(lambda a, b: f"({a} + {b})", sub, sub),
        st.builds(lambda a, b: f"({a} * {b})", sub, sub),
        st.builds(lambda a: f"atan({a})", sub),
        st.builds(lambda a: f"({a})^2", sub),
    )


directions = st.tuples(st.sampled_from([-1.0, -0.5, 0.0, 0.5, 1.0, 2.0]),
                       st.sampled_from([-1.0, -0.5, 0.0, 0.5, 1.0]))
# points on the kinks of the leaves (x = 0.5, y = -0.25, x = y, 0) and generic ones
coords = st.sampled_from([-1.0, -0.25, 0.0, 0.25, 0.5, 0.75, 0.3125, -0.6875])


def _forms(text, f):
    V = parse_expression(text, NAMES)
    fx = ca.DM(list(f))
    point, interval, kappas = dini(V, [X], X, fx)
    k = ca.vertcat(*kappas) if kappas else ca.SX(0, 1)
    return (ca.Function("V", [X], [V]), ca.Function("P", [X], [point]),
            ca.Function("I", [X, k], [interval]), len(kappas))


@settings(max_examples=40, deadline=None)
@given(_expr(3), directions, coords, coords)
def test_point_form_is_the_one_sided_difference_quotient(text, f, a, b):
    Vf, P, _, _ = _forms(text, f)
    z = np.array([a, b])
    d = np.array(f)
    v0 = float(Vf(z))
    exact = float(P(z))
    # V is piecewise polynomial/atan: the quotient converges linearly in h from the right
    q = [(float(Vf(z + h * d)) - v0) / h for h in (1e-6, 1e-7)]
    tol = 1e-4 * (1 + abs(exact))
    assert abs(q[0] - exact) < tol or abs(q[1] - exact) < tol, (text, z, q, exact)


@settings(max_examples=40, deadline=None)
@given(_expr(3), directions, coords, coords, st.sampled_from([0.0, 0.0, 0.125, 0.5]),
       st.sampled_from([0.0, 0.25, 0.5]))
def test_interval_form_encloses_the_point_form(text, f, a, b, wa, wb):
    _, P, I, nk = _forms(text, f)
    F = IntervalFunction(I)
    lo, hi = np.array([a, b]), np.array([a + wa, b + wb])
    (c_lo,), (c_hi,) = F([lo, -np.ones(nk)], [hi, np.ones(nk)])
    rng = np.random.default_rng(0)
    pts = [lo, hi, np.array([a, b + wb]), np.array([a + wa, b])]
    pts += [lo + (hi - lo) * rng.random(2) for _ in range(8)]
    for z in pts:
        v = float(P(z))
        slack = 1e-9 * (1 + abs(v))
        assert c_lo[0, 0] - slack <= v <= c_hi[0, 0] + slack, (text, z, v, c_lo, c_hi)
