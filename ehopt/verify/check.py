"""Checking a claim at one of three levels, and its JSON certificate.

``sample`` (Sobol points) and ``search`` (IPOPT multistart, after sampling) can only refute;
``sound`` (sampling first, then interval branch-and-bound) can also certify. A certificate is
issued only by ``sound`` when every box is closed; a refutation always carries a counterexample
whose violation is confirmed in exact arithmetic (:mod:`ehopt.verify.exact`), and a short
simulation started from it.
"""

from __future__ import annotations

import math
import platform
import time
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca
import numpy as np

from ..errors import InputError
from ..outputs import dumps_json
from ..records import atomic_write_text
from .budget import BudgetExhausted, deadline, remaining
from .claims import Claim, Problem, load_claim
from .sublevel import inside_box, interval_function  # noqa: F401 (interval_function: API)

__all__ = [
    "LEVELS",
    "VerificationResult",
    "verify_claim",
    "certificate_path",
    "SCHEMA",
    "EXIT_CODES",
]

LEVELS = ("sample", "search", "sound")
SCHEMA = "ehopt.certificate/1"
EXIT_CODES = {"certified": 0, "refuted": 1, "undecided": 3}
TIMING_KEYS = frozenset({"sampling_s", "search_s", "bnb_s", "boxes_per_s", "wall_s"})
"""Statistics that are timings: in the result and ``--json``, never in a certificate."""


def certificate_path(claim_path: Path) -> Path:
    """Where the certificate of a claim file is written: ``NAME.cert.json`` beside it."""
    return claim_path.with_name(claim_path.stem + ".cert.json")


@dataclass
class VerificationResult:
    """Outcome of checking one claim.

    Attributes
    ----------
    status : str
        ``certified``, ``refuted`` or ``undecided``.
    level : str
        The level run.
    message : str
        One line on how it ended.
    claim : Claim
        The claim.
    problem : Problem or None
        The built problem (None if it could not be built).
    counterexample : dict or None
        ``point`` (names to values), ``V``, ``Vdot``, ``condition``, ``neighbourhood`` and the
        ``replay`` (times and V along a short simulation from the point).
    stats : dict
        Samples, boxes processed/proven/excluded, remaining volume fraction, wall time, ...
    remaining : list
        Remaining boxes ``[[lo...], [hi...]]`` (at most 200) when undecided.
    leaves : dict
        A sample of boxes per outcome, for the report's partition plot.
    """

    status: str
    level: str
    message: str
    claim: Claim
    problem: Problem | None = None
    counterexample: dict | None = None
    stats: dict = field(default_factory=dict)
    remaining: list = field(default_factory=list)
    leaves: dict = field(default_factory=dict)

    @property
    def exit_code(self) -> int:
        return EXIT_CODES[self.status]

    def certificate(self) -> dict:
        """The JSON certificate (schema :data:`SCHEMA`)."""
        import scipy

        from .. import __version__

        p = self.problem
        return {
            "schema": SCHEMA,
            "claim": {
                "name": self.claim.name,
                # the name only: the certificate lies beside the claim, and the path a run
                # was started with (relative, absolute) must not change the file
                "file": self.claim.path.name if self.claim.path else None,
                "hash": self.claim.hash,
                "description": self.claim.description,
                "expect": self.claim.expect,
            },
            "status": self.status,
            "level": self.level,
            "message": self.message,
            "statement": p.statement if p else "",
            "condition": self.claim.condition,
            "variables": (
                {
                    "names": list(p.names),
                    "lo": p.lo.tolist(),
                    "hi": p.hi.tolist(),
                    "states": list(p.names[: p.n_states]),
                }
                if p
                else None
            ),
            "system": (
                {
                    "kind": p.system.kind,
                    "states": list(p.system.states),
                    "inputs": list(p.system.inputs),
                    "checks": p.system.checks,
                    "eliminated": _jsonable(p.eliminated),
                }
                if p
                else None
            ),
            "counterexample": _jsonable(self.counterexample),
            # counts only: timings differ from run to run and would change a committed file
            "stats": _jsonable({k: v for k, v in self.stats.items() if k not in TIMING_KEYS}),
            "remaining_boxes": self.remaining[:200],
            "region": p.region if p else None,
            "versions": {
                "ehopt": __version__,
                "casadi": ca.__version__,
                "numpy": np.__version__,
                "scipy": scipy.__version__,
                "python": platform.python_version(),
            },
        }

    def write_certificate(self, path: Path | None = None) -> Path:
        """Write the certificate atomically (beside the claim file by default)."""
        if path is None:
            if self.claim.path is None:
                raise ValueError("claim has no file; give a path")
            path = certificate_path(self.claim.path)
        text = dumps_json(self.certificate(), indent=2) + "\n"  # null, never bare NaN
        try:  # an unchanged certificate is left alone (same bytes, same file)
            if path.read_text(encoding="utf-8") == text:
                return path
        except (OSError, UnicodeDecodeError):
            pass
        atomic_write_text(path, text)
        return path

    def summary(self) -> dict:
        return {
            "claim": self.claim.name,
            "status": self.status,
            "level": self.level,
            "message": self.message,
            "hash": self.claim.hash,
            "region": self.problem.region if self.problem else None,
            **_jsonable(self.stats),
        }


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if math.isfinite(v) else str(v)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.bool_,)):
        return bool(obj)
    return obj


