"""Sound interval extension of CasADi SX Functions, vectorised over many boxes.

:class:`IntervalFunction` walks the instruction list of an SX Function (``f.instruction_id`` and
friends) with work arrays of shape ``(sz_w, B)`` holding the lower and upper bounds (and a
"may be NaN" flag) of every work-vector slot for ``B`` boxes at once, so one pass of a Python loop
over the instructions does numpy work on all boxes.

Soundness contract
------------------
For every box, the returned interval of every output nonzero contains the value of the function
at every point of the box, both the exact real value and the value CasADi's floating-point
evaluation computes. Where the value is undefined somewhere on the box (``sqrt`` or ``log`` below
the domain, division by an interval containing 0, a non-integer power of a possibly negative base,
``tan`` over a pole, a NaN input bound, ...) the result is ``[-inf, +inf]``. Bounds are never NaN.

Besides the bounds, every work slot carries a flag "the float value may be NaN somewhere on the
box"; the interval itself encloses the non-NaN values. This matters because some float operations
turn NaN into numbers (``fmin(NaN, y) = y``, ``NaN < y`` is false, ``if_else_zero(NaN, a) = a``,
``pow(NaN, 0) = 1``), so e.g. ``fmax(atan(sqrt(x)), y)`` can equal ``y`` below ``atan``'s range.
Those operations widen their result by what a NaN operand can produce; all others propagate the
flag. The flag is set conservatively (every ``[-inf, inf]`` intermediate is flagged, as is any
NaN from ``inf - inf``, ``0 * inf``, ``inf / inf``, ``sin(inf)``, ...). Outputs whose flag is set
are returned as ``[-inf, inf]``.

Continuity flags
----------------
With ``track_jumps="ops"`` only the discontinuous operations set the flags (a value that may be
undefined does not): the branch-and-bound evaluates V so on a slightly inflated box, for the
continuity of V on a neighbourhood of the closed box (issue 14 point 2).

With ``track_jumps=True`` every slot also carries "may jump on the box": set where a
discontinuous operation's arguments allow a jump (``sign``, comparisons, logic, ``floor``/``ceil``
with a non-point result; ``if_else_zero`` with an undecided condition; ``atan2`` meeting its
branch cut; ``copysign`` with an undecided sign), where a value may be NaN, and propagated to
everything computed from it. ``IntervalFunction.jumps`` holds the flags of the last call's
outputs; the branch-and-bound collapses boxes by monotonicity only where they are clear.

Rounding assumptions
--------------------
* ``+ - * /`` and ``sqrt`` are correctly rounded in IEEE 754 double precision (error <= 0.5 ulp,
  round-to-nearest mode), so their results are moved (at least) one ulp outwards, which covers
  the exact value; the float value needs nothing more since rounding is monotone. Operations that
  are exact in floating point (negation, doubling, ``fabs``, ``fmin``/``fmax``, ``floor``/``ceil``,
  comparisons, ...) are not widened. "Float value" means CasADi's virtual machine, or code
  compiled from the Function without ``-ffast-math`` (FMA contraction is fine: a fused result is
  the rounding of an exact value that the bounds enclose).
* The transcendental functions numpy and scipy call (``exp``, ``log``, ``sin``, ``atan``, ``tanh``,
  ``erf``, ``pow``, ``hypot``, ``atan2``, ...) are assumed accurate to better than 4 ulp over the
  whole double range, both numpy's (used for the bounds) and the C library's (used by CasADi).
  This holds for glibc's libm and for numpy's SIMD (SVML) kernels, which numpy's own validation
  data checks to <= 2 ulp; ``tests/test_interval.py`` re-checks both against mpmath. Their
  results at the endpoints are widened by ``10*eps*|y|`` plus ten subnormal steps,
  which is at least 8 ulp even after the rounding of the widening itself: 4 ulp to reach the
  exact range, 4 more for the float value at other points of the box (libm functions are not
  guaranteed monotone). The same margin applies to the range clamps (``|sin| <= 1 + 8 eps``).
  Results are assumed to have the sign of the exact value (so clamps at 0 are exact).
* Range reduction for ``sin``/``cos``/``tan`` (where the extrema and poles are) is done in units
  of ``pi/2`` with a relative safety margin far larger than the rounding error of ``x * (2/pi)``,
  so an extremum or pole close to an endpoint is always treated as inside the box.
* Outward rounding is done by shifting by a multiple of ``|x|*eps`` (plus a subnormal step),
  which is at least as far as ``np.nextafter`` would go and much faster (see ``_down``).
* Constants of the Function (``OP_CONST``) are exact doubles and are used as point intervals.
  (The sound level lifts a claim's constants to inputs before differentiating, so that CasADi
  cannot fold them in floating point: see ``ehopt/verify/sound.py``.) A sum or difference that is
  exactly 0 in floating point is exactly 0, as is a product with a point-zero factor: those are
  not widened, and neither is a sum of two point operands whose float result is exact (TwoSum).

Infinite bounds are legal, but never on the inner side: a float result that overflowed to +inf
stands for an exact value above the largest double, so a lower bound of +inf becomes the largest
double (and an upper bound of -inf its negative), in the rounding helpers and after every kernel
(``2*x`` near 1.7e308 would otherwise be the "interval" [inf, inf], and 1/(2x) the point 0).
For endpoint products ``0 * inf`` is taken as ``0`` (the standard
convention, sound for interval multiplication; the slot is still flagged, since the float product
is NaN); every other NaN bound an operation produces turns its result into ``[-inf, +inf]``.
"""

