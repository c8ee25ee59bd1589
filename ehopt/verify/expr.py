"""A small, safe parser from expression strings (in claim files) to CasADi SX.

Grammar: numbers, names, ``+ - * / ** ^`` (``^`` is a power, as in most papers), unary minus,
parentheses, single comparisons ``< <= > >= == !=`` (1 when true, 0 when false), the functions
in :data:`FUNCTIONS` and ``if_else(c, a, b)`` (``a`` where ``c`` is nonzero, else ``b``). Nothing
else of Python is accepted (no attributes, subscripts, keywords), so a claim file cannot run code.

Exact semantics (see docs/verification.md, "Soundness rules")
--------------------------------------------------------------
* A literal denotes its exact decimal value (``0.1`` is 1/10, not the double nearest it); ``pi``
  and ``e`` are the real constants; a name bound to a number (gains, parameters, ``[constants]``)
  denotes that double exactly.
* Constant subexpressions are folded *exactly*: rationals with :class:`fractions.Fraction`
  (``(1e16 + 1) - 1e16`` is 1, not 0), everything else (``pi``, ``sqrt(2)``, ``exp(1)``...) as an
  mpmath interval. A constant whose value is a double becomes that double; any other becomes a
  fresh symbol registered with the active :class:`Collector` (its exact value and an outward
  rounded double interval), so the sound levels never use a rounded value. Without a collector
  (callers that only want numbers) such a constant becomes the double nearest its value.
* The *domain* of the expression as written (before CasADi simplifies ``sqrt(x)*sqrt(x)`` to
  ``x`` or ``0*log(x)`` to ``0``) is collected as conditions ``g > 0`` or ``g >= 0``: arguments
  of ``sqrt``, ``log``, ``asin``/``acos``, bases of fractional or negative powers, divisors,
  ``tan`` poles (``|cos(a)| > 0``), ``atan2(0, 0)``. Both branches of ``if_else`` count.
"""

from __future__ import annotations

import ast
import math
from fractions import Fraction

import casadi as ca
import mpmath

from ..errors import InputError
from . import budget
from .constants import (
    _ACTIVE,
    _KEEP,
    _MAX_POW,
    EXACT_PREC,
    Collector,
    Constant,
    Domain,
    _Const,
    _one,
    _outward,
    _plus_one,
    _rational_power,
    _sign_of,
    collecting,
    ivprec,
)

__all__ = ["parse_expression", "FUNCTIONS", "CONSTANTS", "Collector", "collecting", "Constant",
           "Domain", "EXACT_PREC", "ivprec"]

FUNCTIONS = {
    "sqrt": ca.sqrt,
    "exp": ca.exp,
    "log": ca.log,
    "sin": ca.sin,
    "cos": ca.cos,
    "tan": ca.tan,
    "asin": ca.asin,
    "acos": ca.acos,
    "atan": ca.atan,
    "arctan": ca.atan,
    "tanh": ca.tanh,
    "abs": ca.fabs,
    "sign": ca.sign,
    "min": ca.fmin,
    "max": ca.fmax,
    "atan2": ca.atan2,
    "cosh": ca.cosh,
    "sinh": ca.sinh,
    "if_else": lambda c, a, b: ca.if_else(c, a, b),
}
"""Functions usable in expressions, with their number of arguments checked at parse time."""

_ARITY = {"min": 2, "max": 2, "atan2": 2, "if_else": 3}
CONSTANTS = {"pi": math.pi, "e": math.e}
# Parser limits (docs/verification.md, "Parser limits"): each keeps one step of the parser short,
# so that the time budget (budget.py), checked at every node, bounds the whole parse
_MAX_LENGTH = 20000  # characters of an expression
_MAX_DEPTH = 200  # nesting levels
MAX_EXPONENT = 400  # |decimal exponent| of a literal written with e/E
_MAX_DIGITS = 4300  # digits of a decimal literal (Python's own limit of int conversion)
_MAX_RATIONAL_BITS = 65536  # bits of the operands of an exact rational fold (else an interval)


def _to_float(q) -> float:
    """The double nearest an int or Fraction, +-inf beyond the double range: a value below
    2**1024 still rounds to inf from MAX + ulp/2 on, where float() raises OverflowError."""
    try:
        return float(q)
    except OverflowError:
        return math.inf if q > 0 else -math.inf


