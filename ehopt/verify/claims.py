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
from .dini import dini
from .expr import collecting, parse_expression
from .schema import located, validate
from .sound import SoundForm
from .systems import System, build_system

__all__ = ["Claim", "Problem", "load_claim", "CONDITIONS"]

CONDITIONS = ("decrease", "bound")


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
        b = self.data.get("budget", {})  # validated: a whole number and a finite number
        return {
            "max_boxes": int(b.get("max_boxes", 2_000_000)),
            "max_seconds": float(b.get("max_seconds", 120.0)),
        }

    def build(self) -> Problem:
        """Build the system, V, V' and the condition (may raise InputError, naming the file)."""
        try:
            return Problem.from_claim(self)
        except InputError as exc:
            raise located(str(self.path) if self.path else None, exc) from None


def load_claim(path: str | Path) -> Claim:
    """Read and validate a claim file (one-line :class:`InputError` on any problem)."""
    path = Path(path)
    data = read_toml(path)
    return claim_from_dict(data, path=path)


def claim_from_dict(data: dict, *, path: Path | None = None, name: str | None = None) -> Claim:
    """Validate the tables of a claim (as read from TOML); errors name the file (if any)."""
    try:
        states, inputs = validate(data)
    except InputError as exc:
        raise located(str(path) if path else None, exc) from None
    table = data["claim"]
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
    region: float | None = None
    region_fn: ca.Function | None = None
    bound_enclosure: tuple | None = None  # (rate's lower, offset's upper bound), exact values

    def with_region(self, region: float | None) -> Problem:
        """The same problem on the domain ``{V <= region}`` (intersected with the box)."""
        import dataclasses

        base = self.statement.split(" and V <= ")[0]
        if region is None:
            return dataclasses.replace(self, region=None, region_fn=None, statement=base)
        fn = self.region_fn or ca.Function("region", [self.z], [self.V])
        return dataclasses.replace(self, region=float(region), region_fn=fn,
                                   statement=f"{base} and V <= {float(region)!r}")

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
                rate_raw = _number_or_expression(t.get("rate", 0.0), names, "claim.rate")
                offset_raw = _number_or_expression(t.get("offset", 0.0), names, "claim.offset")
                text = None
                neigh_raw = ca.SX(1.0)  # > level everywhere: no region is excluded
            else:
                text = t.get("neighbourhood", t["lyapunov"])
                neigh_raw = parse_expression(text, names, field="claim.neighbourhood")
                rate_raw = offset_raw = ca.SX(0.0)
        sound = SoundForm.build(system, col, V_raw, neigh_raw, rate_raw, offset_raw, strict)
        system = replace(system, f=col.nearest(system.f))  # the float system: nearest doubles
        V = col.nearest(V_raw)
        if sound.kappas:  # abs/min/max in V: its upper Dini derivative (see dini.py)
            Vdot = dini(V, [system.x, system.w], system.x, system.f, interval=False)[0]
        else:
            Vdot = ca.mtimes(ca.jacobian(V, system.x), system.f)
        if not strict:
            rate, offset = col.nearest(rate_raw), col.nearest(offset_raw)
            for what, e, raw in (("claim.rate", rate, rate_raw),
                                 ("claim.offset", offset, offset_raw)):
                # the exact form too: "1 + 1e-400*x" is 1 once 1e-400 is its nearest double
                xw = ca.vertcat(system.x, system.w)
                if ca.depends_on(e, xw) or ca.depends_on(raw, xw):
                    raise InputError(
                        what,
                        t.get(what.split(".")[1]),
                        "an expression of gains and parameters only",
                    )
            condition = Vdot + rate * V - offset
            bound_rate, bound_offset = float(ca.evalf(rate)), float(ca.evalf(offset))
            bound_enclosure = _constant_enclosure(col, rate_raw, offset_raw)
            neighbourhood = ca.SX(1.0)
            level = 0.0
            # the statement is what a reader takes away: numbers in it are the doubles checked
            # (shortest repr, never rounded to fewer digits, which could claim more than proven)
            rate_text, offset_text = str(t.get("rate", 0.0)), str(t.get("offset", 0.0))
            statement = f"V' <= -({rate_text}) V + ({offset_text}) on the whole box"
            if (rate_text, offset_text) != (repr(bound_rate), repr(bound_offset)):
                statement += f" (rate ~ {bound_rate!r}, offset ~ {bound_offset!r})"
        else:
            neighbourhood = col.nearest(neigh_raw)
            level = float(t.get("level", 0.0))
            condition = Vdot
            bound_rate = bound_offset = bound_enclosure = None
            statement = f"V' < 0 on the box wherever {text} > {level!r}"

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
        if targets and sound.kappas:
            raise InputError("claim.eliminate", patterns, "no eliminated states with abs, min or "
                             "max in V (the elimination proof does not expand its Dini "
                             "derivative)")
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
        _check_built(t, system, V, neighbourhood, bound_rate, bound_offset,
                     exact=(V_raw, neigh_raw))
        region = float(t["region"]) if "region" in t else None
        region_fn = ca.Function("region", [z], [V]) if region is not None else None
        if region is not None:
            statement += f" and V <= {region!r}"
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
            bound_enclosure=bound_enclosure,
            region=region,
            region_fn=region_fn,
        )

    def violates(self, cond: np.ndarray, neigh: np.ndarray, Z: np.ndarray | None = None
                 ) -> np.ndarray:
        """Which points (floating-point values) are candidate violations of the claim: V' >= 0
        outside the neighbourhood (for a bound claim too: a float 0 may be positive exactly).
        Only :meth:`confirm` turns a candidate into a refutation.

        ``Z`` (the points, one per column) is needed when the claim has a region: a point
        outside ``{V <= region}`` (in floating point) is no candidate.
        """
        out = (neigh > self.level) & (cond >= 0)
        if self.region is not None and out.any():
            if Z is None:
                raise ValueError("a claim with a region needs the points")
            idx = np.flatnonzero(out)  # V only where it matters: usually at no point at all
            out[idx] = self.in_region(np.asarray(Z)[:, idx])
        return out

    def in_region(self, Z: np.ndarray) -> np.ndarray:
        """Which points (columns of Z) lie in ``{V <= region}`` in floating point."""
        Z = np.asarray(Z, dtype=float).reshape(len(self.names), -1)
        if self.region is None:
            return np.ones(Z.shape[1], dtype=bool)
        maps = _REGION_MAPS.setdefault(id(self.region_fn), (self.region_fn, {}))
        if maps[0] is not self.region_fn:  # (an id reused by another Function)
            maps = _REGION_MAPS[id(self.region_fn)] = (self.region_fn, {})
        if len(_REGION_MAPS) > 8:
            _REGION_MAPS.pop(next(iter(_REGION_MAPS)))
        fn = maps[1].get(Z.shape[1])
        if fn is None:  # mapped once per size, not traced again at every call
            fn = maps[1][Z.shape[1]] = self.region_fn.map(Z.shape[1])
        v = np.asarray(fn(Z), dtype=float).ravel()
        return v <= self.region

    def confirm(self, z: np.ndarray):
        """Whether the point z violates the claim in exact arithmetic (see exact.confirm); with
        a region, z must also be proven to lie in it."""
        from .exact import Confirmation, confirm

        z = np.asarray(z, dtype=float)
        if not (np.all(z >= self.lo) and np.all(z <= self.hi)):  # (NaN fails too)
            return Confirmation(False, "condition", "not a counterexample: outside the box")
        x, w = self.split_point(z)
        c = confirm(self.sound, x, w, strict=self.strict, level=self.level)
        if c.confirmed and self.region is not None and not self.region_upper(z) <= self.region:
            return Confirmation(False, c.kind, "not confirmed in exact arithmetic (V is not "
                                f"proven <= {self.region!r} there)", c.condition,
                                c.neighbourhood)
        return c

    def region_sound_function(self) -> ca.Function:
        """(z, p) -> V in the claim's exact form (constants as symbols), for the interval
        evaluator (no eliminated states: a region and eliminate are exclusive)."""
        return ca.Function("sound_region", [self.sound.z, self.sound.p], [self.sound.V])

    def region_upper(self, z: np.ndarray) -> float:
        """An upper bound of the exact V at the point z (inf where it is not known)."""
        from .constants import directed_float
        from .exact import ExactFunction
        from .expr import EXACT_PREC

        sound = self.sound
        key = id(sound)
        if _EXACT_V.get(key, (None,))[0] is not sound:
            _EXACT_V.clear()  # one problem at a time is enough (maximize-region, refutations)
            f = ca.Function("exact_V", [sound.x, sound.w, sound.p], [sound.V])
            _EXACT_V[key] = (sound, ExactFunction(f))
        x, w = self.split_point(np.asarray(z, dtype=float))
        consts = [c.interval(EXACT_PREC) for c in sound.constants]
        v = _EXACT_V[key][1](list(x), list(w), consts)[0][0]
        return float("inf") if v is None else directed_float(v._mpi_[1], True)

    def split_point(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Full state (eliminated states at 0) and inputs of a point z."""
        x = np.zeros(len(self.system.states))
        for i, s in enumerate(self.names[: self.n_states]):
            x[self.system.states.index(s)] = z[i]
        for s, v in self.eliminated.get("counterexample_values", {}).items():
            x[self.system.states.index(s)] = v
        w = np.asarray(z[self.n_states :], dtype=float)
        return x, w


_EXACT_V: dict = {}
_REGION_MAPS: dict = {}


def _number_or_expression(value, names: dict, field: str) -> ca.SX:
    """A bound's rate or offset: a number in the table means the double TOML read (as every
    number of a claim's tables does, issue 14 point 4); a string is an expression, whose literals
    are exact decimals. The double is bound to a name, which the parser takes exactly."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        if not math.isfinite(float(value)) or abs(value) >= 2**1024:
            raise InputError(field, value, "a finite number or an expression")
        return parse_expression("_number", {**names, "_number": float(value)}, field=field)
    return parse_expression(value, names, field=field)


def _constant_enclosure(col, rate: ca.SX, offset: ca.SX) -> tuple | None:
    """(lower bound of the rate, upper bound of the offset) in exact arithmetic: their nearest
    doubles may lie on the wrong side (an offset of 1e-400 is the double 0, which made the
    ultimate bound of V 0), so bounds drawn from a certificate use these (rule 17)."""
    from .interval import IntervalFunction

    p = col.symbols
    fn = ca.Function("rate_offset", [p], [rate, offset])
    if fn.has_free():  # (depends on a state: refused after this)
        return None
    lo = np.array([c.lo for c in col.constants], dtype=float)
    hi = np.array([c.hi for c in col.constants], dtype=float)
    (r_lo, _), (_, o_hi) = IntervalFunction(fn)([lo], [hi])
    return float(r_lo[0, 0]), float(o_hi[0, 0])


def _check_built(t: dict, system: System, V, neighbourhood, rate, offset,
                 exact=(None, None)) -> None:
    """What needs the built expressions (docs/verification.md, "Input rules").

    V' = grad_x(V) f is the time derivative only if V depends on the states alone (an input's
    rate is unknown), and a V of no state is no Lyapunov function; the branch-and-bound collapses
    inputs and excludes boxes by the neighbourhood, both sound only for a neighbourhood of the
    states alone; a bound's rate and offset must be finite numbers.
    """
    _states_only("claim.lyapunov", t["lyapunov"], V, system, exact[0])
    if t.get("condition", "decrease") == "decrease":
        _states_only("claim.neighbourhood", t.get("neighbourhood", t["lyapunov"]), neighbourhood,
                     system, exact[1])
    else:
        for key, value in (("rate", rate), ("offset", offset)):
            if not math.isfinite(value):
                raise InputError(f"claim.{key}", t.get(key), f"a finite value (it is {value})")


def _states_only(field: str, text: str, expr: ca.SX, system: System, exact=None) -> None:
    """Refuse an expression that depends on an input, or on no state. ``exact`` is the same
    expression as parsed (constants as symbols): ``x^2 + 1e-400*d`` depends on d, though its
    float form x^2 + 0*d does not (rule 17)."""
    forms = [expr] if exact is None else [expr, exact]
    used = [system.inputs[i] for i in range(system.w.numel())
            if any(ca.depends_on(e, system.w[i]) for e in forms)]
    if used:
        raise InputError(field, text, f"an expression of the states only (it depends on the "
                         f"input{'s' if len(used) > 1 else ''} {', '.join(used)})")
    if not any(ca.depends_on(expr, system.x[i]) for i in range(system.x.numel())):
        raise InputError(field, text, f"an expression of the states ({', '.join(system.states)})"
                         "; it depends on none")
