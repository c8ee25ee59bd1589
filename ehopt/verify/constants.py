"""Exact constants and domain conditions of claim expressions (used by :mod:`.expr`).

While a claim is parsed inside :func:`collecting`, every constant that is not a double (and every
double other than ``0, +-1, +-2, +-0.5``) becomes a symbol registered as a :class:`Constant`
with its exact value, and every domain condition of the expression as written a
:class:`Domain`; see docs/verification.md, "Soundness rules".
"""

from __future__ import annotations

import contextvars
import math
from contextlib import contextmanager
from dataclasses import dataclass, field
from fractions import Fraction

import casadi as ca
import mpmath

from ..errors import InputError

__all__ = ["Constant", "Domain", "Collector", "collecting", "ivprec", "EXACT_PREC"]

EXACT_PREC = 256
"""Bits of the mpmath intervals that hold irrational constants (and of exact confirmation)."""
_MAX_POW = 4096  # largest integer exponent folded exactly (beyond it: an interval)
_KEEP = {0.0, 1.0, -1.0, 2.0, -2.0, 0.5, -0.5}  # doubles whose products CasADi folds exactly


@contextmanager
def ivprec(prec: int):
    """Set the working precision of mpmath's interval context (it has no workprec)."""
    old = mpmath.iv.prec
    mpmath.iv.prec = max(prec, old)
    try:
        yield
    finally:
        mpmath.iv.prec = old


@dataclass(frozen=True)
class Constant:
    """A constant of a claim that is not a double: a symbol standing for an exact real.

    Attributes
    ----------
    symbol : casadi.SX
        The scalar symbol in the expressions.
    text : str
        The constant as written.
    lo, hi, nearest : float
        Outward rounded double enclosure and the double nearest the value.
    exact : Fraction or None
        The value, when it is rational.
    """

    symbol: ca.SX
    text: str
    lo: float
    hi: float
    nearest: float
    exact: Fraction | None
    _ev: object = field(repr=False, compare=False, default=None)

    def interval(self, prec: int = EXACT_PREC):
        """A rigorous mpmath interval of the value at ``prec`` bits."""
        with ivprec(prec):
            return self._ev()


@dataclass(frozen=True)
class Domain:
    """A domain condition of an expression as written: ``expr > 0`` (strict) or ``>= 0``."""

    expr: ca.SX
    strict: bool
    what: str


@dataclass
class Collector:
    """Constants and domain conditions gathered while parsing (see :func:`collecting`)."""

    constants: list[Constant] = field(default_factory=list)
    domain: list[Domain] = field(default_factory=list)
    _by_key: dict = field(default_factory=dict)

    @property
    def symbols(self) -> ca.SX:
        return ca.vertcat(*[c.symbol for c in self.constants]) if self.constants else ca.SX(0, 1)

    def nearest(self, expr):
        """``expr`` with every constant symbol replaced by the double nearest its value."""
        if not self.constants:
            return expr
        return ca.substitute(expr, self.symbols, ca.DM([c.nearest for c in self.constants]))


_ACTIVE: contextvars.ContextVar[Collector | None] = contextvars.ContextVar("ehopt_collector",
                                                                          default=None)


@contextmanager
def collecting():
    """Collect the constants and domain conditions of every expression parsed in the block."""
    c = Collector()
    token = _ACTIVE.set(c)
    try:
        yield c
    finally:
        _ACTIVE.reset(token)


# -- exact constants -------------------------------------------------------------------------
class _Const:
    """An exact constant during parsing: a rational (``frac``) or an mpmath interval closure."""

    __slots__ = ("frac", "ev", "text")

    def __init__(self, frac: Fraction | None, ev, text: str):
        self.frac, self.ev, self.text = frac, ev, text

    @classmethod
    def rational(cls, q: Fraction, text: str):
        return cls(q, lambda: mpmath.iv.mpf(q.numerator) / q.denominator, text)

    def interval(self, prec: int = EXACT_PREC):
        with ivprec(prec):
            return self.ev()


def directed_float(raw, up: bool) -> float:
    """The double just below (``up=False``) or above an mpmath value (a raw ``_mpf_`` tuple).

    mpmath's ``to_float(x, rnd="f"/"c")`` rounds in the given direction only in the normal
    range: below it the result is the nearest subnormal or 0 whatever ``rnd`` says (1e-400 gave
    [0, 0], 1e-320 the subnormal below it for both ends), and just above the largest double it
    is inf for ``"f"`` too. So the nearest double is corrected by exact comparison (rule 18).
    """
    from mpmath.libmp import to_float

    exact = mpmath.mp.make_mpf(raw)
    d = to_float(raw, rnd="n")
    if up:
        while mpmath.mpf(d) < exact:
            d = math.nextafter(d, math.inf)
    else:
        while mpmath.mpf(d) > exact:
            d = math.nextafter(d, -math.inf)
    return d


def _outward(enc) -> tuple[float, float]:
    """Outward rounded double bounds of an mpmath interval."""
    return directed_float(enc._mpi_[0], False), directed_float(enc._mpi_[1], True)


def _sign_of(c: _Const, field_: str, text: str) -> int:
    """-1, 0 or 1, decided exactly; InputError when an interval cannot decide it."""
    if c.frac is not None:
        return (c.frac > 0) - (c.frac < 0)
    v = c.interval()
    if v.a > 0:
        return 1
    if v.b < 0:
        return -1
    raise InputError(field_, text, f"constants whose sign can be decided ({c.text})")


def _rational_power(base: Fraction, n: int) -> Fraction | None:
    if abs(n) > _MAX_POW or (base.numerator.bit_length() + base.denominator.bit_length()) * abs(
        n
    ) > 200_000:
        return None
    if n < 0 and base == 0:
        return None
    return base**n


def _one():
    return _Const.rational(Fraction(1), "1")


def _plus_one(c: _Const) -> _Const:
    if c.frac is not None:
        return _Const.rational(c.frac + 1, f"{c.text}+1")
    ev = c.ev
    return _Const(None, lambda: ev() + 1, f"{c.text}+1")
