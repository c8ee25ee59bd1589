"""Exact confirmation of counterexamples: arbitrary-precision interval evaluation (mpmath ``iv``).

A float counterexample is a point whose coordinates are doubles, i.e. exact rationals. Walking
the instruction list of the claim's SX Function with mpmath intervals at that point (and at the
exact values of the claim's constants, see :mod:`ehopt.verify.expr`) gives rigorous enclosures of
the condition, the neighbourhood and the domain conditions *in exact real arithmetic*. A
violation is confirmed only when these enclosures decide it: "refuted" then holds in exact
arithmetic, whatever the rounding of the float evaluation that found the point.

Every operation returns ``None`` where it cannot give a rigorous interval (outside its domain, a
comparison or ``sign`` that the enclosure does not decide, an unsupported operation): ``None``
propagates, and a ``None`` condition confirms nothing.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import mpmath
import numpy as np
from mpmath import iv

from .constants import EXACT_PREC, ivprec

__all__ = ["ExactFunction", "Confirmation", "confirm", "iv_asin", "iv_tan", "iv_atan2",
           "IV_FUNCTIONS"]


def _pos(x):
    return x is not None and bool(x.a > 0)


def _neg(x):
    return x is not None and bool(x.b < 0)


def _is_zero(x):
    return x is not None and bool(x.a == 0) and bool(x.b == 0)


def _nonzero(x):
    return _pos(x) or _neg(x)


def _point(v):
    return iv.mpf(v)


def iv_atan(x):
    return iv.atan2(x, iv.mpf(1))


def iv_atan2(y, x):
    """atan2 with its branch cut on the negative x-axis; None where it cannot be decided."""
    if y is None or x is None:
        return None
    if _pos(x):
        return iv.atan2(y, x)
    if _neg(x):
        if _pos(y) or _neg(y):
            return iv.atan2(y, x)
        if _is_zero(y):
            return +iv.pi
        return None
    if _is_zero(x):
        if _pos(y):
            return iv.pi / 2
        if _neg(y):
            return -iv.pi / 2
    return None


def iv_asin(x):
    if x is None or not (bool(x.a >= -1) and bool(x.b <= 1)):
        return None
    # asin(x) = 2 atan(x / (1 + sqrt(1 - x^2))), an identity on [-1, 1] with a positive divisor
    r = 1 - x * x
    r = iv.mpf([max(r.a, 0), r.b]) if bool(r.b >= 0) else None
    if r is None:
        return None
    return 2 * iv_atan(x / (1 + iv.sqrt(r)))


def iv_tan(x):
    if x is None:
        return None
    c = iv.cos(x)
    if not _nonzero(c):
        return None
    return iv.sin(x) / c


def _exp(x):
    return iv.exp(x)


def _tanh(x):
    # tanh(x) = 1 - 2/(exp(2x) + 1); the divisor is > 1, so the interval formula is rigorous
    return 1 - 2 / (iv.exp(2 * x) + 1)


def _sinh(x):
    return (iv.exp(x) - iv.exp(-x)) / 2


def _cosh(x):
    c = (iv.exp(x) + iv.exp(-x)) / 2
    return iv.mpf([max(c.a, 1), max(c.b, 1)])


IV_FUNCTIONS = {
    "exp": _exp,
    "sin": iv.sin,
    "cos": iv.cos,
    "atan": iv_atan,
    "arctan": iv_atan,
    "tanh": _tanh,
    "sinh": _sinh,
    "cosh": _cosh,
}


def _guard(fn):
    def g(*args):
        if any(a is None for a in args):
            return None
        try:
            return fn(*args)
        except Exception:  # noqa: BLE001 - any failure (NoConvergence, ...) confirms nothing
            return None

    return g


def _sqrt(x):
    return iv.sqrt(x) if bool(x.a >= 0) else None


def _log(x):
    return iv.log(x) if _pos(x) else None


def _div(a, b):
    return a / b if _nonzero(b) else None


def _inv(a):
    return 1 / a if _nonzero(a) else None


def _mpf(x_point):
    """The exact mpf of a point interval's endpoint (no rounding to the working precision)."""
    return mpmath.mp.make_mpf(x_point._mpi_[0])


def _pow(a, b):
    if bool(b.a == b.b):  # point exponent
        p = _mpf(b)
        if p == mpmath.floor(p) and abs(p) <= 4096:  # integer exponent
            n = int(p)
            if n < 0 and not _nonzero(a):
                return None
            return a**n
    if _pos(a):
        return iv.exp(b * iv.log(a))
    if _is_zero(a) and _pos(b):
        return iv.mpf(0)
    return None


def _sign(x):
    if _pos(x):
        return iv.mpf(1)
    if _neg(x):
        return iv.mpf(-1)
    if _is_zero(x):
        return iv.mpf(0)
    return None


def _floor(x):
    a, b = mpmath.floor(_mpf(x.a)), mpmath.floor(_mpf(x.b))
    return iv.mpf(a) if a == b else None