from __future__ import annotations

import casadi
import numpy as np

__all__ = ["IntervalFunction"]

_INF = np.inf
_MAX = np.finfo(float).max  # the largest double
_EPS = np.finfo(float).eps  # 2**-52; ulp(x) <= eps*|x| for normal x
_TINY = 2.0**-1074  # smallest subnormal: the ulp of every subnormal
_REL = 10.0 * _EPS  # libm margin: see _wdown
_ABS = 10.0 * _TINY
_TWO_OVER_PI = 2.0 / np.pi
# Range bounds used as clamps, widened by the libm margin because a libm result may lie a few
# ulps outside the exact range (e.g. sin(x) = 1 + eps is within 4 ulp of 1).
_ONE = 1.0 + 8 * _EPS
_COSH_MIN = 1.0 - 8 * _EPS
_PI_UP = np.pi * (1.0 + 8 * _EPS)

# Outward rounding. np.nextafter is ~30x slower than arithmetic, so shift by a multiple of |x|
# instead: x - (|x|*eps + tiny), evaluated in round-to-nearest, lies at least one ulp below x for
# every finite x (the exact shift is >= ulp(x), and the rounding of the subtraction can only land
# on a double that is still >= one ulp away; subnormals are covered by the tiny term). An
# overflowed x (+inf for a lower bound, -inf for an upper one) starts from the largest double.


def _down(x):
    """Lower bound for a correctly rounded result x (error <= 0.5 ulp). A result that overflowed
    to +inf stands for an exact value above the largest double, which is then the bound."""
    x = np.minimum(x, _MAX)
    return x - (np.abs(x) * _EPS + _TINY)


def _up(x):
    x = np.maximum(x, -_MAX)
    return x + (np.abs(x) * _EPS + _TINY)


def _wdown(x):
    """Lower bound, for the exact and the float values, from a libm result x = f(lo).

    With a libm error below 4 ulp, the exact minimum y is >= x - 4 ulp(y), and the float value at
    any other point of the box is >= y - 4 ulp(y): so 8 ulp(y) <= 8*eps*|x|*(1 + 4*eps) are
    needed. The exact shift is 10*eps*|x| and rounding the subtraction gives back at most half an
    ulp of the result, about eps/2*|x|.
    """
    x = np.minimum(x, _MAX)
    return x - (np.abs(x) * _REL + _ABS)


def _wup(x):
    x = np.maximum(x, -_MAX)
    return x + (np.abs(x) * _REL + _ABS)


def _whole(bad, lo, hi):
    if bad.any():
        return np.where(bad, -_INF, lo), np.where(bad, _INF, hi)
    return lo, hi


def _abs_iv(lo, hi):
    return np.maximum(np.maximum(lo, -hi), 0.0), np.maximum(-lo, hi)


# ---------------------------------------------------------------------------------------------
# Interval kernels. Unary: (lo, hi) -> (lo, hi); binary: (alo, ahi, blo, bhi) -> (lo, hi).
# Kernels must not modify their arguments: those are views of the work arrays.
# ---------------------------------------------------------------------------------------------

def _exact_points(lo, a, b, alo, ahi, bhi_or_blo, sign):
    """Where both operands are points and the float sum ``lo = a + sign*b`` is exact.

    The error of a float sum is itself a double (TwoSum, exact for finite sums): where it is 0
    the sum needs no widening. This keeps sums of constants exact (the exponent ``p - 1`` that
    CasADi writes when it differentiates ``x^p`` stays the integer 3 for p = 4, so ``x^3`` keeps
    its meaning for x < 0), as the ``lo == 0`` rule does for cancellations.
    """
    point = alo == ahi
    if not point.any():
        return None
    point &= bhi_or_blo[0] == bhi_or_blo[1]
    if not point.any():
        return None
    bs = sign * b
    bb = lo - a
    err = (a - (lo - bb)) + (bs - bb)
    return point & np.isfinite(lo) & (err == 0)


def _add(alo, ahi, blo, bhi):
    # a float sum that is exactly 0 is the exact sum (a + b = 0 iff a = -b): keep it exact, so
    # that structural zeros stay {0} (needed by the elimination's enclosure proof)
    lo, hi = alo + blo, ahi + bhi
    rlo, rhi = np.where(lo == 0, 0.0, _down(lo)), np.where(hi == 0, 0.0, _up(hi))
    exact = _exact_points(lo, alo, blo, alo, ahi, (blo, bhi), 1.0)
    if exact is not None and exact.any():
        rlo, rhi = np.where(exact, lo, rlo), np.where(exact, lo, rhi)
    return rlo, rhi