def verify_claim(
    claim: Claim | str | Path,
    level: str = "sound",
    *,
    max_boxes: int | None = None,
    max_seconds: float | None = None,
    samples: int = 2**14,
    progress=None,
    problem: Problem | None = None,
) -> VerificationResult:
    """Check a claim.

    Parameters
    ----------
    claim : Claim or path
        The claim, or its TOML file.
    level : {"sample", "search", "sound"}
        How hard to look.
    max_boxes, max_seconds : optional
        Budget of the sound level (the claim's ``[budget]`` by default).
    samples : int
        Sobol points evaluated before the search or the branch-and-bound.
    progress : callable, optional
        ``progress(processed_boxes, None)`` during the branch-and-bound.
    problem : Problem, optional
        The claim already built (e.g. with another region, see
        :meth:`~ehopt.verify.claims.Problem.with_region`); built from ``claim`` by default.
    """
    if level not in LEVELS:
        raise InputError("--level", level, f"one of {', '.join(LEVELS)}")
    if not isinstance(claim, Claim):
        claim = load_claim(claim)
    # imported before the clock starts (CasADi Functions, mpmath: 0.1-0.3 s per process)
    from .bnb import branch_and_bound
    from .search import sample, worst_case_search

    start = time.perf_counter()
    seconds = max_seconds or claim.budget["max_seconds"]
    # the budget covers the whole check, parsing and building included (issue 14 point 6)
    with deadline(seconds):
        try:
            return _verify(claim, level, max_boxes, seconds, samples, progress, problem, start,
                           (sample, worst_case_search, branch_and_bound))
        except BudgetExhausted as exc:
            stats = {"variables": len(problem.names) if problem is not None else None}
            return _undecided(claim, level, problem, stats, start,
                              f"budget of {seconds:g} s exhausted while {exc.where}")


