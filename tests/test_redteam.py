"""Red-team findings on the sound verifier (docs/verification.md, "Soundness rules", 6-9): each
class has a claim family in tests/claims (checked by tests/test_verify.py); the tests here cover
what those cannot (other levels, kernels directly)."""

from pathlib import Path

import casadi as ca
import numpy as np
import pytest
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
