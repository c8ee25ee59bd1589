"""Unit and property tests of the soundness rules of the sound level (docs/verification.md,
"Soundness rules"): exact constants, domain as written, continuity flags, proven elimination,
exact confirmation. The claim families themselves are in tests/claims (test_verify.py)."""

import math
from fractions import Fraction
from pathlib import Path

import casadi as ca
import mpmath
import numpy as np
import pytest
from hypothesis import assume, example, given, settings
from hypothesis import strategies as st

from ehopt import InputError
from ehopt.verify.claims import load_claim
from ehopt.verify.eliminate import canonical_polynomial
from ehopt.verify.exact import ExactFunction
from ehopt.verify.expr import collecting, parse_expression
from ehopt.verify.interval import IntervalFunction

HERE = Path(__file__).parent
x, y, d = ca.SX.sym("x"), ca.SX.sym("y"), ca.SX.sym("d")
NAMES = {"x": x, "y": y, "d": d, "a": 0.25}


# -- rule 4: constants ------------------------------------------------------------------------
def test_constants_are_folded_exactly():
    assert float(ca.evalf(parse_expression("(1e16 + 1) - 1e16", NAMES))) == 1.0
    assert float(ca.evalf(parse_expression("0.1*3 - 0.3", NAMES))) == 0.0  # decimals
    assert float(ca.evalf(parse_expression("2^-3 + a", NAMES))) == 0.375
    with collecting() as col:
        e = parse_expression("x*(1/3) + (pi - 3.14159)", NAMES)  # x/3 keeps the double 3
    assert len(col.constants) == 2 and ca.depends_on(e, col.symbols)
    third, pi_part = col.constants
    assert third.exact == Fraction(1, 3)
    assert Fraction(third.lo) < Fraction(1, 3) < Fraction(third.hi)
    with mpmath.workprec(600):  # an oracle far more precise than the 256-bit enclosure
        exact = mpmath.pi - mpmath.mpf("3.14159")
        assert pi_part.lo < exact < pi_part.hi and pi_part.exact is None
        enc = pi_part.interval()._mpi_
        assert mpmath.mp.make_mpf(enc[0]) <= exact <= mpmath.mp.make_mpf(enc[1])
    # without a collector (numbers only) the double nearest the value
    assert float(ca.evalf(parse_expression("1/3", NAMES))) == 1 / 3


_lits = st.sampled_from(["1", "2", "3", "0.1", "0.25", "1e16", "7e-3", "10"])


@st.composite
def _rational(draw, depth=3):
    if depth == 0 or draw(st.booleans()):
        return draw(_lits)
    op = draw(st.sampled_from(["+", "-", "*", "/"]))
    return f"({draw(_rational(depth - 1))}) {op} ({draw(_rational(depth - 1))})"


@settings(max_examples=150, deadline=None)
@given(_rational())
def test_rational_constants_agree_with_fraction_arithmetic(text):
    import ast

    def ev(node):  # the exact oracle: the same tree in Fraction arithmetic
        if isinstance(node, ast.Expression):
            return ev(node.body)
        if isinstance(node, ast.Constant):
            return Fraction(ast.get_source_segment(text, node))
        a, b = ev(node.left), ev(node.right)
        return {ast.Add: a + b, ast.Sub: a - b, ast.Mult: a * b,
                ast.Div: a / b if b else None}[type(node.op)]

    try:
        exact = ev(ast.parse(text, mode="eval"))
    except TypeError:  # a division by zero below
        exact = None
    if exact is None:
        with pytest.raises(InputError):
            parse_expression(text, NAMES)
        return
    with collecting() as col:
        e = parse_expression(text, NAMES)
    if col.constants:
        (c,) = col.constants
        assert c.exact == exact and Fraction(c.lo) <= exact <= Fraction(c.hi)
    else:
        assert Fraction(float(ca.evalf(e))) == exact