def _ceil(x):
    a, b = mpmath.ceil(_mpf(x.a)), mpmath.ceil(_mpf(x.b))
    return iv.mpf(a) if a == b else None


def _abs(x):
    if bool(x.a >= 0):
        return x
    if bool(x.b <= 0):
        return -x
    return iv.mpf([0, max(-x.a, x.b)])


def _fmin(a, b):
    return iv.mpf([min(a.a, b.a), min(a.b, b.b)])


def _fmax(a, b):
    return iv.mpf([max(a.a, b.a), max(a.b, b.b)])


def _truth(value):
    return None if value is None else iv.mpf(1 if value else 0)


def _lt(a, b):
    if bool(a.b < b.a):
        return iv.mpf(1)
    if bool(a.a >= b.b):
        return iv.mpf(0)
    return None


def _le(a, b):
    if bool(a.b <= b.a):
        return iv.mpf(1)
    if bool(a.a > b.b):
        return iv.mpf(0)
    return None


def _eq(a, b):
    d = a - b
    if _is_zero(d):
        return iv.mpf(1)
    if _nonzero(d):
        return iv.mpf(0)
    return None


def _ne(a, b):
    r = _eq(a, b)
    return None if r is None else 1 - r


def _truthy(x):
    return True if _nonzero(x) else (False if _is_zero(x) else None)


def _not(x):
    t = _truthy(x)
    return None if t is None else _truth(not t)


def _and(a, b):
    ta, tb = _truthy(a), _truthy(b)
    if ta is False or tb is False:
        return iv.mpf(0)
    if ta and tb:
        return iv.mpf(1)
    return None


def _or(a, b):
    ta, tb = _truthy(a), _truthy(b)
    if ta or tb:
        return iv.mpf(1)
    if ta is False and tb is False:
        return iv.mpf(0)
    return None


def _if_else_zero(c, a):
    t = _truthy(c)
    if t is None:
        return None
    return a if t else iv.mpf(0)


def _copysign(a, b):
    m = _abs(a)
    if _pos(b):
        return m
    if _neg(b):
        return -m
    return None


def _hypot(a, b):
    return iv.sqrt(a * a + b * b)


def _atanh(x):
    if not (bool(x.a > -1) and bool(x.b < 1)):
        return None
    return iv.log((1 + x) / (1 - x)) / 2


def _asinh(x):
    return iv.log(x + iv.sqrt(x * x + 1)) if bool(x.a >= 0) else -iv.log(-x + iv.sqrt(x * x + 1))


def _acosh(x):
    return iv.log(x + iv.sqrt(x * x - 1)) if bool(x.a >= 1) else None


def _acos(x):
    s = iv_asin(x)
    return None if s is None else iv.pi / 2 - s


def _log1p(x):
    return iv.log(1 + x) if bool(x.a > -1) else None


def _expm1(x):
    return iv.exp(x) - 1


_C = ca
_UNARY = {
    _C.OP_ASSIGN: lambda x: x,
    _C.OP_NEG: lambda x: -x,
    _C.OP_TWICE: lambda x: 2 * x,
    _C.OP_SQ: lambda x: x**2,
    _C.OP_SQRT: _sqrt,
    _C.OP_INV: _inv,
    _C.OP_EXP: _exp,
    _C.OP_LOG: _log,
    _C.OP_LOG1P: _log1p,
    _C.OP_EXPM1: _expm1,
    _C.OP_SIN: iv.sin,
    _C.OP_COS: iv.cos,
    _C.OP_TAN: iv_tan,
    _C.OP_ASIN: iv_asin,
    _C.OP_ACOS: _acos,
    _C.OP_ATAN: iv_atan,
    _C.OP_SINH: _sinh,
    _C.OP_COSH: _cosh,
    _C.OP_TANH: _tanh,
    _C.OP_ASINH: _asinh,
    _C.OP_ACOSH: _acosh,
    _C.OP_ATANH: _atanh,
    _C.OP_FABS: _abs,
    _C.OP_SIGN: _sign,
    _C.OP_FLOOR: _floor,
    _C.OP_CEIL: _ceil,
    _C.OP_NOT: _not,
}
_BINARY = {
    _C.OP_ADD: lambda a, b: a + b,
    _C.OP_SUB: lambda a, b: a - b,
    _C.OP_MUL: lambda a, b: a * b,
    _C.OP_DIV: _div,
    _C.OP_POW: _pow,
    _C.OP_CONSTPOW: _pow,
    _C.OP_ATAN2: iv_atan2,
    _C.OP_HYPOT: _hypot,
    _C.OP_COPYSIGN: _copysign,
    _C.OP_FMIN: _fmin,
    _C.OP_FMAX: _fmax,
    _C.OP_LT: _lt,
    _C.OP_LE: _le,
    _C.OP_EQ: _eq,
    _C.OP_NE: _ne,
    _C.OP_AND: _and,
    _C.OP_OR: _or,
    _C.OP_IF_ELSE_ZERO: _if_else_zero,
}
_UNARY = {k: _guard(v) for k, v in _UNARY.items()}
_BINARY = {k: _guard(v) for k, v in _BINARY.items()}


