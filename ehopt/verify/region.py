"""Regions of attraction: the largest sublevel set ``{V <= C}`` on which a claim is certified.

``ehopt verify CLAIM.toml --maximize-region`` (see docs/verification.md, "Regions"):

1. **refutation search**: IPOPT minimises V over the points that violate the claim (the
   condition >= 0 outside the neighbourhood, in the box), from the sampled violating points with
   the smallest V. Each optimum (where the condition is 0) is pushed a little into the violating
   side until the violation is *confirmed in exact arithmetic*
   (:func:`~ehopt.verify.check.confirm_violation`); the smallest upper bound of V at a confirmed
   point is ``region_refuted``: every region ``C >= region_refuted`` contains that point.
2. **bisection** on C in ``(lo, hi]``, ``hi`` = the refuted level (or the largest V over the box),
   ``lo`` = the level when the neighbourhood is V itself (smaller regions say nothing), else 0:
   the first probe is ``hi (1 - rtol/2)``, then midpoints; each probe is a sound check of the claim
   with ``region = C``. Certified raises the lower end; a refutation (confirmed exactly) lowers
   ``region_refuted`` to V at its counterexample; undecided lowers the upper end without refuting.
   It stops when the bracket is narrower than ``rtol`` (relative) or the budget is spent.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ..errors import InputError
from .check import confirm_violation, verify_claim
from .sublevel import inside_box, interval_function

__all__ = ["RegionResult", "maximize_region"]


@dataclass
class RegionResult:
    """Outcome of :func:`maximize_region`.

    Attributes
    ----------
    certified : float or None
        Largest C for which the claim on ``{V <= C}`` was certified.
    refuted : float or None
        Smallest C known to contain an exactly confirmed counterexample.
    counterexample : dict or None
        That counterexample (names to values) and V there.
    probes : list of dict
        Every check run: C, status, seconds.
    wall_s : float
        Seconds in all.
    message : str
        One line.
    inside_box : bool or None
        Whether ``{V <= certified}`` is proven not to reach the box's faces (see
        :func:`inside_box`).
    vacuous : bool or None
        True when ``{V <= certified}`` lies inside the neighbourhood (the certificate then says
        nothing): known for the neighbourhood ``{V <= level}``, or when no box was proven; None
        when not known.
    """

    certified: float | None
    refuted: float | None
    counterexample: dict | None = None
    probes: list = field(default_factory=list)
    wall_s: float = 0.0
    message: str = ""
    inside_box: bool | None = None
    vacuous: bool | None = None

    @property
    def exit_code(self) -> int:
        """0 when some region is certified, else 3 (undecided)."""
        return 0 if self.certified is not None else 3

    def summary(self) -> dict:
        """The ``--json`` fields."""
        return {"region_certified": self.certified, "region_refuted": self.refuted,
                "region_counterexample": self.counterexample, "region_probes": self.probes,
                "region_inside_box": self.inside_box, "region_vacuous": self.vacuous,
                "wall_s": self.wall_s, "message": self.message}


def _v_upper(problem, z: np.ndarray) -> float:
    """An upper bound of the exact V at the point z."""
    return problem.region_upper(np.asarray(z, dtype=float))


def _confirmed_point(problem, z: np.ndarray, grad: ca.Function) -> np.ndarray | None:
    """z, or a point near it on the violating side, whose violation holds exactly."""
    width = np.where(problem.hi > problem.lo, problem.hi - problem.lo, 0.0)
    g = np.asarray(grad(z), dtype=float).ravel() * width
    norm = float(np.linalg.norm(g))
    step = g / norm * width if norm > 0 and np.isfinite(norm) else np.zeros_like(z)
    for t in [0.0] + [10.0**k for k in range(-12, -2)]:
        zt = np.clip(z + t * step, problem.lo, problem.hi)
        if confirm_violation(problem, zt):
            return zt
    return None


def _refutation_search(problem, starts: int = 4) -> tuple[np.ndarray | None, float | None]:
    """Violating point of smallest V (confirmed exactly), and V's upper bound there."""
    from .search import _evaluate
    from .sobol import sobol

    lo, hi = problem.lo, problem.hi
    d = len(lo)
    Z = lo[:, None] + (hi - lo)[:, None] * sobol(d, 2**12, seed=0).T
    c, nb = _evaluate(problem, Z)
    v = np.asarray(problem.region_fn.map(Z.shape[1])(Z), dtype=float).ravel()
    bad = problem.violates(c, nb, Z) & np.isfinite(v)
    # seeds: the violating samples of smallest V (they lie where {V <= C} first touches), and
    # random points of the box if there are too few
    order = np.flatnonzero(bad)[np.argsort(v[bad])][:starts]
    rng = np.random.default_rng(3)
    seeds = [Z[:, k] for k in order]
    seeds += [lo + (hi - lo) * rng.random(d) for _ in range(max(0, starts - len(seeds)))]
    width = np.where(hi > lo, hi - lo, 1.0)
    y = ca.SX.sym("y", d)
    zy = ca.DM(lo) + ca.DM(width) * y
    sub = lambda e: ca.substitute(e, problem.z, zy)  # noqa: E731
    vmax = float(np.nanmax(np.abs(v[np.isfinite(v)]), initial=0.0)) or 1.0
    g = [sub(problem.condition)]
    lbg, ubg = [0.0], [ca.inf]
    if problem.strict:  # outside the neighbourhood, with a margin so the point is surely out
        g.append(sub(problem.neighbourhood))
        lbg.append(problem.level * (1 + 1e-6) + 1e-300)
        ubg.append(ca.inf)
    nlp = {"x": y, "f": sub(problem.V) / vmax, "g": ca.vertcat(*g)}
    solver = ca.nlpsol("refute", "ipopt", nlp, {"ipopt.print_level": 0, "print_time": False,
                                                  "ipopt.sb": "yes", "ipopt.max_iter": 200,
                                                  "ipopt.tol": 1e-12})
    grad = ca.Function("g", [problem.z], [ca.gradient(problem.condition, problem.z)])
    best_z, best_v = None, None
    for k in order:  # the samples themselves, in case the optimiser fails
        if confirm_violation(problem, Z[:, k]):
            vk = _v_upper(problem, Z[:, k])
            if best_v is None or vk < best_v:
                best_z, best_v = Z[:, k].copy(), vk
    fixed = hi == lo
    for s in seeds:
        try:
            sol = solver(x0=np.where(fixed, 0, (s - lo) / width), lbx=0,
                         ubx=np.where(fixed, 0, 1), lbg=lbg, ubg=ubg)
        except RuntimeError:
            continue
        z = np.where(fixed, lo, lo + width * np.clip(np.asarray(sol["x"]).ravel(), 0, 1))
        if not np.isfinite(np.asarray(problem.check(z)[0], dtype=float)).all():
            continue
        zc = _confirmed_point(problem, z, grad)
        if zc is None:
            continue
        v = _v_upper(problem, zc)
        if best_v is None or v < best_v:
            best_z, best_v = zc, v
    return best_z, best_v