# -- rule 3: domain as written ----------------------------------------------------------------
@pytest.mark.parametrize("text, point, ok", [
    ("sqrt(x)*sqrt(x)", -0.5, False), ("sqrt(x)*sqrt(x)", 0.0, True),
    ("0*log(x - 0.5)", 0.5, False), ("0*log(x - 0.5)", 0.75, True),
    ("(x - a)/(x - a)", 0.25, False), ("(x - a)/(x - a)", 0.5, True),
    ("0*x^0.5", -1e-300, False), ("0*x^-2", 0.0, False), ("0*x^2", -1.0, True),
    ("0*asin(2*x)", 0.5, True), ("0*asin(2*x)", 0.5000000001, False),
    ("0*acos(x)", -1.0, True), ("0*atan2(x, x)", 0.0, False),
    ("if_else(x, 0, sqrt(x))", -1, False),
])
def test_domain_conditions_are_collected_as_written(text, point, ok):
    with collecting() as col:
        parse_expression(text, NAMES)
    # recorded even where CasADi simplifies the expression away
    assert col.domain or ok
    vals = [float(ca.evalf(ca.substitute(col.nearest(c.expr), x, point))) for c in col.domain]
    holds = all((v > 0) if c.strict else (v >= 0) for v, c in zip(vals, col.domain))
    assert holds == ok


def test_constant_domain_errors_are_input_errors():
    for bad in ("log(0)", "1/(0.1*3 - 0.3)", "sqrt(-pi)", "0^-1", "asin(1.5)", "(-2)^0.5"):
        with pytest.raises(InputError):
            parse_expression(bad, NAMES)


# -- rule 1: continuity flags -----------------------------------------------------------------
@pytest.mark.parametrize("expr, lo, hi, jumps", [
    (ca.sign(d - 0.5), 0.0, 1.0, True), (ca.sign(d - 0.5), 0.6, 1.0, False),
    (d >= 0.5, 0.0, 1.0, True), (d >= 0.5, 0.0, 0.4, False),
    (ca.if_else(d - 0.25, 0, 1), -1.0, 1.0, True), (ca.if_else(d > 2, d, -d), -1.0, 1.0, False),
    (ca.atan2(d, -1), -1.0, 1.0, True), (ca.atan2(d, 1), -1.0, 1.0, False),
    (ca.floor(d), 0.2, 0.8, False), (ca.floor(d), 0.5, 1.5, True),
    (ca.fabs(d) + ca.fmax(d, 0.3), -1.0, 1.0, False), (ca.sqrt(d), -1.0, 1.0, True),
])
def test_interval_evaluator_flags_possible_jumps(expr, lo, hi, jumps):
    F = IntervalFunction(ca.Function("f", [d], [expr]), track_jumps=True)
    F([np.array([lo])], [np.array([hi])])
    assert bool(F.jumps[0][0, 0]) == jumps


# -- rule 2: elimination by an exact polynomial identity -----------------------------------------
def _canon(expr, *syms):
    poly, _ = canonical_polynomial(ca.Function("f", [ca.vertcat(*syms)], [expr]))
    return poly


def test_canonical_polynomial_proves_identities_exactly():
    assert _canon((x + 1) ** 2 - x**2 - 2 * x - 1, x) == {}
    assert _canon(ca.atan(2 * x) * y - y * ca.atan(x * 2), x, y) == {}
    assert _canon((x * 3) / 3 - x, x) == {}  # rational arithmetic: no rounding
    assert _canon(x * (1 - 1e-12) - x, x) != {}  # a remainder of 1e-12 is not zero
    assert _canon(ca.fmax(0, x - 0.999) * y, x, y) != {}


def test_step2_proof_eliminates_by_proof_not_sampling():
    p = load_claim(HERE.parent / "proofs" / "step2-derived.toml").build()
    assert p.eliminated["method"].startswith("proven: the condition, expanded in exact")
    assert len(p.names) == 33


# -- rule 5: exact confirmation -----------------------------------------------------------------
def test_float_only_violations_are_not_confirmed():
    p = load_claim(HERE / "claims" / "true" / "near-miss-underflow.toml").build()
    z = np.array([1e-9])
    cond, neigh = (float(v) for v in p.check(z))
    assert p.violates(np.array([cond]), np.array([neigh]))[0]  # -0.0 >= 0 in floating point
    assert not p.confirm(z).confirmed
    q = load_claim(HERE / "claims" / "false" / "zero-on-a-face.toml").build()
    assert q.confirm(np.array([0.0, -1.0])).confirmed  # V' = 0 exactly on the face