def _verify(claim, level, max_boxes, max_seconds, samples, progress, problem, start, tools):
    sample, worst_case_search, branch_and_bound = tools
    problem = problem if problem is not None else claim.build()
    stats: dict = {"variables": len(problem.names)}

    def refuted(z, how: str) -> VerificationResult:
        return _refuted(claim, level, problem, z, stats, start, how)

    def undecided(message: str) -> VerificationResult:
        return _undecided(claim, level, problem, stats, start, message)

    elim = problem.eliminated
    if elim.get("failed"):
        return refuted(np.array(elim["counterexample"]["z"]),
                       f"V' depends on the states to eliminate ({_names(elim['targets'])}): "
                       "their terms do not cancel")
    if elim.get("undecided"):
        return undecided(f"cannot eliminate {_names(elim['targets'])}: {elim['reason']}")

    unconfirmed = []

    def exact(z):
        """A float counterexample counts only when confirmed in exact arithmetic."""
        if z is None:
            return False
        c = problem.confirm(z)
        if not c.confirmed:
            unconfirmed.append(c.detail)
        return c.confirmed

    found = sample(problem, samples)
    stats.update(samples=found.evaluations, sampling_s=found.wall_s, sampled_worst=found.worst)
    if exact(found.counterexample):
        return refuted(found.counterexample, "sampling found a violating point")
    note = (f"; a float violation was {unconfirmed[0]}" if unconfirmed else "")
    if level == "sample":
        return undecided(f"no violation at {found.evaluations} points (not a proof){note}")
    if level == "search":
        s = worst_case_search(problem, found.best_points)
        stats.update(search_starts=s.evaluations, search_s=s.wall_s, search_worst=s.worst)
        if exact(s.counterexample):
            return refuted(s.counterexample, "worst-case search found a violating point")
        note = (f"; a float violation was {unconfirmed[-1]}" if unconfirmed else "")
        return undecided(f"worst-case search from {s.evaluations} starts found no violation "
                         f"(largest condition {s.worst:.4g}; not a proof){note}")
    budget = claim.budget
    left = remaining()
    if left is not None and left <= 0:
        raise BudgetExhausted("sampling")
    out = branch_and_bound(problem, max_boxes=max_boxes or budget["max_boxes"],
                           max_seconds=max_seconds if left is None else min(max_seconds, left),
                           progress=progress)
    stats.update(boxes_processed=out.processed, boxes_proven=out.proven,
                 boxes_excluded=out.excluded, max_depth=out.max_depth, bnb_s=out.wall_s,
                 boxes_per_s=out.processed / out.wall_s if out.wall_s > 0 else None,
                 remaining_boxes=int(out.remaining_lo.shape[1]),
                 remaining_volume_fraction=out.remaining_volume_fraction)
    if out.status == "refuted":
        how = ("branch-and-bound found a point where the claim is undefined"
               if out.confirmation is not None and out.confirmation.kind == "domain"
               else "branch-and-bound found a violating point")
        result = refuted(out.counterexample, how)
    elif out.status == "certified" and _evidence_only(problem):
        # the box is closed for the reduced system, but the reduced system was only compared with
        # the controller at sampled points: nothing a certificate rests on may be sampled
        result = undecided(
            f"{problem.statement} holds for the reduced system on every box, but its reduction "
            f"of {', '.join(_evidence_only(problem))} to the controller's expressions is not "
            "proven (only checked at sampled points), so no certificate")
    elif out.status == "certified" and out.proven == 0:
        # every box lies in the neighbourhood (or outside the region): "V' < 0 wherever it is
        # > level" holds of an empty set (V = -x^2 for x' = x), which says nothing about V' and
        # is no certificate (rule 17); a region flag would call x' = x's region attractive
        t = problem.claim.table
        neigh = t.get("neighbourhood", t["lyapunov"])
        where = " or outside the region" if problem.region is not None else ""
        result = undecided(f"vacuous: every box lies inside {{{neigh} <= {problem.level!r}}}"
                           f"{where} ({out.excluded} excluded, none proven), so nothing about "
                           "V' was shown")
    elif out.status == "certified":
        if problem.region is not None:
            stats["region_inside_box"] = inside_box(problem, problem.region)
        stats["wall_s"] = time.perf_counter() - start
        result = VerificationResult(
            "certified", level, f"{problem.statement}: proven on {out.proven} boxes "
            f"({out.excluded} excluded)", claim, problem, None, stats)
    else:
        result = undecided(f"{out.reason}; {out.remaining_lo.shape[1]} boxes "
                           f"({100 * out.remaining_volume_fraction:.3g} % of the volume) remain")
        result.remaining = [[out.remaining_lo[:, k].tolist(), out.remaining_hi[:, k].tolist()]
                            for k in range(min(200, out.remaining_lo.shape[1]))]
    result.leaves = out.leaves
    return result