class ExactFunction:
    """Rigorous arbitrary-precision evaluation of an SX Function at exact points.

    ``f(*inputs)`` takes, per input of the Function, a sequence of numbers (doubles, taken
    exactly) or mpmath intervals, and returns per output a list of intervals or ``None``.
    """

    def __init__(self, f: ca.Function):
        if not f.is_a("SXFunction"):
            f = f.expand()
        self.f = f
        self._prog = []
        for k in range(f.n_instructions()):
            op, ins, outs = f.instruction_id(k), f.instruction_input(k), f.instruction_output(k)
            if op == _C.OP_CONST:
                c = f.instruction_constant(k)
                self._prog.append((0, None, outs[0], c, None))
            elif op == _C.OP_INPUT:
                self._prog.append((1, None, outs[0], ins[0], ins[1]))
            elif op == _C.OP_OUTPUT:
                self._prog.append((2, None, ins[0], outs[0], outs[1]))
            elif op in _UNARY:
                self._prog.append((3, _UNARY[op], outs[0], ins[0], None))
            elif op in _BINARY:
                self._prog.append((4, _BINARY[op], outs[0], ins[0], ins[1]))
            else:  # unsupported: its result is unknown
                self._prog.append((5, None, outs[0], None, None))

    def __call__(self, *inputs, prec: int = EXACT_PREC):
        f = self.f
        with ivprec(prec):
            args = []
            for v in inputs:
                vals = []
                for a in np.atleast_1d(np.asarray(v, dtype=object)).ravel():
                    if a is None:
                        vals.append(None)
                    elif isinstance(a, (float, int, np.floating, np.integer)):
                        af = float(a)
                        vals.append(None if not np.isfinite(af) else _point(af))
                    else:
                        vals.append(a)
                args.append(vals)
            w: list = [None] * f.sz_w()
            out = [[None] * f.nnz_out(j) for j in range(f.n_out())]
            for kind, fn, o, a, b in self._prog:
                if kind == 0:
                    w[o] = _point(a) if np.isfinite(a) else None
                elif kind == 1:
                    w[o] = args[a][b]
                elif kind == 2:
                    out[a][b] = w[o]
                elif kind == 3:
                    w[o] = fn(w[a])
                elif kind == 4:
                    w[o] = fn(w[a], w[b])
                else:
                    w[o] = None
        return out


@dataclass(frozen=True)
class Confirmation:
    """Whether a point violates a claim in exact arithmetic.

    ``confirmed`` is True only when proven; ``kind`` is ``"condition"`` (the condition violates
    the claim outside the neighbourhood) or ``"domain"`` (an expression of the claim is
    undefined there, e.g. ``sqrt`` of a negative number); ``detail`` says which, or why not.
    """

    confirmed: bool
    kind: str
    detail: str
    condition: tuple | None = None
    neighbourhood: tuple | None = None


def _bounds(x):
    if x is None:
        return None
    from .constants import directed_float

    return (directed_float(x._mpi_[0], False), directed_float(x._mpi_[1], True))


def confirm(sound, x: np.ndarray, w: np.ndarray, *, strict: bool, level: float,
            precs=(EXACT_PREC, 4 * EXACT_PREC)) -> Confirmation:
    """Check a violation of a claim exactly at the full point (states ``x``, inputs ``w``).

    ``sound`` is the problem's :class:`~ehopt.verify.sound.SoundForm`: its ``exact`` Function
    maps (x, w, constants) to (condition, neighbourhood, *domain), in exact arithmetic.
    """
    last = Confirmation(False, "condition", "not evaluated")
    for prec in precs:
        consts = [c.interval(prec) for c in sound.constants]
        out = sound.exact_fn(list(x), list(w), consts, prec=prec)
        cond, neigh = out[0][0], out[1][0]
        doms = [out[2 + k][0] for k in range(len(sound.domain_info))]
        for d, (strict_d, what) in zip(doms, sound.domain_info):
            if d is not None and (bool(d.b < 0) or (strict_d and bool(d.b <= 0))):
                return Confirmation(True, "domain", f"undefined ({what} fails)", None, None)
        with ivprec(prec):
            dom_ok = all(
                d is not None and (bool(d.a > 0) if s else bool(d.a >= 0))
                for d, (s, _) in zip(doms, sound.domain_info)
            )
            outside = neigh is not None and bool(neigh.a > mpmath.mpf(level))
            if strict:
                bad = cond is not None and bool(cond.a >= 0)
            else:
                bad = cond is not None and bool(cond.a > 0)
        if dom_ok and outside and bad:
            return Confirmation(True, "condition", f"confirmed with {prec}-bit intervals",
                                _bounds(cond), _bounds(neigh))
        why = ("the domain is not decided" if not dom_ok else
               "the neighbourhood is not decided above the level" if not outside else
               "the condition is not decided as a violation")
        last = Confirmation(False, "condition", f"not confirmed in exact arithmetic ({why})",
                            _bounds(cond), _bounds(neigh))
    return last