_funs = st.sampled_from(["sin", "cos", "atan", "tanh", "exp", "abs", "sinh", "cosh", "sqrt",
                         "log", "sign"])


@st.composite
def _expressions(draw, depth=3):
    if depth == 0 or draw(st.booleans()):
        return draw(st.one_of(st.sampled_from(["x", "y"]),
                              st.floats(0.1, 9.9).map(lambda v: f"{v:.3g}")))
    kind = draw(st.integers(0, 3))
    if kind == 0:
        return f"{draw(_funs)}({draw(_expressions(depth - 1))})"
    if kind == 1:
        return f"max({draw(_expressions(depth - 1))}, {draw(_expressions(depth - 1))})"
    op = draw(st.sampled_from(["+", "-", "*", "/", "^"]))
    right = draw(_expressions(depth - 1)) if op != "^" else str(draw(st.integers(-2, 3)))
    return f"({draw(_expressions(depth - 1))}) {op} ({right})"


# The float reference is only meaningful where the evaluation is well conditioned: at x = 8e-43,
# sin(x^-1) in floats is sin(fl(1/x)), and fl(1/x) is off by ~1e26 from the exact 1/x whose sine
# the exact walk encloses. Points within 1e-2 of zero (but not zero) are therefore left out.
_points = st.floats(-3, 3).filter(lambda v: v == 0 or abs(v) >= 1e-2)


@settings(max_examples=150, deadline=None)
@given(_expressions(), _points, _points)
@example("sin(log((1) - (1)))", 0.0, 0.0)
@example("exp(exp(7))", 0.0, 0.0)
@example("max(sin(cos(1)), sin(cos(1)))", 0.0, 0.0)
@example("min(sin(cos(1)), sin(cos(1)) + 0)", 0.0, 0.0)
def test_exact_evaluation_encloses_the_value(text, a, b):
    """The 256-bit interval walk of the SX instructions agrees with CasADi's float value."""
    try:
        with collecting() as col:
            e = parse_expression(text, {"x": x, "y": y})
    except InputError as exc:
        # a constant piece outside its domain, e.g. log(1 - 1): refused at parse time, as it must be
        # or one beyond the double range, e.g. exp(exp(7)), or a comparison of two different
        # constant expressions whose order no interval decides, e.g. min(c, c + 0)
        assert ("constants inside the domain" in str(exc) or "double range" in str(exc)
                or "sign can be decided" in str(exc)), exc
        assume(False)
    p = col.symbols
    f = ca.Function("f", [x, y, p], [e])
    enc = ExactFunction(f)([a], [b], [c.interval() for c in col.constants])[0][0]
    val = float(ca.Function("g", [x, y], [col.nearest(e)])(a, b))
    if enc is None or not math.isfinite(val) or abs(val) > 1e12:
        return  # undecided (a sign at 0, a domain edge...): confirms nothing, which is sound
    with mpmath.workprec(300):
        lo, hi = (mpmath.mp.make_mpf(v) for v in enc._mpi_)
        tol = 1e-9 * (1 + abs(val))
        assert lo - tol <= val <= hi + tol, (text, a, b, enc, val)


# -- all rules together: a certificate never has an exact counterexample -------------------------
_atoms = st.sampled_from(["d", "x", "0.5", "0.25", "1", "3"])
_jumpy = st.sampled_from(["sign", "abs", "atan", "sqrt", "tan", "log"])


@st.composite
def _pieces(draw, depth=2):
    if depth == 0 or draw(st.booleans()):
        return draw(_atoms)
    kind = draw(st.integers(0, 4))
    a, b = draw(_pieces(depth - 1)), draw(_pieces(depth - 1))
    if kind == 0:
        return f"{draw(_jumpy)}({a})"
    if kind == 1:
        return f"if_else({a} {draw(st.sampled_from(['<', '>=', '==']))} {b}, {a}, {b})"
    if kind == 2:
        return f"{draw(st.sampled_from(['min', 'max', 'atan2']))}({a}, {b})"
    return f"({a}) {draw(st.sampled_from(['+', '-', '*', '/']))} ({b})"