def _evidence_only(problem) -> list[str]:
    """Equations of a controller system whose reduction is only sampled, not proven."""
    checks = getattr(problem.system, "checks", None) or {}
    return list(checks.get("error_dynamics", {}).get("evidence_only", []))


def confirm_violation(problem: Problem, z) -> bool:
    """Whether ``z`` violates the claim in exact arithmetic (and lies in its region, if any):
    :meth:`~ehopt.verify.claims.Problem.confirm`."""
    return bool(problem.confirm(np.asarray(z, dtype=float)).confirmed)


def _names(names: list[str], limit: int = 4) -> str:
    if len(names) <= limit:
        return ", ".join(names)
    return ", ".join(names[:limit]) + f", ... {len(names)} in all"


def _undecided(claim, level, problem, stats, start, message) -> VerificationResult:
    stats["wall_s"] = time.perf_counter() - start
    return VerificationResult("undecided", level, message, claim, problem, None, stats)


def _refuted(claim, level, problem, z, stats, start, how) -> VerificationResult:
    x, w = problem.split_point(np.asarray(z, dtype=float))
    confirmation = problem.confirm(z)
    if not confirmation.confirmed:  # never report a refutation that exact arithmetic denies
        raise AssertionError(f"unconfirmed counterexample reached _refuted: {confirmation}")
    cond, neigh = (float(v) for v in problem.check(z))
    V, Vdot = (float(v) for v in problem.lyapunov(x, w))
    point = dict(zip(problem.system.states, x.tolist()))
    point.update(dict(zip(problem.system.inputs, w.tolist())))
    cex = {
        "point": point,
        "V": V,
        "Vdot": Vdot,
        "condition": cond,
        "neighbourhood": neigh,
        "level": problem.level,
        "exact": {"kind": confirmation.kind, "detail": confirmation.detail,
                  "condition_enclosure": confirmation.condition,
                  "neighbourhood_enclosure": confirmation.neighbourhood},
        "replay": replay(problem, x, w),
    }
    stats["wall_s"] = time.perf_counter() - start
    rel = "<" if problem.strict else "<="
    shown = list(point.items())
    where = ", ".join(f"{k} = {v:.6g}" for k, v in shown[:6])
    if len(shown) > 6:
        where += f", ... ({len(shown)} variables, all in the certificate)"
    if confirmation.kind == "domain":
        msg = f"{how} ({confirmation.detail.removeprefix('undefined ')[1:-1]}) at {where}"
    else:
        exact = ""
        if confirmation.condition is not None:
            lo, hi = confirmation.condition
            if not lo <= cond <= hi:  # floating point disagrees: say what is exact
                exact = f", exactly in [{lo:.6g}, {hi:.6g}]"
        msg = f"{how}: condition = {cond:.6g}{exact} (claim needs {rel} 0) at {where}"
    return VerificationResult("refuted", level, msg, claim, problem, cex, stats)


