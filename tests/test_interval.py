"""Tests of the sound interval evaluator :mod:`ehopt.verify.interval`."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ehopt.verify.interval import IntervalFunction

INF = math.inf
WHOLE = (-INF, INF)
PI = math.pi


def _scalar_function(expr_fn, n):
    xs = [ca.SX.sym(f"x{i}") for i in range(n)]
    return ca.Function("f", xs, [expr_fn(*xs)])


def _ops(f):
    return {f.instruction_id(k) for k in range(f.n_instructions())}


def enclose(expr_fn, *boxes, op=None):
    """Enclosure (lo, hi) of a scalar expression of len(boxes) scalars over one box."""
    f = _scalar_function(expr_fn, len(boxes))
    if op is not None:  # make sure the case really exercises the instruction under test
        assert op in _ops(f), f"{op} not in the instructions of {expr_fn}"
    lo, hi = IntervalFunction(f)([np.array([b[0]]) for b in boxes],
                                 [np.array([b[1]]) for b in boxes])
    return float(lo[0][0, 0]), float(hi[0][0, 0])


def assert_encloses(got, expected, rtol=1e-9):
    """got contains expected, and is no wider than expected plus a small tolerance."""
    lo, hi = got
    elo, ehi = expected
    assert not (math.isnan(lo) or math.isnan(hi))
    assert lo <= elo and hi >= ehi, f"{got} does not contain {expected}"
    if expected == WHOLE:
        return
    if math.isfinite(elo):
        assert lo >= elo - rtol * (1 + abs(elo)), f"{got} is too wide for {expected}"
    if math.isfinite(ehi):
        assert hi <= ehi + rtol * (1 + abs(ehi)), f"{got} is too wide for {expected}"


UNIT_CASES = [
    # (id, expression, boxes, expected enclosure, op that must appear)
    ("add", lambda x, y: x + y, [(1, 2), (3, 4)], (4, 6), ca.OP_ADD),
    ("sub", lambda x, y: x - y, [(1, 2), (3, 4)], (-3, -1), ca.OP_SUB),
    ("mul-straddle", lambda x, y: x * y, [(-1, 2), (-3, 4)], (-6, 8), ca.OP_MUL),
    ("mul-inf", lambda x, y: x * y, [(1, 2), (-1, INF)], (-2, INF), ca.OP_MUL),
    # the float product 0*inf at the corner (0, inf) is NaN, so the result is undefined there
    ("mul-0-inf", lambda x, y: x * y, [(0, 1), (1, INF)], WHOLE, ca.OP_MUL),
    ("div", lambda x, y: x / y, [(1, 2), (4, 8)], (0.125, 0.5), ca.OP_DIV),
    ("div-neg", lambda x, y: x / y, [(1, 2), (-8, -4)], (-0.5, -0.125), ca.OP_DIV),
    ("div-by-0-straddle", lambda x, y: x / y, [(1, 2), (-1, 1)], WHOLE, ca.OP_DIV),
    ("div-by-0-endpoint", lambda x, y: x / y, [(1, 2), (0, 1)], WHOLE, ca.OP_DIV),
    ("inv", lambda x: 1 / x, [(2, 4)], (0.25, 0.5), ca.OP_INV),
    ("inv-straddle", lambda x: 1 / x, [(-1, 1)], WHOLE, ca.OP_INV),
    ("neg", lambda x: -x, [(1, 2)], (-2, -1), ca.OP_NEG),
    ("twice", lambda x: 2 * x, [(1, 2)], (2, 4), ca.OP_TWICE),
    ("sq-straddle", lambda x: x**2, [(-2, 1)], (0, 4), ca.OP_SQ),
    ("sq-neg", lambda x: x**2, [(-3, -2)], (4, 9), ca.OP_SQ),
    ("fabs-straddle", ca.fabs, [(-2, 1)], (0, 2), ca.OP_FABS),
    ("fabs-neg", ca.fabs, [(-3, -2)], (2, 3), ca.OP_FABS),
    # CasADi lowers integer exponents up to 100 to SQ/MUL/INV, so use larger ones here.
    ("constpow-even", lambda x: ca.constpow(x, 102), [(-2, 1)], (0, 2.0**102), ca.OP_CONSTPOW),
    ("constpow-even-neg", lambda x: ca.constpow(x, 102), [(-2, -1)], (1, 2.0**102),
     ca.OP_CONSTPOW),
    ("constpow-odd", lambda x: ca.constpow(x, 101), [(-2, 1)], (-(2.0**101), 1), ca.OP_CONSTPOW),
    ("constpow-odd-neg", lambda x: ca.constpow(x, 101), [(-2, -1)], (-(2.0**101), -1),
     ca.OP_CONSTPOW),
    ("constpow-m101-straddle", lambda x: ca.constpow(x, -101), [(-2, 1)], WHOLE,
     ca.OP_CONSTPOW),
    ("constpow-m101-neg", lambda x: ca.constpow(x, -101), [(-2, -1)], (-1, -(2.0**-101)),
     ca.OP_CONSTPOW),
    ("constpow-m102-straddle", lambda x: ca.constpow(x, -102), [(-2, 1)], (2.0**-102, INF),
     ca.OP_CONSTPOW),
    ("pow-odd-straddle", ca.power, [(-2, 1), (3, 3)], (-8, 1), ca.OP_POW),
    ("pow-even-straddle", ca.power, [(-2, 1), (4, 4)], (0, 16), ca.OP_POW),
    ("pow-m1-straddle", ca.power, [(-2, 1), (-1, -1)], WHOLE, ca.OP_POW),
    ("pow-m2-straddle", ca.power, [(-2, 1), (-2, -2)], (0.25, INF), ca.OP_POW),
    ("sq-via-mul-cube", lambda x: x**3, [(-2, 1)], (-8, 4), ca.OP_MUL),
    ("constpow-half-neg", lambda x: ca.constpow(x, 0.25), [(-1, 16)], WHOLE, ca.OP_CONSTPOW),
    ("constpow-half", lambda x: ca.constpow(x, 0.25), [(1, 16)], (1, 2), ca.OP_CONSTPOW),
    ("pow-0", ca.power, [(-1, 16), (0, 0)], (1, 1), ca.OP_POW),
    ("pow-negbase-int3", ca.power, [(-2, -1), (3, 3)], (-8, -1), ca.OP_POW),
    ("pow-negbase-int2", ca.power, [(-2, -1), (2, 2)], (1, 4), ca.OP_POW),
    ("pow-negbase-intm1", ca.power, [(-2, -1), (-1, -1)], (-1, -0.5), ca.OP_POW),
    ("pow-negbase-frac", ca.power, [(-2, -1), (0.5, 0.5)], WHOLE, ca.OP_POW),
    ("pow-interval-exp", ca.power, [(2, 3), (1, 2)], (2, 9), ca.OP_POW),
    ("pow-interval-exp-lt1", ca.power, [(0.25, 0.5), (1, 2)], (0.0625, 0.5), ca.OP_POW),
    ("pow-interval-exp-negbase", ca.power, [(-1, 2), (1, 2)], WHOLE, ca.OP_POW),
    ("sqrt", ca.sqrt, [(0, 4)], (0, 2), ca.OP_SQRT),
    ("sqrt-domain", ca.sqrt, [(-1, 4)], WHOLE, ca.OP_SQRT),
    ("log", ca.log, [(1, math.e)], (0, 1), ca.OP_LOG),
    ("log-domain", ca.log, [(-1, 1)], WHOLE, ca.OP_LOG),
    ("log-zero", ca.log, [(0, 1)], (-INF, 0), ca.OP_LOG),
    ("log1p-domain", ca.log1p, [(-2, 1)], WHOLE, ca.OP_LOG1P),
    ("exp", ca.exp, [(0, 1)], (1, math.e), ca.OP_EXP),
    ("exp-overflow", ca.exp, [(0, 1000)], (1, INF), ca.OP_EXP),
    ("expm1", ca.expm1, [(-1, 1)], (math.expm1(-1), math.expm1(1)), ca.OP_EXPM1),
    ("sin-max", ca.sin, [(1, 2)], (math.sin(1), 1), ca.OP_SIN),
    ("sin-min", ca.sin, [(-2, -1)], (-1, math.sin(-1)), ca.OP_SIN),
    ("sin-both", ca.sin, [(1, 5)], (-1, 1), ca.OP_SIN),
    ("sin-mono", ca.sin, [(0.1, 0.2)], (math.sin(0.1), math.sin(0.2)), ca.OP_SIN),
    ("sin-wide", ca.sin, [(0, 7)], (-1, 1), ca.OP_SIN),
    ("sin-inf", ca.sin, [(0, INF)], WHOLE, ca.OP_SIN),  # sin(inf) is NaN
    ("sin-far", ca.sin, [(1000.1, 1000.2)], (math.sin(1000.1), math.sin(1000.2)), ca.OP_SIN),
    ("cos-max", ca.cos, [(-1, 1)], (math.cos(1), 1), ca.OP_COS),
    ("cos-min", ca.cos, [(3, 3.5)], (-1, max(math.cos(3), math.cos(3.5))), ca.OP_COS),
    ("cos-mono", ca.cos, [(0.5, 1)], (math.cos(1), math.cos(0.5)), ca.OP_COS),
    ("tan-pole", ca.tan, [(1, 2)], WHOLE, ca.OP_TAN),
    ("tan-pole-neg", ca.tan, [(-1.6, -1.5)], WHOLE, ca.OP_TAN),
    ("tan", ca.tan, [(-1, 1)], (math.tan(-1), math.tan(1)), ca.OP_TAN),
    ("tan-branch2", ca.tan, [(2, 4)], (math.tan(2), math.tan(4)), ca.OP_TAN),
    ("asin", ca.asin, [(-1, 0.5)], (-PI / 2, math.asin(0.5)), ca.OP_ASIN),
    ("asin-domain", ca.asin, [(-2, 0)], WHOLE, ca.OP_ASIN),
    ("acos", ca.acos, [(0, 1)], (0, PI / 2), ca.OP_ACOS),
    ("acos-domain", ca.acos, [(0, 1.5)], WHOLE, ca.OP_ACOS),
    ("atan", ca.atan, [(-INF, 1)], (-PI / 2, PI / 4), ca.OP_ATAN),
    ("atan-whole-input", ca.atan, [(-INF, INF)], (-PI / 2, PI / 2), ca.OP_ATAN),
    ("sinh", ca.sinh, [(-1, 2)], (math.sinh(-1), math.sinh(2)), ca.OP_SINH),
    ("cosh-straddle", ca.cosh, [(-1, 2)], (1, math.cosh(2)), ca.OP_COSH),
    ("cosh-neg", ca.cosh, [(-2, -1)], (math.cosh(1), math.cosh(2)), ca.OP_COSH),
    ("tanh", ca.tanh, [(-1, INF)], (math.tanh(-1), 1), ca.OP_TANH),
    ("asinh", ca.asinh, [(-1, 2)], (math.asinh(-1), math.asinh(2)), ca.OP_ASINH),
    ("acosh", ca.acosh, [(1, 2)], (0, math.acosh(2)), ca.OP_ACOSH),
    ("acosh-domain", ca.acosh, [(0, 2)], WHOLE, ca.OP_ACOSH),
    ("atanh", ca.atanh, [(-0.5, 0.5)], (math.atanh(-0.5), math.atanh(0.5)), ca.OP_ATANH),
    ("atanh-domain", ca.atanh, [(-0.5, 1.5)], WHOLE, ca.OP_ATANH),
    ("erf", ca.erf, [(-1, 2)], (math.erf(-1), math.erf(2)), ca.OP_ERF),
    ("sign", ca.sign, [(-2, 3)], (-1, 1), ca.OP_SIGN),
    ("sign-pos", ca.sign, [(2, 3)], (1, 1), ca.OP_SIGN),
    ("floor", ca.floor, [(-1.5, 2.5)], (-2, 2), ca.OP_FLOOR),
    ("ceil", ca.ceil, [(-1.5, 2.5)], (-1, 3), ca.OP_CEIL),
    ("copysign-pos", ca.copysign, [(-3, 2), (1, 2)], (0, 3), ca.OP_COPYSIGN),
    ("copysign-neg", ca.copysign, [(-3, 2), (-2, -1)], (-3, 0), ca.OP_COPYSIGN),
    ("copysign-zero", ca.copysign, [(1, 2), (0, 1)], (-2, 2), ca.OP_COPYSIGN),
    ("fmin", ca.fmin, [(0, 3), (1, 2)], (0, 2), ca.OP_FMIN),
    ("fmax", ca.fmax, [(0, 3), (1, 2)], (1, 3), ca.OP_FMAX),
    ("hypot", ca.hypot, [(-3, 1), (4, 5)], (4, math.hypot(3, 5)), ca.OP_HYPOT),
    ("hypot-origin", ca.hypot, [(-3, 1), (-1, 2)], (0, math.hypot(3, 2)), ca.OP_HYPOT),
    ("atan2-right", ca.atan2, [(-1, 1), (1, 2)], (-PI / 4, PI / 4), ca.OP_ATAN2),
    ("atan2-upper", ca.atan2, [(1, 2), (-1, 1)], (math.atan2(1, 1), math.atan2(1, -1)),
     ca.OP_ATAN2),
    ("atan2-cut", ca.atan2, [(-1, 1), (-2, -1)], (-PI, PI), ca.OP_ATAN2),
    ("atan2-origin", ca.atan2, [(-1, 1), (-1, 1)], (-PI, PI), ca.OP_ATAN2),
    ("lt-true", lambda x, y: x < y, [(0, 1), (2, 3)], (1, 1), ca.OP_LT),
    ("lt-false", lambda x, y: x < y, [(2, 3), (0, 2)], (0, 0), ca.OP_LT),
    ("lt-undecided", lambda x, y: x < y, [(0, 2), (1, 3)], (0, 1), ca.OP_LT),
    ("lt-touching", lambda x, y: x < y, [(0, 1), (1, 2)], (0, 1), ca.OP_LT),
    ("le-touching", lambda x, y: x <= y, [(0, 1), (1, 2)], (1, 1), ca.OP_LE),
    ("le-false", lambda x, y: x <= y, [(2, 3), (0, 1)], (0, 0), ca.OP_LE),
    ("eq-point", lambda x, y: x == y, [(1, 1), (1, 1)], (1, 1), ca.OP_EQ),
    ("eq-disjoint", lambda x, y: x == y, [(0, 1), (2, 3)], (0, 0), ca.OP_EQ),
    ("eq-overlap", lambda x, y: x == y, [(0, 2), (1, 3)], (0, 1), ca.OP_EQ),
    ("ne-disjoint", lambda x, y: x != y, [(0, 1), (2, 3)], (1, 1), ca.OP_NE),
    ("ne-point", lambda x, y: x != y, [(1, 1), (1, 1)], (0, 0), ca.OP_NE),
    ("not-zero", ca.logic_not, [(0, 0)], (1, 1), ca.OP_NOT),
    ("not-nonzero", ca.logic_not, [(-2, -1)], (0, 0), ca.OP_NOT),
    ("not-undecided", ca.logic_not, [(0, 1)], (0, 1), ca.OP_NOT),
    ("and", ca.logic_and, [(1, 2), (-2, -1)], (1, 1), ca.OP_AND),
    ("and-false", ca.logic_and, [(0, 0), (-1, 1)], (0, 0), ca.OP_AND),
    ("or", ca.logic_or, [(0, 0), (-1, 1)], (0, 1), ca.OP_OR),
    ("or-true", ca.logic_or, [(0, 1), (2, 3)], (1, 1), ca.OP_OR),
    ("if-else-undecided", lambda x, y: ca.if_else(x > 0, y, -y), [(-1, 1), (1, 2)], (-2, 2),
     ca.OP_IF_ELSE_ZERO),
    ("if-else-true", lambda x, y: ca.if_else(x > 0, y, -y), [(1, 2), (1, 2)], (1, 2),
     ca.OP_IF_ELSE_ZERO),
    ("if-else-false", lambda x, y: ca.if_else(x > 0, y, -y), [(-2, -1), (1, 2)], (-2, -1),
     ca.OP_IF_ELSE_ZERO),
    ("if-else-guarded-domain", lambda x: ca.if_else(x > 0, ca.sqrt(x), 0), [(-2, -1)], (0, 0),
     ca.OP_IF_ELSE_ZERO),
    # Float operations that turn a NaN operand into a number: fmax(NaN, y) = y, NaN < y is
    # false, NaN != y is true, NaN is truthy, pow(NaN, 0) = 1. Here sqrt(x) is NaN for x < 0,
    # so sqrt gives [-inf, inf] (flagged as possibly NaN) and atan [-pi/2, pi/2] (still flagged).
    ("nan-fmax", lambda x, y: ca.fmax(ca.atan(ca.sqrt(x)), y), [(-1, 1), (-5, -4)], (-5, PI / 2),
     ca.OP_FMAX),
    ("nan-fmin", lambda x, y: ca.fmin(ca.atan(ca.sqrt(x)), y), [(-1, 1), (4, 5)], (-PI / 2, 5),
     ca.OP_FMIN),
    ("nan-fmax-defined", lambda x, y: ca.fmax(ca.atan(ca.sqrt(x)), y), [(0, 1), (-5, -4)],
     (0, PI / 4), ca.OP_FMAX),
    ("nan-lt", lambda x: ca.atan(ca.sqrt(x)) < 2, [(-1, 1)], (0, 1), ca.OP_LT),
    ("nan-ne", lambda x: ca.atan(ca.sqrt(x)) != 2, [(-1, 1)], (1, 1), ca.OP_NE),
    ("nan-not", lambda x: ca.logic_not(ca.atan(ca.sqrt(x)) + 2), [(-1, 1)], (0, 0), ca.OP_NOT),
    ("nan-if-else-cond", lambda x, y: ca.if_else(ca.atan(ca.sqrt(x)), y, 0), [(-1, 0), (2, 3)],
     (0, 3), ca.OP_IF_ELSE_ZERO),
    ("nan-pow-0", lambda x, y: ca.power(ca.atan(ca.sqrt(x)) + 2, y), [(-1, 1), (0, 0)], (1, 1),
     ca.OP_POW),
    ("nan-propagates", lambda x: ca.atan(ca.sqrt(x)), [(-1, 1)], WHOLE, ca.OP_ATAN),
]


@pytest.mark.parametrize("expr,boxes,expected,op", [c[1:] for c in UNIT_CASES],
                         ids=[c[0] for c in UNIT_CASES])
def test_unit_operation(expr, boxes, expected, op):
    assert_encloses(enclose(expr, *boxes, op=op), expected)


def test_degenerate_boxes_are_tight():
    lo, hi = enclose(lambda x, y: ca.sin(x) * ca.exp(y), (0.7, 0.7), (-0.3, -0.3))
    v = math.sin(0.7) * math.exp(-0.3)
    assert lo <= v <= hi
    assert hi - lo <= 1e-14


def test_nan_input_gives_whole_output():
    x = ca.SX.sym("x", 2)
    f = ca.Function("f", [x], [ca.vertcat(x[0] + 1, x[1] * 2, ca.sin(x[0]), x[0] < 0)])
    lo, hi = IntervalFunction(f)([np.array([[np.nan, 0.0], [1.0, 1.0]])],
                                 [np.array([[1.0, 1.0], [2.0, np.nan]])])
    lo, hi = lo[0], hi[0]
    assert not np.isnan(lo).any() and not np.isnan(hi).any()
    # box 0: x0 has a NaN bound, so everything computed from it is whole...
    assert np.all(lo[:3, 0] == [-INF, 2.0, -INF]) and np.all(hi[:3, 0] == [INF, 4.0, INF])
    # ...except a comparison, whose result is always a sub-interval of [0, 1]
    assert (lo[3, 0], hi[3, 0]) == (0.0, 1.0)
    # box 1: only x1 is unknown
    assert (lo[1, 1], hi[1, 1]) == (-INF, INF) and lo[0, 1] <= 1 and hi[0, 1] >= 2


def test_shapes_and_broadcasting():
    x, p = ca.SX.sym("x", 3), ca.SX.sym("p")
    f = ca.Function("f", [x, p], [ca.sum1(x) * p, ca.vertcat(x[0], p)])
    F = IntervalFunction(f)
    assert (F.n_in, F.n_out) == (2, 2)
    lo, hi = F([np.zeros((3, 5)), np.array([2.0])], [np.ones((3, 5)), np.array([[2.0]])])
    assert [a.shape for a in lo] == [(1, 5), (2, 5)] and [a.shape for a in hi] == [(1, 5), (2, 5)]
    assert np.all(lo[0] <= 0) and np.all(hi[0] >= 6) and np.all(hi[0] <= 6 + 1e-12)
    lo1, _ = F([np.zeros(3), np.array([2.0])], [np.ones(3), np.array([2.0])])
    assert lo1[0].shape == (1, 1)
    with pytest.raises(ValueError):
        F([np.zeros((2, 5)), np.array([2.0])], [np.ones((2, 5)), np.array([2.0])])
    with pytest.raises(ValueError):
        F([np.ones(3), np.array([2.0])], [np.zeros(3), np.array([2.0])])


def test_mx_function_is_expanded():
    x = ca.MX.sym("x", 2)
    f = ca.Function("f", [x], [ca.sin(x[0]) * x[1]])
    lo, hi = IntervalFunction(f)([np.array([0.0, 1.0])], [np.array([PI / 2, 2.0])])
    assert lo[0][0, 0] <= 0 and hi[0][0, 0] >= 2 and hi[0][0, 0] < 2 + 1e-12


# OP_ERFINV is left out on purpose: CasADi evaluates it with an approximation that is only
# accurate to ~3e-6 relative, so an enclosure built from scipy's erfinv would miss its values.
@pytest.mark.parametrize("op_name,expr", [("OP_FMOD", ca.fmod), ("OP_REMAINDER", ca.remainder),
                                          ("OP_ERFINV", lambda x, y: ca.erfinv(x) + y)])
def test_unsupported_op_raises_at_construction(op_name, expr):
    f = _scalar_function(expr, 2)
    with pytest.raises(ValueError, match=op_name):
        IntervalFunction(f)


# --- point evaluation agrees with CasADi ----------------------------------------------------

POINT_FUNCTIONS = [
    lambda x, y, z: ca.if_else(x > 0, ca.atan(y), ca.sqrt(y**2 + 1)),
    lambda x, y, z: ca.sin(x) * ca.exp(y) / (1 + z**2) + ca.cos(x * y) - ca.tanh(z),
    lambda x, y, z: ca.power(ca.fabs(x) + 0.1, y) + ca.constpow(z, 3) + ca.atan2(x, y),
    lambda x, y, z: ca.hypot(x, y) + ca.fmin(x, z) * ca.fmax(y, z) + ca.copysign(x, z),
    lambda x, y, z: ca.erf(x) + ca.asinh(y) + ca.log1p(x**2) + ca.expm1(-z**2) + ca.sign(z),
    lambda x, y, z: ca.logic_and(x < y, ca.logic_or(y <= z, x == z)) + ca.logic_not(x != y)
    + ca.floor(3 * x) + ca.ceil(y) + ca.cosh(z) + ca.sinh(x) + 1 / (x - 7),
]


@pytest.mark.parametrize("k", range(len(POINT_FUNCTIONS)))
def test_point_matches_casadi(k):
    f = _scalar_function(POINT_FUNCTIONS[k], 3)
    F = IntervalFunction(f)
    rng = np.random.default_rng(k)
    pts = rng.uniform(-3, 3, (3, 200))
    pts[:, :10] = np.round(pts[:, :10])  # exercise ties in comparisons, floor and sign
    got = F.point([pts[i][None, :] for i in range(3)])[0][0]
    want = np.asarray(f(*[pts[i][None, :] for i in range(3)])).ravel()
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-300)


# --- soundness on random expressions (hypothesis) -------------------------------------------

UNARY = {
    "neg": lambda a: -a, "twice": lambda a: 2 * a, "sq": lambda a: a**2, "sqrt": ca.sqrt,
    "inv": lambda a: 1 / a, "exp": ca.exp, "log": ca.log, "sin": ca.sin, "cos": ca.cos,
    "tan": ca.tan, "asin": ca.asin, "acos": ca.acos, "atan": ca.atan, "sinh": ca.sinh,
    "cosh": ca.cosh, "tanh": ca.tanh, "asinh": ca.asinh, "acosh": ca.acosh, "atanh": ca.atanh,
    "fabs": ca.fabs, "sign": ca.sign, "floor": ca.floor, "ceil": ca.ceil, "not": ca.logic_not,
    "log1p": ca.log1p, "expm1": ca.expm1, "erf": ca.erf,
    "pow3": lambda a: ca.constpow(a, 3), "pow4": lambda a: ca.constpow(a, 4),
    "powm1": lambda a: ca.constpow(a, -1), "powm2": lambda a: ca.constpow(a, -2),
    "pow.25": lambda a: ca.constpow(a, 0.25), "pow1.5": lambda a: a**1.5,
    "powm.5": lambda a: ca.constpow(a, -0.5), "pow101": lambda a: ca.constpow(a, 101),
    "powm102": lambda a: ca.constpow(a, -102),
}
BINARY = {
    "add": lambda a, b: a + b, "sub": lambda a, b: a - b, "mul": lambda a, b: a * b,
    "div": lambda a, b: a / b, "pow": ca.power, "atan2": ca.atan2, "hypot": ca.hypot,
    "copysign": ca.copysign, "fmin": ca.fmin, "fmax": ca.fmax, "lt": lambda a, b: a < b,
    "le": lambda a, b: a <= b, "eq": lambda a, b: a == b, "ne": lambda a, b: a != b,
    "and": ca.logic_and, "or": ca.logic_or,
}
SPECIAL = [0.0, -0.0, 1.0, -1.0, 0.5, 2.0, 3.0, PI / 2, -PI / 2, PI, 100.0, -100.0, 1e-300]


def _trees(n_vars):
    leaf = st.one_of(st.integers(0, n_vars - 1).map(lambda i: ("x", i)),
                     st.sampled_from([0.0, 1.0, -1.0, 0.5, 2.0, 3.0, -2.5, PI])
                     .map(lambda c: ("c", c)))

    def extend(children):
        return st.one_of(
            st.tuples(st.just("u"), st.sampled_from(sorted(UNARY)), children),
            st.tuples(st.just("b"), st.sampled_from(sorted(BINARY)), children, children),
            st.tuples(st.just("ite"), children, children, children),
        )

    return st.recursive(leaf, extend, max_leaves=12)


def _build(tree, xs):
    kind = tree[0]
    if kind == "x":
        return xs[tree[1]]
    if kind == "c":
        return ca.SX(tree[1])
    if kind == "u":
        return UNARY[tree[1]](_build(tree[2], xs))
    if kind == "b":
        return BINARY[tree[1]](_build(tree[2], xs), _build(tree[3], xs))
    return ca.if_else(_build(tree[1], xs), _build(tree[2], xs), _build(tree[3], xs))


bound = st.one_of(st.sampled_from(SPECIAL), st.floats(-100, 100), st.floats(-3, 3))
box = st.tuples(bound, bound, st.booleans()).map(
    lambda t: (t[0], t[0]) if t[2] else (min(t[0], t[1]), max(t[0], t[1])))


def _check_soundness(tree, boxes, n_vars, seed, n_random=24):
    xs = [ca.SX.sym(f"x{i}") for i in range(n_vars)]
    f = ca.Function("f", xs, [_build(tree, xs)])
    F = IntervalFunction(f)
    lo = [np.array([[b[i][0] for b in boxes]]) for i in range(n_vars)]
    hi = [np.array([[b[i][1] for b in boxes]]) for i in range(n_vars)]
    out_lo, out_hi = F(lo, hi)
    out_lo, out_hi = out_lo[0][0], out_hi[0][0]
    assert not np.isnan(out_lo).any() and not np.isnan(out_hi).any()
    assert np.all(out_lo <= out_hi)
    rng = np.random.default_rng(seed)
    n_corners = 2**n_vars
    corners = (np.arange(n_corners)[:, None] >> np.arange(n_vars)[None, :]) & 1  # (nc, n_vars)
    for j, bx in enumerate(boxes):
        blo, bhi = np.array([b[0] for b in bx]), np.array([b[1] for b in bx])
        u = np.vstack([corners, rng.uniform(size=(n_random, n_vars))])
        flo, fhi = np.clip(blo, -1e308, 1e308), np.clip(bhi, -1e308, 1e308)  # finite proxies
        pts = np.clip(flo * (1 - u) + fhi * u, blo, bhi)
        pts[:n_corners] = np.where(corners == 1, bhi, blo)  # exact corners
        # integers and zero inside the box hit discontinuities of floor/sign/comparisons
        extra = np.clip(np.round(pts[n_corners:n_corners + 4]), blo, bhi)
        pts = np.vstack([pts, extra, np.clip(np.zeros(n_vars), blo, bhi)])
        vals = np.asarray(f(*[pts[:, i][None, :] for i in range(n_vars)])).ravel()
        ok = np.isnan(vals) | ((out_lo[j] <= vals) & (vals <= out_hi[j]))
        assert ok.all(), (f"box {bx}: enclosure [{out_lo[j]}, {out_hi[j]}] misses "
                          f"{vals[~ok]} at {pts[~ok]} for {f.str(True)}")


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(tree=_trees(3), boxes=st.lists(st.tuples(box, box, box), min_size=1, max_size=4),
       seed=st.integers(0, 2**32 - 1))
def test_random_expressions_are_enclosed(tree, boxes, seed):
    _check_soundness(tree, boxes, 3, seed)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(tree=_trees(2), boxes=st.lists(st.tuples(box, box), min_size=1, max_size=4),
       seed=st.integers(0, 2**32 - 1))
def test_random_expressions_two_vars(tree, boxes, seed):
    _check_soundness(tree, boxes, 2, seed)


EXTREME = SPECIAL + [INF, -INF, 1e300, -1e300, 5e-324, -5e-324, 710.0, -745.0, 2.0**53 + 2]
extreme_bound = st.one_of(st.sampled_from(EXTREME), st.floats(allow_nan=False), st.floats(-3, 3))
extreme_box = st.tuples(extreme_bound, extreme_bound, st.booleans()).map(
    lambda t: (t[0], t[0]) if t[2] else (min(t[0], t[1]), max(t[0], t[1])))


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(tree=_trees(2), boxes=st.lists(st.tuples(extreme_box, extreme_box), min_size=1,
                                      max_size=4), seed=st.integers(0, 2**32 - 1))
def test_random_expressions_extreme_boxes(tree, boxes, seed):
    """Overflow, subnormals and infinite bounds (float values inf, NaN-absorbing ops...)."""
    _check_soundness(tree, boxes, 2, seed)


@settings(max_examples=60, deadline=None)
@given(lo=st.floats(-1e6, 1e6), width=st.floats(0, 10), fn=st.sampled_from(["sin", "cos", "tan"]))
def test_trig_enclosure_dense(lo, width, fn):
    """Dense sampling of sin/cos/tan over boxes anywhere on [-1e6, 1e6]."""
    f = _scalar_function(getattr(ca, fn), 1)
    rlo, rhi = IntervalFunction(f)([np.array([lo])], [np.array([lo + width])])
    xs = np.concatenate([np.linspace(lo, lo + width, 2001), [lo, lo + width]])
    vals = getattr(np, fn)(xs)
    assert np.all(rlo[0][0, 0] <= vals) and np.all(vals <= rhi[0][0, 0])


# --- convergence, vectorisation, accuracy assumption ----------------------------------------

def test_enclosure_shrinks_with_box():
    f = _scalar_function(lambda x, y: ca.atan(x) * ca.exp(y) + ca.sin(x * y), 2)
    F = IntervalFunction(f)
    c = np.array([0.3, -0.2])
    widths = []
    for h in [1e-1, 1e-3, 1e-6]:
        lo, hi = F([np.array([c[0] - h / 2]), np.array([c[1] - h / 2])],
                   [np.array([c[0] + h / 2]), np.array([c[1] + h / 2])])
        widths.append(float(hi[0][0, 0] - lo[0][0, 0]))
    # linear convergence: width ~ L*h with a Lipschitz-like constant that does not grow
    assert widths[0] > widths[1] > widths[2] > 0
    ratios = [w / h for w, h in zip(widths, [1e-1, 1e-3, 1e-6], strict=True)]
    assert max(ratios) < 5 and ratios[2] <= 1.2 * ratios[1] + 1e-6


def test_vectorised_equals_separate_calls():
    x = ca.SX.sym("x", 2)
    e = ca.vertcat(ca.sin(x[0]) * ca.sqrt(x[1]), ca.if_else(x[0] < x[1], x[0] ** 3, ca.tan(x[1])),
                   ca.power(x[1], x[0]))
    F = IntervalFunction(ca.Function("f", [x], [e]))
    rng = np.random.default_rng(1)
    a, b = rng.uniform(-3, 3, (2, 2, 300))
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    lo[:, :20] = hi[:, :20]
    vlo, vhi = F([lo], [hi])
    for k in range(lo.shape[1]):
        slo, shi = F([lo[:, k]], [hi[:, k]])
        assert np.array_equal(slo[0][:, 0], vlo[0][:, k])
        assert np.array_equal(shi[0][:, 0], vhi[0][:, k])


def test_libm_accuracy_assumption():
    """numpy's (interval bounds) and CasADi's (its float evaluation) transcendental functions are
    within 3 ulp of the exact value on sample points; the evaluator assumes 4 ulp."""
    import mpmath  # a dependency (exact confirmation), so this test never skips
    from scipy import special

    mpmath.mp.prec = 100
    rng = np.random.default_rng(0)
    x = np.concatenate([rng.uniform(-10, 10, 150), 10 ** rng.uniform(-20, 5, 50)])
    u = rng.uniform(-1, 1, 100)
    cases = [
        ("sin", np.sin, x), ("cos", np.cos, x), ("tan", np.tan, x),
        ("exp", np.exp, x[np.abs(x) < 700]), ("log", np.log, np.abs(x)),
        ("atan", np.arctan, x), ("tanh", np.tanh, x), ("sinh", np.sinh, u * 10),
        ("cosh", np.cosh, u * 10), ("asinh", np.arcsinh, x), ("acosh", np.arccosh, 1 + np.abs(x)),
        ("atanh", np.arctanh, u), ("asin", np.arcsin, u), ("acos", np.arccos, u),
        ("log1p", np.log1p, u), ("expm1", np.expm1, u * 10), ("erf", special.erf, u * 3),
    ]
    s = ca.SX.sym("s")
    for name, npf, xs in cases:
        mpf = getattr(mpmath, name)
        casadi_f = ca.Function("f", [s], [getattr(ca, name)(s)])
        ys_np = npf(xs)
        ys_ca = np.asarray(casadi_f(xs[None, :])).ravel()
        for xv, y_np, y_ca in zip(xs, ys_np, ys_ca, strict=True):
            exact = mpf(mpmath.mpf(float(xv)))
            tol = 3 * np.spacing(abs(float(exact)))
            assert abs(mpmath.mpf(float(y_np)) - exact) <= tol, ("numpy", name, xv)
            assert abs(mpmath.mpf(float(y_ca)) - exact) <= tol, ("casadi", name, xv)
