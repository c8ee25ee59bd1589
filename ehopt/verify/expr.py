"""A small, safe parser from expression strings (in claim files) to CasADi SX.

Grammar: numbers, names, ``+ - * / ** ^`` (``^`` is a power, as in most papers), unary minus,
parentheses and the functions in :data:`FUNCTIONS`. Nothing else of Python is accepted (no
attributes, subscripts, comparisons, keywords), so a claim file cannot run code.
"""

from __future__ import annotations

import ast
import math

import casadi as ca

from ..errors import InputError

__all__ = ["parse_expression", "FUNCTIONS", "CONSTANTS"]

FUNCTIONS = {
    "sqrt": ca.sqrt,
    "exp": ca.exp,
    "log": ca.log,
    "sin": ca.sin,
    "cos": ca.cos,
    "tan": ca.tan,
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
}
"""Functions usable in expressions, with their number of arguments checked at parse time."""

_ARITY = {"min": 2, "max": 2, "atan2": 2}
CONSTANTS = {"pi": math.pi, "e": math.e}
_MAX_LENGTH = 20000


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
        On a syntax error, an unknown name or function, or any construct outside the grammar.
    """
    if not isinstance(text, str):
        raise InputError(field, text, "an expression string")
    if len(text) > _MAX_LENGTH:
        raise InputError(field, text, f"an expression of at most {_MAX_LENGTH} characters")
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

    def build(node, depth=0):
        if depth > 200:
            raise InputError(field, text, "an expression nested at most 200 levels deep")
        if isinstance(node, ast.Expression):
            return build(node.body, depth + 1)
        if (
            isinstance(node, ast.Constant)
            and isinstance(node.value, (int, float))
            and not isinstance(node.value, bool)
        ):
            value = float(node.value)
            if not math.isfinite(value):
                raise InputError(field, text, "finite numbers")
            return ca.SX(value)
        if isinstance(node, ast.Name):
            if node.id in names:
                return ca.SX(names[node.id])
            if node.id in CONSTANTS:
                return ca.SX(CONSTANTS[node.id])
            raise InputError(field, text, f"names among: {valid} (unknown name {node.id!r})")
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
            inner = build(node.operand, depth + 1)
            return -inner if isinstance(node.op, ast.USub) else inner
        if isinstance(node, ast.BinOp):
            a, b = build(node.left, depth + 1), build(node.right, depth + 1)
            op = node.op
            if isinstance(op, ast.Add):
                return a + b
            if isinstance(op, ast.Sub):
                return a - b
            if isinstance(op, ast.Mult):
                return a * b
            if isinstance(op, ast.Div):
                return a / b
            if isinstance(op, ast.Pow):
                return a**b
            raise InputError(field, text, f"only + - * / ** ^ (not {type(op).__name__})")
        if isinstance(node, ast.Call):
            if not isinstance(node.func, ast.Name) or node.func.id not in FUNCTIONS:
                name = getattr(node.func, "id", "?")
                raise InputError(
                    field, text, f"functions among: {', '.join(sorted(FUNCTIONS))} (not {name!r})"
                )
            if node.keywords:
                raise InputError(field, text, "functions without keyword arguments")
            arity = _ARITY.get(node.func.id, 1)
            if len(node.args) != arity:
                raise InputError(field, text, f"{node.func.id}() with {arity} argument(s)")
            return FUNCTIONS[node.func.id](*[build(a, depth + 1) for a in node.args])
        raise InputError(
            field, text, f"arithmetic on names and numbers (not {type(node).__name__})"
        )

    return build(tree)
