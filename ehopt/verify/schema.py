"""Validation of a claim's tables, before anything is built (docs/verification.md, "Bad input").

Every check raises a one-line :class:`~ehopt.errors.InputError` naming the field, the value and
what was expected; :func:`located` prefixes the claim's file. Nothing here builds a system: what
needs the built expressions (V depending on the states, the neighbourhood on nothing else, finite
rates) is checked in :meth:`ehopt.verify.claims.Problem.from_claim`.
"""

from __future__ import annotations

import keyword
import math

from ..errors import InputError
from .expr import CONSTANTS, FUNCTIONS

__all__ = ["validate", "located", "finite_number", "CLAIM_KEYS", "TABLES", "BUDGET_KEYS"]

CLAIM_KEYS = {
    "name", "description", "system", "controller", "lyapunov", "condition", "level",
    "neighbourhood", "region", "rate", "offset", "eliminate", "matrix", "input_matrix", "expect",
    "expect_region_inside_box",
}
TABLES = {"claim", "states", "inputs", "gains", "plant", "rbf", "budget", "dynamics", "constants"}
BUDGET_KEYS = {"max_boxes": "a whole number in [1, 1e12]", "max_seconds": "a finite number > 0 s"}
_CONTROLLER = ("step1", "step2", "combined")
# which tables and [claim] keys each kind of system uses; anything else is an error, since a
# table that is silently ignored makes the claim mean something other than what it says
_SYSTEM_TABLES = {
    "linear": {"claim", "states", "inputs", "budget"},
    "expression": {"claim", "states", "inputs", "budget", "dynamics", "constants"},
    **{k: {"claim", "states", "inputs", "budget", "gains", "plant", "rbf"} for k in _CONTROLLER},
}
_SYSTEM_KEYS = {
    "linear": {"matrix", "input_matrix"},
    "expression": set(),
    **{k: {"controller"} for k in _CONTROLLER},
}
_CONDITION_KEYS = {"decrease": {"level", "neighbourhood"}, "bound": {"rate", "offset"}}
_RESERVED = set(CONSTANTS) | set(FUNCTIONS)


def _k(key) -> str:
    """A key as it can be shown on one line (repr when it has odd characters)."""
    key = str(key)
    return key if key.isprintable() and key.strip() == key and key else repr(key)


def located(where: str | None, exc: InputError) -> InputError:
    """The same error with the claim's file in front of the field (once)."""
    if not where or str(exc.field).startswith(where):
        return exc
    return InputError(f"{where}: {exc.field}", exc.value, exc.expected)