def _sub(alo, ahi, blo, bhi):
    lo, hi = alo - bhi, ahi - blo
    rlo, rhi = np.where(lo == 0, 0.0, _down(lo)), np.where(hi == 0, 0.0, _up(hi))
    exact = _exact_points(lo, alo, bhi, alo, ahi, (blo, bhi), -1.0)
    if exact is not None and exact.any():
        rlo, rhi = np.where(exact, lo, rlo), np.where(exact, lo, rhi)
    return rlo, rhi


_SPLIT = 134217729.0  # 2**27 + 1, Dekker's splitter


def _exact_product(p, a, ahi, b, bhi):
    """Where both factors are points and the float product ``p = a*b`` is exact.

    Dekker's TwoProduct error (exact without FMA when nothing overflows or underflows: factors
    below 2**995, the product above 2**-960) is 0 exactly where the product needs no widening;
    so ``rate * x`` at a collapsed face ``x = 0.5`` stays the double it is (issue 14 point 4: a
    bound tight in double arithmetic is proven, as rule 9 does for sums).
    """
    point = (a == ahi) & (b == bhi)
    if not point.any():
        return None
    ok = point & (np.abs(a) < 2.0**995) & (np.abs(b) < 2.0**995) & (np.abs(p) > 2.0**-960)
    if not ok.any():
        return None
    t = _SPLIT * a
    a1 = t - (t - a)
    a2 = a - a1
    t = _SPLIT * b
    b1 = t - (t - b)
    b2 = b - b1
    err = (((a1 * b1 - p) + a1 * b2) + a2 * b1) + a2 * b2
    return ok & (err == 0)


def _mul(alo, ahi, blo, bhi):
    p1, p2, p3, p4 = alo * blo, alo * bhi, ahi * blo, ahi * bhi
    # A NaN product is 0*inf (bounds are never NaN), to be counted as 0: fmin/fmax skip it,
    # and 0 is added to the hull below. The NaN test on the sum also fires on inf + -inf, but
    # then the hull is already [-inf, inf], so adding 0 changes nothing.
    lo = np.fmin(np.fmin(p1, p2), np.fmin(p3, p4))
    hi = np.fmax(np.fmax(p1, p2), np.fmax(p3, p4))
    zero_inf = np.isnan(p1 + p2 + p3 + p4)
    # a factor that is exactly 0 makes the product exactly 0 (no rounding to widen)
    exact0 = ((alo == 0) & (ahi == 0)) | ((blo == 0) & (bhi == 0))
    if zero_inf.any():  # the float product 0*inf is NaN: flag it (third element)
        lo = np.where(zero_inf, np.fmin(lo, 0.0), lo)
        hi = np.where(zero_inf, np.fmax(hi, 0.0), hi)
        return np.where(exact0, 0.0, _down(lo)), np.where(exact0, 0.0, _up(hi)), zero_inf
    rlo, rhi = np.where(exact0, 0.0, _down(lo)), np.where(exact0, 0.0, _up(hi))
    exact = _exact_product(p1, alo, ahi, blo, bhi)
    if exact is not None and exact.any():
        rlo, rhi = np.where(exact, p1, rlo), np.where(exact, p1, rhi)
    return rlo, rhi


def _div(alo, ahi, blo, bhi):
    q1, q2, q3, q4 = alo / blo, alo / bhi, ahi / blo, ahi / bhi
    # np.minimum propagates NaN (inf/inf), which then becomes a whole interval.
    lo = _down(np.minimum(np.minimum(q1, q2), np.minimum(q3, q4)))
    hi = _up(np.maximum(np.maximum(q1, q2), np.maximum(q3, q4)))
    return _whole(~((blo > 0) | (bhi < 0)), lo, hi)


def _inv(lo, hi):
    return _whole(~((lo > 0) | (hi < 0)), _down(1.0 / hi), _up(1.0 / lo))


def _sq(lo, hi):
    mlo, mhi = _abs_iv(lo, hi)
    return np.maximum(_down(mlo * mlo), 0.0), _up(mhi * mhi)


def _sqrt(lo, hi):
    return _whole(lo < 0, np.maximum(_down(np.sqrt(lo)), 0.0), _up(np.sqrt(hi)))


def _exact(fn):
    """Kernel for an increasing function that is exact in floating point (no rounding)."""
    return lambda lo, hi: (fn(lo), fn(hi))


def _monotone(fn, lower=-_INF, upper=_INF, dom_lo=None, dom_hi=None):
    """Kernel for an increasing libm function, optionally clamped to its range and domain."""

    def kernel(lo, hi):
        rlo, rhi = _wdown(fn(lo)), _wup(fn(hi))
        if lower != -_INF:
            rlo = np.maximum(rlo, lower)
        if upper != _INF:
            rhi = np.minimum(rhi, upper)
        if dom_lo is None and dom_hi is None:
            return rlo, rhi
        bad = np.zeros(lo.shape, bool)
        if dom_lo is not None:
            bad |= lo < dom_lo
        if dom_hi is not None:
            bad |= hi > dom_hi
        return _whole(bad, rlo, rhi)

    return kernel


def _acos(lo, hi):
    rlo, rhi = np.maximum(_wdown(np.arccos(hi)), 0.0), _wup(np.arccos(lo))
    return _whole((lo < -1) | (hi > 1), rlo, rhi)