@settings(max_examples=30, deadline=None)
@given(_pieces(), st.sampled_from(["decrease", "bound"]), st.floats(0.1, 3.0))
def test_certified_random_claims_have_no_exact_counterexample(piece, kind, gain):
    """Random claims mixing jumps, kinks, poles and domains: whenever one is certified, no point
    of a dense grid (through the constants where the pieces jump) violates it exactly."""
    from ehopt.verify.check import verify_claim
    from ehopt.verify.claims import claim_from_dict

    table = {"system": "expression", "lyapunov": "x^2", "condition": kind}
    table.update({"level": 1e-4} if kind == "decrease" else {"rate": "1", "offset": "0.1"})
    data = {"claim": table, "dynamics": {"x": f"-x + {gain:.3g}*x*({piece})"},
            "states": {"x": [-1.0, 1.0]}, "inputs": {"d": [-1.0, 1.0]},
            "budget": {"max_boxes": 3000}}
    try:
        claim = claim_from_dict(data)
        res = verify_claim(claim, "sound", samples=256, max_seconds=1.0)
    except InputError:
        return  # e.g. a constant outside its domain (log(0.25 - 0.25))
    if res.status != "certified":
        return
    grid = np.unique(np.concatenate([np.linspace(-1, 1, 9), [0.5, 0.25, -0.5, -0.25, 0.0, 1 / 3]]))
    for xv in grid:
        for dv in grid:
            assert not res.problem.confirm(np.array([xv, dv])).confirmed, (piece, xv, dv)


_welim = st.sampled_from(["w", "x", "0.5", "3", "w*x"])


@st.composite
def _elim_pieces(draw, depth=2):
    if depth == 0 or draw(st.booleans()):
        return draw(_welim)
    kind = draw(st.integers(0, 2))
    a, b = draw(_elim_pieces(depth - 1)), draw(_elim_pieces(depth - 1))
    if kind == 0:
        return f"{draw(st.sampled_from(['sign', 'abs', 'atan', 'max(0, x - 0.9)*']))}({a})"
    return f"({a}) {draw(st.sampled_from(['+', '-', '*']))} ({b})"


@settings(max_examples=25, deadline=None)
@given(_elim_pieces(), _elim_pieces(), st.sampled_from(["x", "-x", "x^2"]))
def test_eliminations_never_certify_a_claim_some_w_violates(px, pw, law):
    """Random claims whose weight w may or may not cancel: a certificate (w eliminated) must hold
    for every w, so no exact counterexample exists at any x of a grid and w up to 1e6."""
    from ehopt.verify.check import verify_claim
    from ehopt.verify.claims import claim_from_dict
    from ehopt.verify.exact import confirm

    data = {"claim": {"system": "expression", "lyapunov": "0.5*x^2 + 0.5*w^2", "level": 1e-4,
                      "neighbourhood": "x^2", "eliminate": ["w"]},
            "dynamics": {"x": f"-x + x*({px})", "w": f"-({law})*({pw})"},
            "states": {"x": [-1.0, 1.0], "w": [-1.0, 1.0]}, "budget": {"max_boxes": 3000}}
    try:
        res = verify_claim(claim_from_dict(data), "sound", samples=256, max_seconds=1.0)
    except InputError:
        return
    if res.status != "certified":
        return
    for xv in np.linspace(-1, 1, 9):
        for wv in (-1e6, -3.0, -1.0, -0.5, 0.5, 1.0, 3.0, 1e6):
            assert not confirm(res.problem.sound, np.array([xv, wv]), np.zeros(0), strict=True,
                               level=1e-4).confirmed, (px, pw, law, xv, wv)


@pytest.mark.slow
@settings(max_examples=400, deadline=None)
@given(_pieces(depth=3), st.sampled_from(["decrease", "bound"]), st.floats(0.1, 3.0),
       _elim_pieces(), _elim_pieces(), st.sampled_from(["x", "-x", "x^2"]))