def maximize_region(claim, *, rtol: float = 0.01, max_seconds: float = 60.0,
                    max_boxes: int | None = None) -> RegionResult:
    """Largest C with the claim certified on ``{V <= C}`` (see the module docstring).

    Parameters
    ----------
    claim : Claim
        A claim without ``eliminate`` (its own ``region``, if any, is ignored).
    rtol : float
        Relative width of the bracket ``(refuted - certified) / refuted`` to stop at.
    max_seconds : float
        Budget of the whole search.
    max_boxes : int, optional
        Budget of each check (the claim's by default).
    """
    if not (isinstance(rtol, float | int) and 0 < rtol < 1):
        raise InputError("--region-tol", rtol, "a relative tolerance in (0, 1)")
    start = time.perf_counter()
    base = claim.build()
    if base.eliminated:
        raise InputError("--maximize-region", str(claim.path or claim.name),
                         "a claim without eliminate (V depends on the eliminated states)")
    problem = base.with_region(None)
    full = problem.with_region(float("inf"))
    (_,), (vmax,) = interval_function(full.region_fn)([problem.lo[:, None]], [problem.hi[:, None]])
    v_box = float(np.asarray(vmax).ravel()[0])
    z_ref, c_ref = _refutation_search(full)
    probes: list[dict] = [{"C": c_ref, "status": "refuted", "how": "refutation search",
                           "seconds": time.perf_counter() - start}] if c_ref is not None else []
    cex = None
    if z_ref is not None:
        cex = {"point": dict(zip(problem.names, z_ref.tolist())), "V_upper": c_ref}
    hi = c_ref if c_ref is not None else v_box
    # with the neighbourhood {V <= level}, a region C <= level is vacuous: search above it
    t = claim.table
    same = problem.strict and t.get("neighbourhood", t["lyapunov"]) == t["lyapunov"]
    floor = problem.level if same else 0.0
    lo = floor
    certified = None
    vacuous = None
    first = True
    while (hi - lo) > rtol * hi and np.isfinite(hi) and hi > floor:
        left = max_seconds - (time.perf_counter() - start)
        if left <= 0:
            break
        C = hi * (1 - rtol / 2) if first else 0.5 * (lo + hi)
        first = False
        t0 = time.perf_counter()
        res = verify_claim(claim, "sound", problem=problem.with_region(C), max_seconds=left,
                           max_boxes=max_boxes, samples=2**12)
        probes.append({"C": C, "status": res.status, "seconds": time.perf_counter() - t0})
        if res.status == "certified":
            lo = certified = C
            # no box proven: every box lies in the neighbourhood or outside the region, so
            # {V <= C} minus the neighbourhood is empty and the certificate says nothing
            vacuous = (C <= floor) if same else (True if res.stats.get("boxes_proven") == 0
                                                  else None)
        elif res.status == "refuted":
            z = np.array([res.counterexample["point"][n] for n in problem.names])
            v = _v_upper(full, z)
            if c_ref is None or v < c_ref:
                c_ref, cex = v, {"point": res.counterexample["point"], "V_upper": v}
            hi = min(C, v)
        else:
            hi = C
        if certified is None and hi - floor < 1e-9 * max(v_box, 1e-300):
            break  # nothing certified down to a billionth of V's range: give up
    wall = time.perf_counter() - start
    msg = (f"certified on V <= {certified:.6g}" if certified is not None
           else "no region certified")
    if c_ref is not None:
        msg += f"; exact counterexample with V <= {c_ref:.6g}"
    if vacuous:
        msg += " (vacuous: {V <= certified} lies inside the neighbourhood)"
    inside = inside_box(problem.with_region(certified), certified) if certified else None
    if inside is False:
        msg += "; {V <= certified} reaches the box's boundary (not a region of attraction)"
    return RegionResult(certified, c_ref, cex, probes, wall, msg + f" ({len(probes)} checks)",
                        inside, vacuous)