def finite_number(field: str, value, expected: str) -> float:
    """A TOML number as a finite double (booleans, NaN, inf and huge integers refused)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(field, value, expected)
    try:
        v = float(value)
    except OverflowError:  # an integer beyond the double range
        raise InputError(field, value, f"{expected} (within the range of a double)") from None
    if not math.isfinite(v):
        raise InputError(field, value, expected)
    return v


def interval(field: str, value) -> tuple[float, float]:
    """An interval ``[lo, hi]`` of finite numbers with lo <= hi."""
    expected = "an interval [lo, hi] of finite numbers with lo <= hi"
    if not isinstance(value, list) or len(value) != 2:
        raise InputError(field, value, expected)
    lo, hi = (finite_number(field, v, expected) for v in value)
    if lo > hi:
        raise InputError(field, value, expected)
    return lo, hi


def _name(field: str, name: str) -> None:
    if not name.isidentifier() or keyword.iskeyword(name) or not name.isascii():
        raise InputError(field, name, "a name of letters, digits and _ (not a Python keyword)")
    if name in _RESERVED:
        raise InputError(field, name, "a name that is not a constant or function of expressions "
                         f"({', '.join(sorted(_RESERVED))})")


def validate(data) -> tuple[dict, dict]:
    """Check a claim's tables; return its state and input boxes.

    Raises
    ------
    InputError
        On the first problem found (without the file; see :func:`located`).
    """
    if not isinstance(data, dict):
        raise InputError("claim file", data, "TOML tables")
    for key in data:
        if key not in TABLES:
            raise InputError(f"[{_k(key)}]", data[key],
                             f"only the tables {', '.join(sorted(TABLES))}")
        if not isinstance(data[key], dict):
            raise InputError(_k(key), data[key], "a table")
    if "claim" not in data:
        raise InputError("[claim]", None, "a [claim] table")
    table = data["claim"]
    for key in table:
        if key not in CLAIM_KEYS:
            raise InputError(f"claim.{_k(key)}", table[key],
                             f"no such key; valid keys: {', '.join(sorted(CLAIM_KEYS))}")
    system = table.get("system")
    if not isinstance(system, str) or system not in _SYSTEM_TABLES:
        raise InputError("claim.system", system, f"one of {', '.join(_SYSTEM_TABLES)}")
    for key in data:
        if key not in _SYSTEM_TABLES[system]:
            raise InputError(f"[{key}]", data[key],
                             f"no [{key}] table in a claim on a '{system}' system (it uses "
                             f"{', '.join(sorted(_SYSTEM_TABLES[system]))})")
    cond = table.get("condition", "decrease")
    if not isinstance(cond, str) or cond not in _CONDITION_KEYS:
        raise InputError("claim.condition", cond, f"one of {', '.join(_CONDITION_KEYS)}")
    for key in table:
        for kind, keys in _SYSTEM_KEYS.items():
            if key in keys and kind != system and key not in _SYSTEM_KEYS[system]:
                raise InputError(f"claim.{key}", table[key],
                                 f"no {key} in a claim on a '{system}' system")
        for kind, keys in _CONDITION_KEYS.items():
            if key in keys and kind != cond:
                raise InputError(f"claim.{key}", table[key],
                                 f"no {key} for condition = '{cond}' (only for '{kind}')")
    for key in ("name", "description", "lyapunov", "neighbourhood", "controller"):
        if key in table and not isinstance(table[key], str):
            raise InputError(f"claim.{key}", table[key], "a string")
    if "name" in table and not table["name"].strip():
        raise InputError("claim.name", table["name"], "a non-empty string")
    if "name" in table and (table["name"].startswith(".") or not table["name"].isprintable()
                            or any(c in table["name"] for c in "/\\:")):
        # ehopt report writes certificates/NAME.cert.json: "../../proofs/x" would put a
        # certificate of this claim beside another claim (rule 17)
        raise InputError("claim.name", table["name"], "a file name (no /, \\ or :, not "
                         "starting with '.', printable)")
    if "lyapunov" not in table:
        raise InputError("claim.lyapunov", None, "an expression for V")
    for key in ("rate", "offset"):
        if key in table and not isinstance(table[key], str):
            finite_number(f"claim.{key}", table[key], "an expression string or a finite number")
    level = finite_number("claim.level", table.get("level", 0.0), "a finite number >= 0")
    if level < 0:
        raise InputError("claim.level", table["level"], "a finite number >= 0")
    if "region" in table:
        region = finite_number("claim.region", table["region"], "a finite number > 0 (V <= C)")
        if region <= 0:
            raise InputError("claim.region", table["region"], "a finite number > 0 (V <= C)")
        same = table.get("neighbourhood", table["lyapunov"]) == table["lyapunov"]
        if cond == "decrease" and same and region <= level:
            # {level < V <= C} is empty: the claim says nothing, and V may grow inside the
            # neighbourhood past C to the box's faces (x' = x with level 0.5 and C = 0.25 had
            # region_inside_box true; rule 17)
            raise InputError("claim.region", table["region"], f"a number above the level "
                             f"({level!r}) when the neighbourhood is V itself")
    if "expect_region_inside_box" in table:
        if "region" not in table:
            raise InputError("claim.expect_region_inside_box", table["expect_region_inside_box"],
                             "no such expectation without a region")
        if not isinstance(table["expect_region_inside_box"], bool):
            raise InputError("claim.expect_region_inside_box",
                             table["expect_region_inside_box"], "true or false")
    expect = table.get("expect")
    if expect is not None and (not isinstance(expect, str)
                               or expect not in ("certified", "refuted", "undecided")):
        raise InputError("claim.expect", expect, "certified, refuted or undecided")
    _eliminate(table)
    states = _boxes(data, "states")
    inputs = _boxes(data, "inputs")
    if not states:
        raise InputError("[states]", data.get("states"), "a box [lo, hi] for at least one state")
    for n in inputs:
        if n in states:
            raise InputError(f"inputs.{n}", data["inputs"][n],
                             f"a name not already a state (states.{n} has it)")
    for n, v in data.get("constants", {}).items():
        _name(f"constants.{_k(n)}", n)
        for other in ("states", "inputs"):
            if n in data.get(other, {}):
                what = "an input" if other == "inputs" else "a state"
                raise InputError(f"constants.{n}", v,
                                 f"a name not already {what} ({other}.{n} has it)")
        finite_number(f"constants.{n}", v, "a finite number")
    for n, v in data.get("dynamics", {}).items():
        if not isinstance(v, str):
            raise InputError(f"dynamics.{_k(n)}", v, "an expression string")
    _budget(data.get("budget", {}))
    return states, inputs


def _boxes(data: dict, table: str) -> dict:
    out = {}
    for n, v in data.get(table, {}).items():
        _name(f"{table}.{_k(n)}", n)
        out[n] = interval(f"{table}.{n}", v)
    return out


def _eliminate(table: dict) -> None:
    if "eliminate" not in table:
        return
    pats = table["eliminate"]
    pats = [pats] if isinstance(pats, str) else pats
    if not isinstance(pats, list) or not pats or not all(isinstance(p, str) and p for p in pats):
        raise InputError("claim.eliminate", table["eliminate"],
                         "a list of state names or patterns (strings, e.g. ['wf_tilde_*'])")
    if "region" in table:
        raise InputError("claim.region", table["region"], "no region with eliminate (V depends "
                         "on the eliminated states, which have no box)")


def _budget(budget: dict) -> None:
    for key, v in budget.items():
        if key not in BUDGET_KEYS:
            raise InputError(f"budget.{_k(key)}", v,
                             f"no such key; valid keys: {', '.join(sorted(BUDGET_KEYS))}")
        x = finite_number(f"budget.{key}", v, BUDGET_KEYS[key])
        if key == "max_boxes" and (x != int(x) or not 1 <= x <= 1e12):
            raise InputError(f"budget.{key}", v, BUDGET_KEYS[key])
        if x <= 0:
            raise InputError(f"budget.{key}", v, BUDGET_KEYS[key])