def replay(problem: Problem, x0: np.ndarray, w: np.ndarray, steps: int = 200) -> dict:
    """A short simulation of the claim's system from a counterexample, inputs held fixed.

    For a decrease claim it shows V rising (or not falling, where V' = 0); for a bound claim it
    shows V above the claimed envelope ``V0 exp(-c t) + (d/c)(1 - exp(-c t))``. The horizon is a
    tenth of the time the violation needs to change V visibly, and the step respects the fastest
    eigenvalue of the Jacobian at the start (RK4 unrolled with CasADi ``mapaccum``).
    """
    x = ca.SX.sym("x", len(x0))
    V0, Vd0 = (float(v) for v in problem.lyapunov(x0, w))
    cond0 = float(problem.check(np.concatenate([_kept(problem, x0), w]))[0])
    J = np.asarray(
        ca.Function(
            "J",
            [problem.system.x, problem.system.w],
            [ca.jacobian(problem.system.f, problem.system.x)],
        )(x0, w)
    )
    # an infinite or NaN Jacobian (sqrt at 0, a point where the claim is undefined) gives no
    # step limit: the other limits still apply
    rho = float(np.max(np.abs(np.linalg.eigvals(J)))) if J.size and np.isfinite(J).all() else 0.0
    speed = max(abs(Vd0), abs(cond0), 1e-300)
    horizon = float(np.clip(0.1 * (abs(V0) + 1e-12) / speed, 1e-12, 1.0))
    if rho > 0:
        horizon = min(horizon, steps * 1.0 / rho)
    # stay within 1 % of the box: a violation may live in a thin region only
    f0 = np.abs(np.asarray(problem.rhs(x0, w), dtype=float).ravel())
    widths = np.array(
        [
            problem.hi[problem.names.index(s)] - problem.lo[problem.names.index(s)]
            if s in problem.names
            else np.inf
            for s in problem.system.states
        ]
    )
    with np.errstate(divide="ignore", invalid="ignore"):  # infinite widths and rates
        rel = np.max(np.where(widths > 0, f0 / widths, 0.0)) if f0.size else 0.0
    if rel > 0:
        horizon = min(horizon, 0.01 / rel)
    h = horizon / steps
    f = problem.rhs
    k1 = f(x, w)
    k2 = f(x + h / 2 * k1, w)
    k3 = f(x + h / 2 * k2, w)
    k4 = f(x + h * k3, w)
    step = ca.Function("step", [x], [x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])
    X = np.hstack(
        [np.asarray(x0, dtype=float)[:, None], np.asarray(step.mapaccum("replay", steps)(x0))]
    )
    every = max(1, steps // 40)
    idx = list(range(0, X.shape[1], every))
    Vfun = problem.lyapunov.map(len(idx))
    Vs = np.asarray(Vfun(X[:, idx], np.repeat(np.asarray(w, float)[:, None], len(idx), axis=1))[0])
    Vs = Vs.ravel().tolist()
    ts = [k * h for k in idx]
    out = {
        "t": ts,
        "V": Vs,
        "dt": h,
        "inputs": dict(zip(problem.system.inputs, np.asarray(w).tolist())),
    }
    if problem.bound_rate is not None:
        c, d = problem.bound_rate, problem.bound_offset
        env = [envelope(V0, c, d, t) for t in ts]
        out["claimed_envelope"] = env
        out["violates_claim"] = bool(any(v > e for v, e in zip(Vs[1:], env[1:])))
    else:
        out["violates_claim"] = bool(max(Vs[1:]) >= Vs[0])
    out["V_rises"] = bool(max(Vs[1:]) > Vs[0])
    return out


def envelope(v0: float, c: float, d: float, t: float) -> float:
    """The solution ``v0 exp(-c t) + (d/c)(1 - exp(-c t))`` of ``v' = -c v + d`` at t >= 0.

    Overflow-safe on any finite user numbers (issue 14 point 5): a growth rate (c < 0) whose
    exponential leaves the double range gives +-inf (never an OverflowError), and ``0 * inf`` or
    ``inf - inf`` a NaN that is reported as +inf (no violation shown). Written with ``expm1`` so
    that a tiny c gives ``v0 + d t`` without cancellation.
    """
    with np.errstate(all="ignore"):
        ct = np.float64(-c) * np.float64(t)
        grow = np.exp(ct)  # inf beyond the double range, no exception
        # (1 - exp(-c t))/c = t * (-expm1(-c t)/(-c t)), which is t where c t is 0
        frac = np.float64(t) if ct == 0 else np.expm1(ct) / ct * np.float64(t)
        v = (np.float64(v0) * grow if v0 != 0 else 0.0) + (np.float64(d) * frac if d != 0 else 0.0)
    return float(v) if not np.isnan(v) else math.inf


def _kept(problem: Problem, x: np.ndarray) -> np.ndarray:
    """The non-eliminated states of a full state vector, in the problem's order."""
    return np.array([x[problem.system.states.index(s)] for s in problem.names[: problem.n_states]])