def _bits(q: Fraction) -> int:
    return q.numerator.bit_length() + q.denominator.bit_length()


def _exponent_in_range(written: str, fail) -> None:
    """Refuse a literal whose decimal exponent is outside [-MAX_EXPONENT, MAX_EXPONENT]: its
    exact value would have that many digits (``1e-99999999`` took minutes to convert)."""
    low = written.lower()
    if "e" not in low or low.startswith("0x"):
        return
    exp = low.rsplit("e", 1)[1]
    digits = exp.lstrip("+-")
    if not digits.isdigit() or len(digits) > 6 or int(digits) > MAX_EXPONENT:
        fail(f"literals with a decimal exponent in [-{MAX_EXPONENT}, {MAX_EXPONENT}] "
             f"(not {written[:40]})")

_COMPARE = {ast.Lt: ca.lt, ast.LtE: ca.le, ast.Gt: ca.gt, ast.GtE: ca.ge, ast.Eq: ca.eq,
            ast.NotEq: ca.ne}


def parse_expression(
    text: str, names: dict[str, ca.SX | float], *, field: str = "expression"
) -> ca.SX:
    """Turn ``text`` into an SX expression over the given names.

    Parameters
    ----------
    text : str
        The expression, e.g. ``"0.5*s1^2 + 0.5*s2^2"``.
    names : dict
        Symbols (or numbers) that names in the text may refer to.
    field : str
        Where the text came from, for error messages (e.g. ``"claim.lyapunov"``).

    Raises
    ------
    InputError
        On a syntax error, an unknown name or function, any construct outside the grammar, or a
        constant outside a function's domain (``log(0)``, ``1/0``).
    """
    if not isinstance(text, str):
        raise InputError(field, text, "an expression string")
    if len(text) > _MAX_LENGTH:
        raise InputError(field, text, f"an expression of at most {_MAX_LENGTH} characters")
    if not text.isascii():
        # Python normalises identifiers (NFKC): "ℯ^x" would silently mean e^x and a full-width
        # "ｘ" the state x, so what a reader sees need not be what is checked
        bad = next(c for c in text if not c.isascii())
        raise InputError(field, text, f"an ASCII expression (not {bad!r}, U+{ord(bad):04X})")
    # "^" is a power here; Python parses it as xor with a precedence below "+", so it must be
    # rewritten before parsing ("a*b^2 + c" would otherwise mean (a*b)^(2 + c))
    source = text.strip().replace("^", "**")
    try:
        tree = ast.parse(source, mode="eval")
    except SyntaxError as exc:
        raise InputError(field, text, f"a valid expression ({exc.msg})") from None
    except (ValueError, MemoryError, RecursionError) as exc:
        raise InputError(field, text, f"a valid expression ({type(exc).__name__})") from None
    valid = ", ".join(sorted(names)) or "none"
    collector = _ACTIVE.get()
    iv = mpmath.iv

    def fail(expected):
        raise InputError(field, text, expected)

    def sx(v, node=None):
        """Materialise a value (SX or exact constant) as SX."""
        if not isinstance(v, _Const):
            return v
        if v.frac is not None:
            f = _to_float(v.frac)
            if math.isfinite(f) and Fraction(f) == v.frac:
                # exactly a double. CasADi reassociates and folds products of constants in
                # floating point ((x*c)*c becomes fl(c*c)*x), so for the sound level every
                # double other than 0, +-1, +-2, +-0.5 is a symbol too (a point interval)
                if collector is None or f in _KEEP:
                    return ca.SX(f)
                return constant(("q", v.frac), v, f, f, f)
        enc = v.interval()
        lo, hi = _outward(enc)
        if not (math.isfinite(lo) and math.isfinite(hi)):
            fail(f"constants within the double range ({v.text})")
        mid = float(v.frac) if v.frac is not None else 0.5 * (lo + hi)
        if collector is None:
            return ca.SX(mid)
        key = ("q", v.frac) if v.frac is not None else ("t", v.text)
        return constant(key, v, lo, hi, mid)

    def constant(key, v, lo, hi, mid):
        c = collector._by_key.get(key)
        if c is None:
            sym = ca.SX.sym(f"const_{len(collector.constants)}")
            c = Constant(sym, v.text, lo, hi, mid, v.frac, v.ev)
            collector.constants.append(c)
            collector._by_key[key] = c
        return c.symbol

    def need(expr_sx, strict, what):
        if collector is not None:
            collector.domain.append(Domain(expr_sx, strict, what))

    one_line = "\n" not in source and source.isascii()

    def seg(node):
        if one_line:  # offsets are byte offsets, equal to character offsets for ASCII
            return source[node.col_offset : node.end_col_offset]
        return ast.get_source_segment(source, node) or "?"

    def check_const(ok: bool, what: str):
        if not ok:
            fail(f"constants inside the domain ({what})")

    def build(node, depth=0):
        budget.check(f"parsing {field}")
        if depth > _MAX_DEPTH:
            fail(f"an expression nested at most {_MAX_DEPTH} levels deep")
        if isinstance(node, ast.Expression):
            return build(node.body, depth + 1)
        if (
            isinstance(node, ast.Constant)
            and isinstance(node.value, (int, float))
            and not isinstance(node.value, bool)
        ):
            value = _to_float(node.value)
            if not math.isfinite(value):
                fail("finite numbers")
            written = seg(node).replace("_", "")
            _exponent_in_range(written, fail)
            try:
                q = Fraction(written)  # the decimal as written, exactly
            except (ValueError, ZeroDivisionError):
                if not isinstance(node.value, int):  # (an int is exact: 0x1f, 0o17, ...)
                    fail(f"decimal literals of at most {_MAX_DIGITS} digits "
                         f"(not {written[:40]}...)")
                q = Fraction(node.value)
            return _Const.rational(q, written)
        if isinstance(node, ast.Name):
            if node.id in names:
                v = names[node.id]
                if isinstance(v, (int, float)) and not isinstance(v, bool):
                    if not math.isfinite(v):
                        fail(f"finite values of names ({node.id} = {v})")
                    return _Const.rational(Fraction(v), node.id)
                return ca.SX(v)
            if node.id == "pi":
                return _Const(None, lambda: iv.pi, "pi")
            if node.id == "e":
                return _Const(None, lambda: iv.e, "e")
            fail(f"names among: {valid} (unknown name {node.id!r})")
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
            inner = build(node.operand, depth + 1)
            if isinstance(node.op, ast.UAdd):
                return inner
            if isinstance(inner, _Const):
                ev = inner.ev
                return _Const(-inner.frac if inner.frac is not None else None,
                              lambda: -ev(), f"-({inner.text})")
            return -inner
        if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Pow):
            return binop(node, build(node.left, depth + 1), build(node.right, depth + 1))
        if isinstance(node, ast.BinOp):
            # a left-nested chain a + b - c * d ... is built iteratively, so that a flat sum of
            # hundreds of terms is not "nested" hundreds of levels deep (only real nesting is)
            chain = []
            while isinstance(node, ast.BinOp) and not isinstance(node.op, ast.Pow):
                chain.append(node)
                node = node.left
            value = build(node, depth + 1)
            for link in reversed(chain):
                value = binop(link, value, build(link.right, depth + 1))
            return value
        if isinstance(node, ast.Compare):
            if len(node.ops) != 1 or type(node.ops[0]) not in _COMPARE:
                fail("single comparisons < <= > >= == !=")
            a, b = build(node.left, depth + 1), build(node.comparators[0], depth + 1)
            if isinstance(a, _Const) and isinstance(b, _Const):
                d = _sign_of(sub(a, b), field, text)
                truth = {ast.Lt: d < 0, ast.LtE: d <= 0, ast.Gt: d > 0, ast.GtE: d >= 0,
                         ast.Eq: d == 0, ast.NotEq: d != 0}[type(node.ops[0])]
                return _Const.rational(Fraction(int(truth)), seg(node))
            return _COMPARE[type(node.ops[0])](sx(a), sx(b))
        if isinstance(node, ast.Call):
            if not isinstance(node.func, ast.Name) or node.func.id not in FUNCTIONS:
                name = getattr(node.func, "id", "?")
                fail(f"functions among: {', '.join(sorted(FUNCTIONS))} (not {name!r})")
            if node.keywords:
                fail("functions without keyword arguments")
            name = node.func.id
            arity = _ARITY.get(name, 1)
            if len(node.args) != arity:
                fail(f"{name}() with {arity} argument(s)")
            args = [build(a, depth + 1) for a in node.args]
            return call(name, args, seg(node))
        fail(f"arithmetic on names and numbers (not {type(node).__name__})")

    def sub(a, b):
        if a.frac is not None and b.frac is not None:
            return _Const.rational(a.frac - b.frac, f"({a.text})-({b.text})")
        ea, eb = a.ev, b.ev
        return _Const(None, lambda: ea() - eb(), f"({a.text})-({b.text})")

    def binop(node, a, b):
        op = node.op
        if not isinstance(op, (ast.Add, ast.Sub, ast.Mult, ast.Div, ast.Pow)):
            fail(f"only + - * / ** ^ (not {type(op).__name__})")
        where = seg(node)
        if isinstance(a, _Const) and isinstance(b, _Const):
            return const_binop(op, a, b, where)
        if isinstance(op, ast.Div):
            if isinstance(b, _Const):
                check_const(_sign_of(b, field, text) != 0, f"division by zero in {where}")
            else:
                need(ca.fabs(b), True, f"divisor of {where} nonzero")
        if isinstance(op, ast.Pow):
            pow_domain(a, b, where)
        A, B = sx(a), sx(b)
        if isinstance(op, ast.Add):
            return A + B
        if isinstance(op, ast.Sub):
            return A - B
        if isinstance(op, ast.Mult):
            return A * B
        if isinstance(op, ast.Div):
            return A / B
        return A**B

    def pow_domain(a, b, where):
        if isinstance(b, _Const):
            if b.frac is not None and b.frac.denominator == 1:
                if b.frac < 0:
                    if isinstance(a, _Const):
                        check_const(_sign_of(a, field, text) != 0,
                                    f"0 to a negative power: {where}")
                    else:
                        need(ca.fabs(a), True, f"base of {where} nonzero")
                return
            positive = _sign_of(b, field, text) > 0
            if isinstance(a, _Const):
                s = _sign_of(a, field, text)
                check_const(s > 0 or (s == 0 and positive), f"base of {where}")
            else:
                need(a, not positive, f"base of {where} {'>=' if positive else '>'} 0")
            return
        if isinstance(a, _Const):
            check_const(_sign_of(a, field, text) > 0, f"base of {where} > 0")
        else:
            need(a, True, f"base of {where} > 0")

    def const_binop(op, a, b, where):
        fa, fb = a.frac, b.frac
        ea, eb = a.ev, b.ev
        if fa is not None and fb is not None and not isinstance(op, ast.Pow) and (
                _bits(fa) + _bits(fb) > _MAX_RATIONAL_BITS):
            # exact rational arithmetic on such numbers costs more than any budget allows
            # (gcds of numbers with millions of digits): kept as a 256-bit interval instead
            fa = fb = None
        if isinstance(op, ast.Add):
            if fa is not None and fb is not None:
                return _Const.rational(fa + fb, where)
            return _Const(None, lambda: ea() + eb(), where)
        if isinstance(op, ast.Sub):
            return sub(a, b) if fa is not None else _Const(None, lambda: ea() - eb(), where)
        if isinstance(op, ast.Mult):
            if fa is not None and fb is not None:
                return _Const.rational(fa * fb, where)
            return _Const(None, lambda: ea() * eb(), where)
        if isinstance(op, ast.Div):
            check_const(_sign_of(b, field, text) != 0, f"division by zero in {where}")
            if fa is not None and fb is not None:
                return _Const.rational(fa / fb, where)
            return _Const(None, lambda: ea() / eb(), where)
        # power
        if fb is not None and fb.denominator == 1:
            n = int(fb)
            if fa is not None:
                q = _rational_power(fa, n)
                if q is not None:
                    return _Const.rational(q, where)
            check_const(n >= 0 or _sign_of(a, field, text) != 0, f"0 to a negative power: {where}")
            if abs(n) <= _MAX_POW:
                return _Const(None, lambda: ea() ** n, where)
        s = _sign_of(a, field, text)
        check_const(s > 0 or (s == 0 and _sign_of(b, field, text) > 0), f"base of {where}")
        if s == 0:
            return _Const.rational(Fraction(0), where)
        _not_huge(_Const(None, lambda: eb() * iv.log(ea()), where), 1e4, where)
        return _Const(None, lambda: iv.exp(eb() * iv.log(ea())), where)

    def _not_huge(c, bound, where):
        """exp of an argument beyond ~1e4 leaves the double range (and would make mpmath
        compute a number with billions of digits): refuse it before evaluating."""
        v = c.interval(64)
        if not (bool(v.b < bound) and bool(v.a > -bound)):
            fail(f"constants within the double range ({where})")

    def call(name, args, where):
        consts = all(isinstance(a, _Const) for a in args)
        if consts:
            return const_call(name, args, where)
        a = args[0]
        A = sx(a)
        if name == "sqrt":
            need(A, False, f"argument of {where} >= 0")
        elif name == "log":
            need(A, True, f"argument of {where} > 0")
        elif name in ("asin", "acos"):
            need(1 - A, False, f"argument of {where} <= 1")
            need(A + 1, False, f"argument of {where} >= -1")
        elif name == "tan":
            need(ca.fabs(ca.cos(A)), True, f"{where} away from its poles")
        elif name == "atan2":
            need(ca.fabs(A) + ca.fabs(sx(args[1])), True, f"{where} not at (0, 0)")
        return FUNCTIONS[name](*[sx(v) for v in args])

    def const_call(name, args, where):
        evs = [a.ev for a in args]
        e0 = evs[0]
        s0 = None if name in ("sin", "cos", "atan", "arctan", "tanh", "exp", "sinh", "cosh",
                              "abs", "min", "max", "tan", "atan2", "if_else") else \
            _sign_of(args[0], field, text)
        if name == "sqrt":
            check_const(s0 >= 0, where)
            f0 = args[0].frac
            if f0 is not None:
                rn, rd = math.isqrt(f0.numerator), math.isqrt(f0.denominator)
                if rn * rn == f0.numerator and rd * rd == f0.denominator:
                    return _Const.rational(Fraction(rn, rd), where)
            return _Const(None, lambda: iv.sqrt(e0()), where)
        if name == "log":
            check_const(s0 > 0, where)
            if args[0].frac == 1:
                return _Const.rational(Fraction(0), where)
            return _Const(None, lambda: iv.log(e0()), where)
        if name in ("asin", "acos"):
            check_const(_sign_of(sub(_one(), args[0]), field, text) >= 0
                        and _sign_of(_plus_one(args[0]), field, text) >= 0, where)
            from .exact import iv_asin

            if name == "asin":
                return _Const(None, lambda: iv_asin(e0()), where)
            return _Const(None, lambda: iv.pi / 2 - iv_asin(e0()), where)
        if name == "sign":
            return _Const.rational(Fraction(s0), where)
        if name == "abs":
            if args[0].frac is not None:
                return _Const.rational(abs(args[0].frac), where)
            s = _sign_of(args[0], field, text)
            return _Const(None, (lambda: e0()) if s >= 0 else (lambda: -e0()), where)
        if name in ("min", "max"):
            if args[0].text == args[1].text:
                # the same expression is the same real: a tie that no interval can decide
                return args[0]
            d = _sign_of(sub(args[0], args[1]), field, text)
            first = (d <= 0) if name == "min" else (d >= 0)
            return args[0] if first else args[1]
        if name == "if_else":
            return args[1] if _sign_of(args[0], field, text) != 0 else args[2]
        if name == "tan":
            from .exact import iv_tan

            c = iv_tan(e0())
            if c is None:
                fail(f"constants inside the domain ({where} at a pole, or undecided)")
            return _Const(None, lambda: iv_tan(e0()), where)
        if name == "atan2":
            from .exact import iv_atan2

            if iv_atan2(e0(), evs[1]()) is None:
                fail(f"constants inside the domain ({where} undecided or at (0, 0))")
            e1 = evs[1]
            return _Const(None, lambda: iv_atan2(e0(), e1()), where)
        if args[0].frac == 0 and name in ("sin", "atan", "arctan", "tanh", "sinh"):
            return _Const.rational(Fraction(0), where)
        from . import exact

        fn = exact.IV_FUNCTIONS[name]
        if name in ("exp", "sinh", "cosh"):
            _not_huge(args[0], 1e4, where)
        return _Const(None, lambda: fn(e0()), where)

    result = build(tree)
    return sx(result)