def _cosh(lo, hi):
    mlo, mhi = _abs_iv(lo, hi)
    return np.maximum(_wdown(np.cosh(mlo)), _COSH_MIN), _wup(np.cosh(mhi))


def _quarter_periods(lo, hi):
    """Integer range [n0, n1] of multiples of pi/2 that may lie in [lo, hi] (a superset)."""
    ulo, uhi = lo * _TWO_OVER_PI, hi * _TWO_OVER_PI
    # The relative error of x*(2/pi) is about 1.5 eps; 16 eps leaves a wide safety margin, and
    # for |u| >= 2**50 it spans several integers, so huge arguments fall back to the wide case.
    ulo = ulo - (np.abs(ulo) * (16 * _EPS) + _ABS)
    uhi = uhi + (np.abs(uhi) * (16 * _EPS) + _ABS)
    return np.ceil(ulo), np.floor(uhi)


def _has_residue(n0, n1, r, m):
    """Whether an integer = r (mod m) lies in [n0, n1]; exact for |n0| < 2**52 (np.mod is slow)."""
    d = r - n0
    return n0 + (d - m * np.floor(d / m)) <= n1


def _sincos(fn, r_max, r_min):
    """Kernel for sin (maxima at u = 1 mod 4, minima at 3) or cos (0 and 2), u = x/(pi/2)."""

    def kernel(lo, hi):
        n0, n1 = _quarter_periods(lo, hi)
        wide = ~(n1 - n0 < 3)  # also catches NaN from infinite bounds
        slo, shi = fn(lo), fn(hi)
        rlo = np.maximum(_wdown(np.minimum(slo, shi)), -_ONE)
        rhi = np.minimum(_wup(np.maximum(slo, shi)), _ONE)
        rlo = np.where(wide | _has_residue(n0, n1, r_min, 4), -_ONE, rlo)
        rhi = np.where(wide | _has_residue(n0, n1, r_max, 4), _ONE, rhi)
        infinite = ~np.isfinite(lo + hi)  # sin(+-inf) is NaN
        return (rlo, rhi, infinite) if infinite.any() else (rlo, rhi)

    return kernel


def _tan(lo, hi):
    n0, n1 = _quarter_periods(lo, hi)
    pole = ~(n1 - n0 < 2) | _has_residue(n0, n1, 1, 2)
    return _whole(pole, _wdown(np.tan(lo)), _wup(np.tan(hi)))


def _copysign(alo, ahi, na, blo, bhi, nb):
    mlo, mhi = _abs_iv(alo, ahi)
    # b = -0.0 or NaN may carry a negative sign bit, so only b > 0 and b < 0 are decided.
    return np.where((blo > 0) & ~nb, mlo, -mhi), np.where((bhi < 0) & ~nb, -mlo, mhi), na


def _fminmax(pick):
    """fmin/fmax: a NaN operand is ignored, so the result may also be the other operand."""

    def kernel(alo, ahi, na, blo, bhi, nb):
        lo, hi = pick(alo, blo), pick(ahi, bhi)
        if na.any() or nb.any():
            lo = np.where(na, np.minimum(lo, blo), np.where(nb, np.minimum(lo, alo), lo))
            hi = np.where(na, np.maximum(hi, bhi), np.where(nb, np.maximum(hi, ahi), hi))
        return lo, hi, na & nb

    return kernel


def _hypot(alo, ahi, na, blo, bhi, nb):
    (a0, a1), (b0, b1) = _abs_iv(alo, ahi), _abs_iv(blo, bhi)
    nan = na | nb
    # hypot(+-inf, NaN) is +inf
    hi = np.where(nan, _INF, _wup(np.hypot(a1, b1)))
    return np.maximum(_wdown(np.hypot(a0, b0)), 0.0), hi, nan


def _atan2(ylo, yhi, xlo, xhi):
    # Off the closed negative x-axis (branch cut and origin) atan2 is continuous on the box and
    # its extremes over a box are at corners.
    cut = (xlo <= 0) & (ylo <= 0) & (yhi >= 0)
    c1, c2 = np.arctan2(ylo, xlo), np.arctan2(ylo, xhi)
    c3, c4 = np.arctan2(yhi, xlo), np.arctan2(yhi, xhi)
    lo = np.maximum(_wdown(np.minimum(np.minimum(c1, c2), np.minimum(c3, c4))), -_PI_UP)
    hi = np.minimum(_wup(np.maximum(np.maximum(c1, c2), np.maximum(c3, c4))), _PI_UP)
    return np.where(cut, -_PI_UP, lo), np.where(cut, _PI_UP, hi)


