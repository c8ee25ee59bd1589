"""Red-team findings on the sound verifier (docs/verification.md, "Soundness rules", 6-9): each
class has a claim family in tests/claims (checked by tests/test_verify.py); the tests here cover
what those cannot (other levels, kernels directly)."""

from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mpmath import mpf

from ehopt.verify.check import verify_claim
from ehopt.verify.interval import IntervalFunction

HERE = Path(__file__).parent
EDGE = sorted((HERE / "claims" / "true").glob("box-edge-*.toml"))


@pytest.mark.parametrize("path", EDGE, ids=[p.stem for p in EDGE])
def test_search_level_never_refutes_at_a_point_outside_the_box(path):
    """IPOPT's scaled solution y = 1 maps to lo + (hi - lo), which can round one ulp above hi,
    where these true claims fail: that point is no counterexample."""
    res = verify_claim(path, "search")
    assert res.status == "undecided", res.message


def test_overflowed_results_are_not_point_intervals():
    """2*x, x + x, x*x and exp beyond the double range: the enclosure contains the exact value
    (never [inf, inf]), so 1/(2x) is not enclosed by [0, 0]."""
    x = ca.SX.sym("x")
    F = IntervalFunction(ca.Function("f", [x], [1 / (x + x), 1 / (x * x), 1 / ca.exp(x), x + x]))
    lo, hi = np.array([1e308]), np.array([1.7e308])
    (a, b, c, d), (A, B, C, D) = F([lo], [hi])
    assert float(A[0, 0]) >= float(1 / (2 * mpf(1e308))) > 0
    assert float(B[0, 0]) > 0 and float(C[0, 0]) >= 0 and float(b[0, 0]) <= 0
    assert d[0, 0] <= np.finfo(float).max and D[0, 0] == np.inf
    assert np.isfinite(a[0, 0])


def test_sums_of_point_constants_stay_exact():
    """The exponent p - 1 of CasADi's derivative of x^p (p a lifted constant) stays an integer, so
    x^3 is defined for x < 0 and V = x^4 is certified (it was undecided after 2e6 boxes)."""
    x, p = ca.SX.sym("x"), ca.SX.sym("p")
    F = IntervalFunction(ca.Function("f", [x, p], [p * x ** (p - 1), 0.1 + p]))
    (lo, s), (hi, S) = F([np.array([-1.0]), np.array([4.0])], [np.array([-0.5]), np.array([4.0])])
    assert -4.001 < lo[0, 0] and hi[0, 0] < -0.49  # 4 x^3 on [-1, -0.5]: not [-inf, inf]
    assert s[0, 0] < S[0, 0]  # 0.1 + 4 is not exact in floating point: widened


def test_identity_prover_is_exact():
    from ehopt.verify.identity import is_identically_zero

    x, y, g = ca.SX.sym("x"), ca.SX.sym("y"), ca.SX.sym("g")
    P = 1 + x**2 + g * y
    assert is_identically_zero(x * (y / x) - y)
    assert is_identically_zero((P + 3 * x) * (y / P) - y - 3 * x * y / P)
    assert is_identically_zero(ca.atan(2 * x * y) * (x + y) - ca.atan(y * x * 2) * (y + x))
    assert not is_identically_zero(x * (y / x) - y + 1e-300 * x)
    assert not is_identically_zero(ca.atan(x) - x)


def test_shared_identity_walk_proves_each_output_alone():
    """are_identically_zero (one walk of many outputs) answers as is_identically_zero does for
    each: a failing, a non-finite or a too-large output does not change the others' answers."""
    from ehopt.verify.identity import are_identically_zero, is_identically_zero

    x, y, g = ca.SX.sym("x"), ca.SX.sym("y"), ca.SX.sym("g")
    P = 1 + x**2 + g * y
    big = (1 + x + y + g) ** 12
    exprs = [x * (y / x) - y, ca.atan(x) - x, (P + 3 * x) * (y / P) - y - 3 * x * y / P,
             x * (y / x) - y + 1e-300 * x, x / (y - y), big - big + x, ca.SX(0)]
    alone = [bool(is_identically_zero(e, max_terms=200)) for e in exprs]
    assert alone == [True, False, True, False, False, False, True]
    assert [bool(p) for p in are_identically_zero(exprs, max_terms=200)] == alone


