"""Lyapunov claims as data: parsing a claim file and building the problem to check.

A claim file (``proofs/*.toml``) holds one ``[claim]`` table and the boxes::

    [claim]
    description = "step 1 of the backstepping: ultimate bound of eq. (22)-(25)"
    system = "step1"             # linear | expression | step1 | step2 | combined
    controller = "rbfsmeso"      # controller systems: whose gains and adaptive laws
    lyapunov = "0.5*s1^2"        # V, an expression of the states (and gains, parameters)
    condition = "bound"          # bound: V' <= -rate V + offset on the whole box
    rate = "2*mu"                #   (expressions of gains and parameters)
    offset = "2*eta1/(pi*K1)"
    # condition = "decrease"     # decrease: V' < 0 on the box minus {neighbourhood <= level}
    # level = 1e-9
    # neighbourhood = "0.5*s1^2" # default: V
    # eliminate = ["wf_tilde_0"] # states V' must not depend on (checked), dropped from the box
    [states]
    s1 = [-0.05, 0.05]
    [inputs]                     # bounded uncertain inputs, for all values in their boxes
    d1_tilde = [-0.2, 0.2]
    e3 = [-40.0, 40.0]
    [gains]                      # overrides of the controller's defaults
    [plant]                      # overrides of the nominal plant parameters
    [rbf]                        # overrides of the RBF layout (controller systems)
    [budget]                     # max_boxes, max_seconds of the sound check

``V'`` is computed symbolically, ``grad(V) . f(x, w)``, on the system of
:mod:`ehopt.verify.systems`. The claim's hash is the SHA-256 of its parsed content in canonical
JSON, so comments and formatting do not change it.
"""

from __future__ import annotations

import fnmatch
import hashlib
import json
import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import casadi as ca
import numpy as np

from ..errors import InputError
from ..records import read_toml
from .expr import collecting, parse_expression
from .sound import SoundForm
from .systems import SYSTEMS, System, build_system

__all__ = ["Claim", "Problem", "load_claim", "CONDITIONS"]

CONDITIONS = ("decrease", "bound")
_CLAIM_KEYS = {
    "name",
    "description",
    "system",
    "controller",
    "lyapunov",
    "condition",
    "level",
    "neighbourhood",
    "rate",
    "offset",
    "eliminate",
    "matrix",
    "input_matrix",
    "expect",
}
_TABLES = {"claim", "states", "inputs", "gains", "plant", "rbf", "budget", "dynamics", "constants"}


def _interval(name: str, value) -> tuple[float, float]:
    ok = (
        isinstance(value, list)
        and len(value) == 2
        and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
    )
    if not ok or not all(math.isfinite(v) for v in value) or value[0] > value[1]:
        raise InputError(name, value, "an interval [lo, hi] of finite numbers with lo <= hi")
    return float(value[0]), float(value[1])


@dataclass(frozen=True)
class Claim:
    """A parsed claim file. See the module docstring for the format."""

    name: str
    path: Path | None
    data: dict
    states: dict
    inputs: dict

    @property
    def table(self) -> dict:
        return self.data["claim"]

    @property
    def description(self) -> str:
        return str(self.table.get("description", ""))

    @property
    def condition(self) -> str:
        return self.table.get("condition", "decrease")

    @property
    def expect(self) -> str | None:
        """What the claim's author expects (``certified``/``refuted``), for suites and reports."""
        return self.table.get("expect")

    @property
    def hash(self) -> str:
        canonical = json.dumps(self.data, sort_keys=True, separators=(",", ":"), default=str)
        return "sha256:" + hashlib.sha256(canonical.encode()).hexdigest()

    @property
    def budget(self) -> dict:
        b = self.data.get("budget", {})
        return {
            "max_boxes": int(b.get("max_boxes", 2_000_000)),
            "max_seconds": float(b.get("max_seconds", 120.0)),
        }

    def build(self) -> Problem:
        """Build the system, V, V' and the condition (may raise InputError)."""
        return Problem.from_claim(self)


def load_claim(path: str | Path) -> Claim:
    """Read and validate a claim file (one-line :class:`InputError` on any problem)."""
    path = Path(path)
    data = read_toml(path)
    return claim_from_dict(data, path=path)