def _pow(alo, ahi, na, blo, bhi, nb):
    point = blo == bhi
    p = blo
    finite = np.isfinite(p)
    isint = point & finite & (np.floor(p) == p)
    odd = isint & (np.fmod(p, 2.0) != 0)
    pos = p > 0
    # Even integers (and any exponent when a >= 0) depend on |a| only, monotonically.
    mlo, mhi = _abs_iv(alo, ahi)
    e1, e2 = np.power(mlo, p), np.power(mhi, p)
    # Odd integers are monotone in a (for p < 0 only on one side of 0, checked below).
    o1, o2 = np.power(alo, p), np.power(ahi, p)
    plo = np.where(odd, np.where(pos, o1, o2), np.where(pos, e1, e2))
    phi = np.where(odd, np.where(pos, o2, o1), np.where(pos, e2, e1))
    plo = np.where(odd, _wdown(plo), np.maximum(_wdown(plo), 0.0))
    phi = _wup(phi)
    # Interval exponent on a positive base: a**b = exp(b*log(a)), each step enclosed soundly.
    llo, lhi = _wdown(np.log(alo)), _wup(np.log(ahi))
    mlo2, mhi2 = _mul(llo, lhi, blo, bhi)[:2]
    glo = np.maximum(_wdown(np.exp(mlo2)), 0.0)
    ghi = _wup(np.exp(mhi2))
    lo, hi = np.where(point, plo, glo), np.where(point, phi, ghi)
    bad = np.where(
        point,
        ~finite | (~isint & (alo < 0)) | (odd & ~pos & (alo <= 0) & (ahi >= 0)),
        ~(alo > 0),
    )
    lo, hi = _whole(bad, lo, hi)
    some = na | nb
    if some.any():  # pow(NaN, 0) = pow(1, NaN) = 1; NaN otherwise
        lo, hi = np.where(some, np.minimum(lo, 1.0), lo), np.where(some, np.maximum(hi, 1.0), hi)
        zero_exp = (blo == 0) & (bhi == 0) & ~nb
        unit_base = (alo == 1) & (ahi == 1) & ~na
        return lo, hi, (na & ~zero_exp) | (nb & ~unit_base)
    return lo, hi, some


# Logic. A possibly-NaN operand compares false, and counts as true (nonzero) in logic ops.
def _truth(true, false):
    """Interval [certainly true, possibly true] as 0/1 floats, plus a NaN flag (never)."""
    return true.astype(float), (~false).astype(float), np.zeros(true.shape, bool)


def _nonzero(lo, hi):
    return (lo > 0) | (hi < 0)


def _zero(lo, hi, nan):
    return (lo == 0) & (hi == 0) & ~nan


def _compare(true, false):
    def kernel(alo, ahi, na, blo, bhi, nb):
        return _truth(true(alo, ahi, blo, bhi) & ~(na | nb), false(alo, ahi, blo, bhi))

    return kernel


def _eq_true(alo, ahi, blo, bhi):
    return (alo == ahi) & (blo == bhi) & (alo == blo)


def _disjoint(alo, ahi, blo, bhi):
    return (ahi < blo) | (bhi < alo)


_lt = _compare(lambda alo, ahi, blo, bhi: ahi < blo, lambda alo, ahi, blo, bhi: alo >= bhi)
_le = _compare(lambda alo, ahi, blo, bhi: ahi <= blo, lambda alo, ahi, blo, bhi: alo > bhi)
_eq = _compare(_eq_true, _disjoint)


def _ne(alo, ahi, na, blo, bhi, nb):
    # NaN != x is true, so NaN cannot make "certainly true" fail, only "certainly false"
    return _truth(_disjoint(alo, ahi, blo, bhi), _eq_true(alo, ahi, blo, bhi) & ~(na | nb))


def _not(lo, hi, na):
    return _truth(_zero(lo, hi, na), _nonzero(lo, hi))


def _and(alo, ahi, na, blo, bhi, nb):
    za, zb = _zero(alo, ahi, na), _zero(blo, bhi, nb)
    return _truth(_nonzero(alo, ahi) & _nonzero(blo, bhi), za | zb)


def _or(alo, ahi, na, blo, bhi, nb):
    za, zb = _zero(alo, ahi, na), _zero(blo, bhi, nb)
    return _truth(_nonzero(alo, ahi) | _nonzero(blo, bhi), za & zb)


def _if_else_zero(clo, chi, nc, alo, ahi, na):
    t, z = _nonzero(clo, chi), _zero(clo, chi, nc)
    lo = np.where(t, alo, np.where(z, 0.0, np.minimum(alo, 0.0)))
    hi = np.where(t, ahi, np.where(z, 0.0, np.maximum(ahi, 0.0)))
    return lo, hi, na & ~z


# Not supported on purpose: OP_ERFINV (CasADi's own approximation is only ~3e-6 accurate, so
# bounds from scipy's erfinv would not contain its values), OP_FMOD, OP_REMAINDER, calls, ...
def _erf(x):
    """scipy.special.erf, imported on first use: scipy.special costs 0.3-1 s per process and
    only claims with erf need it."""
    from scipy import special

    return special.erf(x)