def test_soundness_campaign(piece, kind, gain, px, pw, law):
    """The two random-claim properties above with deeper expressions and 400 examples
    (``python -m pytest -m slow tests/test_soundness.py``, a few minutes)."""
    test_certified_random_claims_have_no_exact_counterexample.hypothesis.inner_test(
        piece, kind, gain)
    test_eliminations_never_certify_a_claim_some_w_violates.hypothesis.inner_test(px, pw, law)


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 5), st.integers(1, 200), st.integers(0, 2**31 - 1))
def test_filled_splits_tile_their_box(n, fill, seed):
    """The branch-and-bound's filled splits (several bisections of one box in one step) cover
    each parent exactly: every child inside its parent, volumes adding up to the parent's."""
    from ehopt.verify.bnb import _fill, _split

    rng = np.random.default_rng(seed)
    k = int(rng.integers(1, 4))
    lo = rng.uniform(-2, 0, (n, k))
    hi = lo + rng.uniform(0, 2, (n, k)) * (rng.random((n, k)) < 0.8)  # some fixed dimensions
    g_lo = rng.normal(size=(n, k))
    g_hi = g_lo + rng.uniform(0, 1, (n, k))
    scale = np.ones(n)
    width0 = np.full(n, 1.0)
    cont = rng.random(k) < 0.5
    lo1, hi1, lo2, hi2, tiny = _split(g_lo, g_hi, lo, hi, scale, width0, cont)
    assume(not tiny.any())
    clo, chi, depth = _fill(g_lo, g_hi, np.hstack([lo1, lo2]), np.hstack([hi1, hi2]),
                            np.ones(2 * k, dtype=int), cont, scale, width0, fill)
    reps = clo.shape[1] // k
    assert clo.shape[1] == k * reps and reps in (2, 4, 8, 16, 32, 64) and depth.max() <= 6
    assert reps >= 64 or k * reps >= fill
    for c in range(clo.shape[1]):
        p = c % k
        assert np.all(clo[:, c] >= lo[:, p]) and np.all(chi[:, c] <= hi[:, p])
        assert np.all(clo[:, c] <= chi[:, c])
    for p in range(k):
        kids = np.arange(p, clo.shape[1], k)
        w = np.where(hi[:, p] > lo[:, p], 1.0, 0.0)  # fixed dimensions count as 1
        vol = np.prod(np.where(w > 0, hi[:, p] - lo[:, p], 1.0))
        kid_vol = sum(np.prod(np.where(w > 0, chi[:, c] - clo[:, c], 1.0)) for c in kids)
        assert kid_vol == pytest.approx(vol, rel=1e-12)
        # no overlap of positive volume: pairwise intersections are faces at most
        for i in kids:
            for j in kids:
                if i < j:
                    inter = np.minimum(chi[:, i], chi[:, j]) - np.maximum(clo[:, i], clo[:, j])
                    assert np.any(inter[w > 0] <= 0) or not (w > 0).any()


@pytest.mark.parametrize("path", ["true/kink-max-of-quadratics", "false/jump-in-v-atan2",
                                  "false/domain-sqrt-squared", "false/overflow-twice-input",
                                  "false/jump-edge-sign"])
def test_one_walk_of_condition_and_gradient_encloses_as_two(path):
    """The branch-and-bound's combined walk (condition and gradient in one Function, for small
    batches) gives bit for bit the bounds and flags of the two Functions it replaces."""
    sound = load_claim(HERE / "claims" / f"{path}.toml").build().sound
    F = IntervalFunction(sound.check_function(), track_jumps=True)
    G = IntervalFunction(sound.gradient_function())
    FG = IntervalFunction(sound.check_gradient_function(), track_jumps=True)
    rng = np.random.default_rng(7)
    n, B = len(sound.z.nonzeros()), 16
    a, b = rng.uniform(-2, 2, (n, B)), rng.uniform(-2, 2, (n, B))
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    lo[:, :4] = hi[:, :4]  # some point boxes
    t = np.ones(1 + len(sound.kappas))
    args = ([lo, sound.p_lo[:, None], -t], [hi, sound.p_hi[:, None], t])
    one, two = FG(*args), F(*args)
    (g_lo,), (g_hi,) = G([lo, sound.p_lo[:, None]], [hi, sound.p_hi[:, None]])
    for side in (0, 1):
        for j in range(4):
            assert np.array_equal(one[side][j], two[side][j])
    assert np.array_equal(one[0][4], g_lo) and np.array_equal(one[1][4], g_hi)
    for j in range(4):
        assert np.array_equal(FG.jumps[j], F.jumps[j])