def claim_from_dict(data: dict, *, path: Path | None = None, name: str | None = None) -> Claim:
    """Validate the tables of a claim (as read from TOML)."""
    where = str(path) if path else "claim"
    for key in data:
        if key not in _TABLES:
            raise InputError(
                f"{where}: [{key}]", data[key], f"only the tables {', '.join(sorted(_TABLES))}"
            )
        if not isinstance(data[key], dict):
            raise InputError(f"{where}: {key}", data[key], "a table")
    if "claim" not in data:
        raise InputError(where, "no [claim] table", "a [claim] table")
    table = data["claim"]
    for key in table:
        if key not in _CLAIM_KEYS:
            raise InputError(
                f"claim.{key}",
                table[key],
                f"no such key; valid keys: {', '.join(sorted(_CLAIM_KEYS))}",
            )
    system = table.get("system")
    if system not in SYSTEMS:
        raise InputError("claim.system", system, f"one of {', '.join(SYSTEMS)}")
    cond = table.get("condition", "decrease")
    if cond not in CONDITIONS:
        raise InputError("claim.condition", cond, f"one of {', '.join(CONDITIONS)}")
    if "lyapunov" not in table:
        raise InputError("claim.lyapunov", None, "an expression for V")
    level = table.get("level", 0.0)
    if (
        isinstance(level, bool)
        or not isinstance(level, (int, float))
        or not math.isfinite(level)
        or level < 0
    ):
        raise InputError("claim.level", level, "a finite number >= 0")
    expect = table.get("expect")
    if expect is not None and expect not in ("certified", "refuted", "undecided"):
        raise InputError("claim.expect", expect, "certified, refuted or undecided")
    states = {k: _interval(f"states.{k}", v) for k, v in data.get("states", {}).items()}
    inputs = {k: _interval(f"inputs.{k}", v) for k, v in data.get("inputs", {}).items()}
    for key in ("max_boxes", "max_seconds"):
        v = data.get("budget", {}).get(key)
        if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float)) or v <= 0):
            raise InputError(f"budget.{key}", v, "a number > 0")
    nm = name or table.get("name") or (path.stem if path else "claim")
    return Claim(name=str(nm), path=path, data=data, states=states, inputs=inputs)