_C = casadi
_UNARY = {
    _C.OP_ASSIGN: (lambda lo, hi: (lo, hi), lambda x: x),
    _C.OP_NEG: (lambda lo, hi: (-hi, -lo), np.negative),
    _C.OP_TWICE: (_exact(lambda x: 2.0 * x), lambda x: 2.0 * x),
    _C.OP_SQ: (_sq, np.square),
    _C.OP_SQRT: (_sqrt, np.sqrt),
    _C.OP_INV: (_inv, lambda x: 1.0 / x),
    _C.OP_EXP: (_monotone(np.exp, lower=0.0), np.exp),
    _C.OP_LOG: (_monotone(np.log, dom_lo=0.0), np.log),
    _C.OP_LOG1P: (_monotone(np.log1p, dom_lo=-1.0), np.log1p),
    _C.OP_EXPM1: (_monotone(np.expm1, lower=-_ONE), np.expm1),
    _C.OP_SIN: (_sincos(np.sin, 1, 3), np.sin),
    _C.OP_COS: (_sincos(np.cos, 0, 2), np.cos),
    _C.OP_TAN: (_tan, np.tan),
    _C.OP_ASIN: (_monotone(np.arcsin, dom_lo=-1.0, dom_hi=1.0), np.arcsin),
    _C.OP_ACOS: (_acos, np.arccos),
    _C.OP_ATAN: (_monotone(np.arctan), np.arctan),
    _C.OP_SINH: (_monotone(np.sinh), np.sinh),
    _C.OP_COSH: (_cosh, np.cosh),
    _C.OP_TANH: (_monotone(np.tanh, lower=-_ONE, upper=_ONE), np.tanh),
    _C.OP_ASINH: (_monotone(np.arcsinh), np.arcsinh),
    _C.OP_ACOSH: (_monotone(np.arccosh, lower=0.0, dom_lo=1.0), np.arccosh),
    _C.OP_ATANH: (_monotone(np.arctanh, dom_lo=-1.0, dom_hi=1.0), np.arctanh),
    _C.OP_ERF: (_monotone(_erf, lower=-_ONE, upper=_ONE), _erf),
    _C.OP_FABS: (_abs_iv, np.abs),
    _C.OP_SIGN: (_exact(np.sign), np.sign),
    _C.OP_FLOOR: (_exact(np.floor), np.floor),
    _C.OP_CEIL: (_exact(np.ceil), np.ceil),
    _C.OP_NOT: (_not, lambda x: (x == 0).astype(float)),
}
_BINARY = {
    _C.OP_ADD: (_add, np.add),
    _C.OP_SUB: (_sub, np.subtract),
    _C.OP_MUL: (_mul, np.multiply),
    _C.OP_DIV: (_div, np.divide),
    _C.OP_POW: (_pow, np.power),
    _C.OP_CONSTPOW: (_pow, np.power),
    _C.OP_ATAN2: (_atan2, np.arctan2),
    _C.OP_HYPOT: (_hypot, np.hypot),
    _C.OP_COPYSIGN: (_copysign, np.copysign),
    _C.OP_FMIN: (_fminmax(np.minimum), np.fmin),
    _C.OP_FMAX: (_fminmax(np.maximum), np.fmax),
    _C.OP_LT: (_lt, lambda a, b: (a < b).astype(float)),
    _C.OP_LE: (_le, lambda a, b: (a <= b).astype(float)),
    _C.OP_EQ: (_eq, lambda a, b: (a == b).astype(float)),
    _C.OP_NE: (_ne, lambda a, b: (a != b).astype(float)),
    _C.OP_AND: (_and, lambda a, b: ((a != 0) & (b != 0)).astype(float)),
    _C.OP_OR: (_or, lambda a, b: ((a != 0) | (b != 0)).astype(float)),
    _C.OP_IF_ELSE_ZERO: (_if_else_zero, lambda c, a: np.where(c != 0, a, 0.0)),
}
# Kernels that take the operands' NaN flags and return the result's: the operations whose float
# result is not NaN for some NaN operand (fmin(NaN, 1) = 1, NaN < 1 is false, pow(NaN, 0) = 1...).
_NAN_AWARE = {_C.OP_NOT, _C.OP_POW, _C.OP_CONSTPOW, _C.OP_HYPOT, _C.OP_COPYSIGN, _C.OP_FMIN,
              _C.OP_FMAX, _C.OP_LT, _C.OP_LE, _C.OP_EQ, _C.OP_NE, _C.OP_AND, _C.OP_OR,
              _C.OP_IF_ELSE_ZERO}
_OP_NAMES = {getattr(_C, n): n for n in dir(_C) if n.startswith("OP_")}
_CONST, _INPUT, _OUTPUT, _UN, _BIN, _UN_NAN, _BIN_NAN = range(7)
# Discontinuous operations, for the continuity flags (see IntervalFunction, track_jumps): those
# with values in a discrete set are continuous on a box only where they are constant (a point
# enclosure); if_else_zero where its condition is decided; atan2 off its branch cut (the closed
# negative x-axis, origin included); copysign where the sign of b is decided.
_J_POINT, _J_IF, _J_ATAN2, _J_COPYSIGN = 1, 2, 3, 4
_JUMPS = {
    **{op: _J_POINT for op in (_C.OP_SIGN, _C.OP_FLOOR, _C.OP_CEIL, _C.OP_NOT, _C.OP_LT,
                               _C.OP_LE, _C.OP_EQ, _C.OP_NE, _C.OP_AND, _C.OP_OR)},
    _C.OP_IF_ELSE_ZERO: _J_IF,
    _C.OP_ATAN2: _J_ATAN2,
    _C.OP_COPYSIGN: _J_COPYSIGN,
}