def test_reductions_are_proven_not_sampled(monkeypatch):
    """The proofs' reductions are identities; a term of relative size 1e-20 that the sampled guard
    (tolerance 1e-9) cannot see leaves that equation evidence only."""
    from ehopt.verify import systems
    from ehopt.verify.claims import load_claim

    proofs = HERE.parent / "proofs"
    for name in ("step1-low-speed", "step2-derived", "combined-corrected"):
        checks = load_claim(proofs / f"{name}.toml").build().system.checks
        assert checks["error_dynamics"]["evidence_only"] == []
        assert len(checks["error_dynamics"]["proven"]) == (2 if name.startswith("step1") else 3)
        assert "proven" in checks["adaptive_law"]
    original = systems._check_error_dynamics

    def slightly_wrong(d, G, P, s1_rate, switching, corrected, kind):
        return original(d, G, P, lambda e1, s1, s2, d1t, g=G, mass=P["mass"]:
                        s1_rate(e1, s1, s2, d1t, g, mass) * (1 + 1e-20 * s1), switching,
                        corrected, kind)

    monkeypatch.setattr(systems, "_check_error_dynamics", slightly_wrong)
    claim = load_claim(proofs / "step1-low-speed.toml")
    checks = claim.build().system.checks
    assert checks["error_dynamics"]["evidence_only"] == ["s1'"]
    # and a reduction that is only sampled never carries a certificate
    res = verify_claim(claim, "sound")
    assert res.status == "undecided" and "not proven" in res.message, res.message


def test_statement_states_the_numbers_checked():
    """The statement used to print the level with 6 digits: level 0.12345649 read "V > 0.123456",
    and V' > 0 at V = 0.1234561, so the certificate's sentence claimed more than was proven."""
    from ehopt.verify.claims import claim_from_dict

    data = {"claim": {"system": "expression", "lyapunov": "x^2", "level": 0.12345649},
            "dynamics": {"x": "-x*(x^2 - 0.1234562)"}, "states": {"x": [-1.0, 1.0]}}
    res = verify_claim(claim_from_dict(data), "sound")
    assert res.status == "certified", res.message
    printed = float(res.problem.statement.rsplit("> ", 1)[1])
    assert printed == 0.12345649


@pytest.mark.parametrize("text", ["ｘ^2", "𝑥 + 1", "ℯ^x", "x\u00a0+ 1"])
def test_expressions_are_ascii(text):
    """Python's parser normalises identifiers (NFKC), so "ℯ^x" parsed as e^x and a full-width
    "ｘ" as the state x: what a reader sees need not be what is checked."""
    from ehopt import InputError
    from ehopt.verify.expr import parse_expression

    with pytest.raises(InputError, match="ASCII"):
        parse_expression(text, {"x": ca.SX.sym("x")})


def test_replay_envelope_of_a_negative_rate():
    """V' <= V - 1 (rate -1) from V0 = 1 allows V = 1 for ever; x' = x makes V rise. The replay
    used d*t for every rate <= 0 (V0 e^t - t here) and called the rise compatible with the claim."""
    from ehopt.verify.claims import claim_from_dict

    data = {"claim": {"system": "expression", "lyapunov": "x^2", "condition": "bound",
                      "rate": "-1", "offset": "-1"},
            "dynamics": {"x": "x"}, "states": {"x": [-1.0, 1.0]}}
    res = verify_claim(claim_from_dict(data), "sound")
    assert res.status == "refuted"
    replay = res.counterexample["replay"]
    assert replay["violates_claim"] and max(replay["claimed_envelope"]) <= 1.0 + 1e-12


@settings(max_examples=300, deadline=None)
@given(st.floats(allow_nan=False, allow_infinity=False),
       st.floats(allow_nan=False, allow_infinity=False), st.booleans())
def test_point_sums_and_overflow_enclose_the_exact_value(a, b, subtract):
    """Exact point sums (TwoSum) and the overflow rule: the enclosure of a +- b and of 2a always
    contains the exact rational value (a bound at +-inf only on the outer side)."""
    from fractions import Fraction

    x, y = ca.SX.sym("x"), ca.SX.sym("y")
    F = IntervalFunction(ca.Function("f", [x, y], [x - y if subtract else x + y, 2 * x]))
    (s, t), (S, T) = F([np.array([a]), np.array([b])], [np.array([a]), np.array([b])])
    exact_sum = Fraction(a) - Fraction(b) if subtract else Fraction(a) + Fraction(b)
    for lo, hi, exact in ((s, S, exact_sum), (t, T, 2 * Fraction(a))):
        lo, hi = float(lo[0, 0]), float(hi[0, 0])
        assert lo <= hi and lo != np.inf and hi != -np.inf
        assert (lo == -np.inf or Fraction(lo) <= exact) and (hi == np.inf or exact <= Fraction(hi))