@dataclass(frozen=True)
class Problem:
    """A claim ready to check: variables z = (states, inputs) with their box, and Functions.

    ``check(z) -> [condition, neighbourhood]``: the claim holds at z iff the neighbourhood value
    is <= level, or the condition is < 0 (``strict``) / <= 0.
    """

    claim: Claim
    system: System
    names: tuple[str, ...]
    n_states: int
    lo: np.ndarray
    hi: np.ndarray
    V: ca.SX
    Vdot: ca.SX
    condition: ca.SX
    neighbourhood: ca.SX
    level: float
    strict: bool
    z: ca.SX
    check: ca.Function
    rhs: ca.Function
    lyapunov: ca.Function
    eliminated: dict = field(default_factory=dict)
    statement: str = ""
    bound_rate: float | None = None
    bound_offset: float | None = None
    sound: SoundForm | None = None

    @classmethod
    def from_claim(cls, claim: Claim) -> Problem:
        t = claim.table
        spec = {
            "kind": t["system"],
            "states": list(claim.states),
            "inputs": list(claim.inputs),
            "matrix": t.get("matrix"),
            "input_matrix": t.get("input_matrix"),
            "dynamics": claim.data.get("dynamics"),
            "controller": t.get("controller", "rbfsmeso"),
            "gains": claim.data.get("gains", {}),
            "plant": claim.data.get("plant", {}),
            "constants": claim.data.get("constants", {}),
        }
        if "rbf" in claim.data:
            spec["rbf"] = claim.data["rbf"]
        for k in [k for k, v in spec.items() if v is None]:
            del spec[k]
        # Parse inside a collector: constants that are not doubles become symbols, and the
        # domain of every expression as written is recorded (see expr.py and sound.py).
        strict = t.get("condition", "decrease") != "bound"
        with collecting() as col:
            system = build_system(spec)
            names = system.names
            V_raw = parse_expression(t["lyapunov"], names, field="claim.lyapunov")
            if not strict:
                rate_raw = parse_expression(str(t.get("rate", 0.0)), names, field="claim.rate")
                offset_raw = parse_expression(str(t.get("offset", 0.0)), names,
                                              field="claim.offset")
                text = None
                neigh_raw = ca.SX(1.0)  # > level everywhere: no region is excluded
            else:
                text = t.get("neighbourhood", t["lyapunov"])
                neigh_raw = parse_expression(text, names, field="claim.neighbourhood")
                rate_raw = offset_raw = ca.SX(0.0)
        sound = SoundForm.build(system, col, V_raw, neigh_raw, rate_raw, offset_raw, strict)
        system = replace(system, f=col.nearest(system.f))  # the float system: nearest doubles
        V = col.nearest(V_raw)
        Vdot = ca.mtimes(ca.jacobian(V, system.x), system.f)
        if not strict:
            rate, offset = col.nearest(rate_raw), col.nearest(offset_raw)
            for what, e in (("claim.rate", rate), ("claim.offset", offset)):
                if ca.depends_on(e, ca.vertcat(system.x, system.w)):
                    raise InputError(
                        what,
                        t.get(what.split(".")[1]),
                        "an expression of gains and parameters only",
                    )
            condition = Vdot + rate * V - offset
            bound_rate, bound_offset = float(ca.evalf(rate)), float(ca.evalf(offset))
            neighbourhood = ca.SX(1.0)
            level = 0.0
            statement = (
                f"V' <= -({bound_rate:.6g}) V + {bound_offset:.6g}"
                " on the whole box"
            )
        else:
            neighbourhood = col.nearest(neigh_raw)
            level = float(t.get("level", 0.0))
            condition = Vdot
            bound_rate = bound_offset = None
            statement = f"V' < 0 on the box wherever {text} > {level:.6g}"

        eliminated = {}
        keep = list(system.states)
        patterns = t.get("eliminate", [])
        if isinstance(patterns, str):
            patterns = [patterns]
        targets = [s for s in system.states if any(fnmatch.fnmatch(s, p) for p in patterns)]
        if patterns and not targets:
            raise InputError(
                "claim.eliminate",
                patterns,
                f"patterns matching states among {', '.join(system.states)}",
            )
        if targets:
            from .eliminate import eliminate

            condition, eliminated = eliminate(system, sound, condition, neighbourhood, targets,
                                              claim)
            keep = [s for s in system.states if s not in targets]
        for s in keep:
            if s not in claim.states:
                raise InputError(
                    f"states.{s}", None, f"a box [lo, hi] for every state: {', '.join(keep)}"
                )
        extra = set(claim.states) - set(keep) - set(targets)
        if extra:
            raise InputError(
                f"states.{sorted(extra)[0]}",
                claim.states[sorted(extra)[0]],
                f"states among {', '.join(system.states)}",
            )
        for s in system.inputs:
            if s not in claim.inputs:
                raise InputError(
                    f"inputs.{s}",
                    None,
                    f"a box [lo, hi] for every input: "
                    f"{', '.join(system.inputs)} (use [0, 0] to fix one)",
                )
        extra = set(claim.inputs) - set(system.inputs)
        if extra:
            raise InputError(
                f"inputs.{sorted(extra)[0]}",
                claim.inputs[sorted(extra)[0]],
                f"inputs among {', '.join(system.inputs) or 'none'}",
            )
        xs = {s: system.x[i] for i, s in enumerate(system.states)}
        ws = {s: system.w[i] for i, s in enumerate(system.inputs)}
        zs = [xs[s] for s in keep] + [ws[s] for s in system.inputs]
        z = ca.vertcat(*zs)
        names_z = tuple(keep) + tuple(system.inputs)
        zero = ca.vertcat(*[xs[s] for s in targets]) if targets else None
        values = [0.0] * len(targets)
        if targets:  # eliminated states are gone from the condition: set them to 0 elsewhere
            neighbourhood = ca.substitute(neighbourhood, zero, ca.DM.zeros(zero.numel()))
            if eliminated.get("failed"):  # they matter: fix them at the counterexample's values
                vals = eliminated["counterexample_values"]
                values = [vals[s] for s in targets]
                condition = ca.substitute(condition, zero, ca.DM(values))
        sound.reduce(z, zero, values, eliminated.get("sound_condition"))
        lo = np.array(
            [claim.states[s][0] for s in keep] + [claim.inputs[s][0] for s in system.inputs]
        )
        hi = np.array(
            [claim.states[s][1] for s in keep] + [claim.inputs[s][1] for s in system.inputs]
        )
        check = ca.Function("check", [z], [condition, neighbourhood])
        if check.has_free():
            raise InputError(
                "claim",
                claim.name,
                "expressions over states, inputs, gains and "
                f"parameters only (free: {check.free_sx()})",
            )
        rhs = ca.Function("rhs", [system.x, system.w], [system.f])
        lyap = ca.Function("V", [system.x, system.w], [V, Vdot])
        return cls(
            claim=claim,
            system=system,
            names=names_z,
            n_states=len(keep),
            lo=lo,
            hi=hi,
            V=V,
            Vdot=Vdot,
            condition=condition,
            neighbourhood=neighbourhood,
            level=level,
            strict=strict,
            z=z,
            check=check,
            rhs=rhs,
            lyapunov=lyap,
            eliminated={k: v for k, v in eliminated.items() if k != "sound_condition"},
            statement=statement,
            sound=sound,
            bound_rate=bound_rate,
            bound_offset=bound_offset,
        )

    def violates(self, cond: np.ndarray, neigh: np.ndarray) -> np.ndarray:
        """Which points (floating-point values) are candidate violations of the claim: V' >= 0
        outside the neighbourhood (for a bound claim too: a float 0 may be positive exactly).
        Only :meth:`confirm` turns a candidate into a refutation."""
        outside = neigh > self.level
        return outside & (cond >= 0)

    def confirm(self, z: np.ndarray):
        """Whether the point z violates the claim in exact arithmetic (see exact.confirm)."""
        from .exact import confirm

        x, w = self.split_point(np.asarray(z, dtype=float))
        return confirm(self.sound, x, w, strict=self.strict, level=self.level)

    def split_point(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Full state (eliminated states at 0) and inputs of a point z."""
        x = np.zeros(len(self.system.states))
        for i, s in enumerate(self.names[: self.n_states]):
            x[self.system.states.index(s)] = z[i]
        for s, v in self.eliminated.get("counterexample_values", {}).items():
            x[self.system.states.index(s)] = v
        w = np.asarray(z[self.n_states :], dtype=float)
        return x, w