def _local_jump(code, rlo, rhi, alo, ahi, blo, bhi):
    if code == _J_POINT:
        return rlo != rhi
    if code == _J_IF:
        return ~(((alo > 0) | (ahi < 0)) | ((alo == 0) & (ahi == 0)))
    if code == _J_ATAN2:  # atan2(y = a, x = b)
        return (blo <= 0) & (alo <= 0) & (ahi >= 0)
    return ~((blo > 0) | (bhi < 0))


class IntervalFunction:
    """Interval extension of a CasADi Function, evaluated on many boxes at once.

    Parameters
    ----------
    f : casadi.Function
        An SX Function (an MX Function is expanded to SX first). Every instruction must be one of
        the supported operations (see the module's ``_UNARY`` and ``_BINARY`` tables).

    Attributes
    ----------
    n_in, n_out : int
        Number of inputs and outputs of ``f``.

    Raises
    ------
    ValueError
        If ``f`` has free variables or contains an unsupported instruction (the message names
        the ``OP_*`` code).
    """

    def __init__(self, f: casadi.Function, track_jumps: bool | str = False):
        self.track_jumps = track_jumps
        if not f.is_a("SXFunction"):
            f = f.expand()
        if f.has_free():
            raise ValueError(f"Function {f.name()!r} has free variables")
        self.f = f
        self.n_in, self.n_out = f.n_in(), f.n_out()
        self._nnz_in = [f.nnz_in(i) for i in range(self.n_in)]
        self._nnz_out = [f.nnz_out(j) for j in range(self.n_out)]
        self._sz_w = f.sz_w()
        prog, unsupported = [], set()
        self._jump_codes = []
        for k in range(f.n_instructions()):
            op, ins, outs = f.instruction_id(k), f.instruction_input(k), f.instruction_output(k)
            if op == _C.OP_CONST:
                # CasADi folds e.g. acos(2) into a NaN constant: enclose it by [-inf, inf].
                # The raw value goes in the point-kernel slot for point().
                c = f.instruction_constant(k)
                clo, chi = (-_INF, _INF) if np.isnan(c) else (c, c)
                prog.append((_CONST, bool(np.isnan(c)), c, outs[0], clo, chi))
            elif op == _C.OP_INPUT:
                prog.append((_INPUT, None, None, outs[0], ins[0], ins[1]))
            elif op == _C.OP_OUTPUT:
                prog.append((_OUTPUT, None, None, ins[0], outs[0], outs[1]))
            elif op in _UNARY:
                kind = _UN_NAN if op in _NAN_AWARE else _UN
                prog.append((kind, *_UNARY[op], outs[0], ins[0], None))
                self._jump_codes.append((len(prog) - 1, _JUMPS.get(op, 0)))
            elif op in _BINARY:
                kind = _BIN_NAN if op in _NAN_AWARE else _BIN
                prog.append((kind, *_BINARY[op], outs[0], ins[0], ins[1]))
                self._jump_codes.append((len(prog) - 1, _JUMPS.get(op, 0)))
            else:
                unsupported.add(_OP_NAMES.get(op, f"op code {op}"))
        if unsupported:
            raise ValueError(
                f"IntervalFunction: unsupported instruction(s) {', '.join(sorted(unsupported))} "
                f"in Function {f.name()!r}"
            )
        self._prog = prog
        codes = dict(self._jump_codes)
        self._jump = [codes.get(k, 0) for k in range(len(prog))]
        self.jumps: list = []

    def _inputs(self, arrays, name):
        if len(arrays) != self.n_in:
            raise ValueError(f"{name}: expected {self.n_in} inputs, got {len(arrays)}")
        out = []
        for i, a in enumerate(arrays):
            a = np.asarray(a, dtype=float)
            if a.ndim == 1:
                a = a[:, None]
            if a.ndim != 2 or a.shape[0] != self._nnz_in[i]:
                raise ValueError(
                    f"{name}[{i}]: expected shape ({self._nnz_in[i]}, B) or "
                    f"({self._nnz_in[i]},), got {np.shape(arrays[i])}"
                )
            out.append(a)
        return out

    @staticmethod
    def _batch(*groups):
        sizes = {a.shape[1] for g in groups for a in g if a.shape[1] != 1}
        if len(sizes) > 1:
            raise ValueError(f"inconsistent numbers of boxes {sorted(sizes)}")
        return sizes.pop() if sizes else 1

    def __call__(self, lo, hi):
        """Enclose the outputs over boxes.

        Parameters
        ----------
        lo, hi : list of numpy.ndarray
            For each input ``i``, arrays of shape ``(nnz_in(i), B)`` (or ``(nnz_in(i),)`` for
            ``B = 1``; a second dimension of 1 is broadcast to ``B``) with the lower and upper
            bounds of every nonzero. A NaN bound means "unknown, possibly NaN": outputs computed
            from it are ``[-inf, inf]``, except where an operation absorbs NaN (comparisons,
            ``fmin``/``fmax``, ``if_else``...), which still give sound, possibly finite, bounds.

        Returns
        -------
        out_lo, out_hi : list of numpy.ndarray
            For each output ``j``, arrays of shape ``(nnz_out(j), B)``: a rigorous enclosure of
            the output nonzeros over each box. Bounds are never NaN.

        Raises
        ------
        ValueError
            On wrong shapes or a box with ``lo > hi``.
        """
        lo, hi = self._inputs(lo, "lo"), self._inputs(hi, "hi")
        nb = self._batch(lo, hi)
        in_lo, in_hi, in_nan = [], [], []
        for i, (a, b) in enumerate(zip(lo, hi, strict=True)):
            a, b = np.broadcast_to(a, (a.shape[0], nb)), np.broadcast_to(b, (b.shape[0], nb))
            if np.any(a > b):
                raise ValueError(f"input {i}: some lower bound exceeds its upper bound")
            nan = np.isnan(a) | np.isnan(b)
            in_lo.append(np.where(nan, -_INF, a))
            in_hi.append(np.where(nan, _INF, b))
            in_nan.append(nan)
        wlo, whi = np.zeros((self._sz_w, nb)), np.zeros((self._sz_w, nb))
        wnan = np.zeros((self._sz_w, nb), bool)
        out_lo = [np.zeros((n, nb)) for n in self._nnz_out]
        out_hi = [np.zeros((n, nb)) for n in self._nnz_out]
        track = self.track_jumps
        if track:
            wjump = np.zeros((self._sz_w, nb), bool)
            out_jump = [np.zeros((n, nb), bool) for n in self._nnz_out]
        isnan, where = np.isnan, np.where
        with np.errstate(all="ignore"):
            for step, (kind, kernel, _, o, a, b) in enumerate(self._prog):
                if kind == _BIN:
                    r = kernel(wlo[a], whi[a], wlo[b], whi[b])
                    nan = wnan[a] | wnan[b]
                    if len(r) == 3:
                        nan |= r[2]
                elif kind == _UN:
                    r = kernel(wlo[a], whi[a])
                    nan = wnan[a] | r[2] if len(r) == 3 else wnan[a]
                elif kind == _BIN_NAN:
                    r = kernel(wlo[a], whi[a], wnan[a], wlo[b], whi[b], wnan[b])
                    nan = r[2]
                elif kind == _UN_NAN:
                    r = kernel(wlo[a], whi[a], wnan[a])
                    nan = r[2]
                elif kind == _CONST:
                    wlo[o], whi[o], wnan[o] = a, b, kernel  # kernel slot: NaN constant
                    if track:
                        wjump[o] = kernel if track is True else False
                    continue
                elif kind == _INPUT:
                    wlo[o], whi[o], wnan[o] = in_lo[a][b], in_hi[a][b], in_nan[a][b]
                    if track:
                        wjump[o] = in_nan[a][b] if track is True else False
                    continue
                else:
                    out_lo[a][b] = where(wnan[o], -_INF, wlo[o])
                    out_hi[a][b] = where(wnan[o], _INF, whi[o])
                    if track:
                        out_jump[a][b] = wjump[o]
                    continue
                # [inf, inf] encloses no real number: a float result that overflowed (2*x near
                # the top of the double range) stands for an exact value beyond the largest
                # double, so the bound on the inner side is the largest double
                rlo, rhi = np.minimum(r[0], _MAX), np.maximum(r[1], -_MAX)
                # lo + hi is NaN iff a bound is NaN or the interval is [-inf, inf]; either way
                # the float value may be NaN somewhere (domain violation, inf - inf, ...).
                bad = isnan(rlo + rhi)
                if bad.any():
                    rlo, rhi = where(bad, -_INF, rlo), where(bad, _INF, rhi)
                if track:
                    # a slot may jump where an operand may, where this operation may (see
                    # _JUMPS), or where its value may be undefined (NaN)
                    j = wjump[a] | nan | bad if track is True else wjump[a].copy()
                    if b is not None:
                        j = j | wjump[b]
                    code = self._jump[step]
                    if code:
                        j = j | _local_jump(code, rlo, rhi, wlo[a], whi[a],
                                            wlo[b] if b is not None else None,
                                            whi[b] if b is not None else None)
                    wjump[o] = j
                wlo[o] = rlo
                whi[o] = rhi
                wnan[o] = nan | bad
        if track:
            self.jumps = out_jump
        return out_lo, out_hi

    def point(self, x):
        """Evaluate the Function in ordinary floating point with the same vectorised walk.

        Parameters
        ----------
        x : list of numpy.ndarray
            For each input, an array of shape ``(nnz_in(i), B)`` or ``(nnz_in(i),)``.

        Returns
        -------
        list of numpy.ndarray
            For each output, an array of shape ``(nnz_out(j), B)``; meant to be compared with
            CasADi's own numeric evaluation.
        """
        xs = self._inputs(x, "x")
        nb = self._batch(xs)
        xs = [np.broadcast_to(a, (a.shape[0], nb)) for a in xs]
        w = np.zeros((self._sz_w, nb))
        out = [np.zeros((n, nb)) for n in self._nnz_out]
        with np.errstate(all="ignore"):
            for kind, _, fn, o, a, b in self._prog:
                if kind == _BIN or kind == _BIN_NAN:
                    w[o] = fn(w[a], w[b])
                elif kind == _UN or kind == _UN_NAN:
                    w[o] = fn(w[a])
                elif kind == _CONST:
                    w[o] = fn
                elif kind == _INPUT:
                    w[o] = xs[a][b]
                else:
                    out[a][b] = w[o]
        return out
