"""Sound branch-and-bound over boxes with interval arithmetic.

Every box of the claim's domain ends in one of three ways: *proven* (the interval enclosure of the
condition is < 0, or <= 0 for a bound claim), *excluded* (the enclosure of the neighbourhood
expression is <= level: the box lies inside the region the claim leaves out; or, for a claim with
``region = C``, the enclosure of V is > C: the box lies outside the domain), or *split* in two;
proven and excluded boxes must also satisfy every domain condition of the claim as written. The
enclosures are of the claim's exact form (:mod:`ehopt.verify.sound`: constants as symbols with
their enclosures). Before a box is split, three of its points (centre and two opposite corners)
are evaluated in ordinary floating point; a point that violates the claim (or where it may be
undefined) ends the search as a counterexample once confirmed in exact arithmetic
(:mod:`ehopt.verify.exact`). The
search stops certified when no box is left, and undecided when the budget (boxes, seconds) runs
out or boxes become too small to split; the remaining boxes are returned.

Splitting uses the *smear* heuristic: the dimension with the largest ``width_i * max|dC/dz_i|``
over the box (interval enclosure of the gradient), or the widest one where the condition may
jump. Inputs the neighbourhood does not use (and, for bound claims, all variables) in which the
condition is proven monotone over a box are collapsed to the worst face first, which is exact
(the supremum over the box is attained there) -- but only on boxes where the condition is proven
continuous and defined (no ``sign``, comparison, ``if_else`` or ``atan2`` that may jump, see
``IntervalFunction(track_jumps=True)``): a derivative says nothing across a jump.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from .interval import IntervalFunction, _down, _up
from .sound import ELIMINATED

__all__ = ["BnBOutcome", "branch_and_bound"]

_MIN_REL_WIDTH = 1e-13


@dataclass
class BnBOutcome:
    """What the branch-and-bound found.

    Attributes
    ----------
    status : str
        ``certified``, ``refuted`` or ``undecided``.
    counterexample : ndarray or None
        A violating point z (floating-point check).
    processed, proven, excluded : int
        Boxes evaluated, proven and excluded.
    remaining_lo, remaining_hi : ndarray, shape (n, k)
        Boxes left when undecided.
    remaining_volume_fraction : float
        Their volume relative to the whole domain (zero-width dimensions count as 1).
    leaves : dict
        A sample of finished boxes per outcome (``proven``, ``excluded``, ``open``) for plots.
    wall_s : float
        Seconds spent.
    reason : str
        Why it stopped.
    """

    status: str
    counterexample: np.ndarray | None = None
    processed: int = 0
    proven: int = 0
    excluded: int = 0
    remaining_lo: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    remaining_hi: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    remaining_volume_fraction: float = 0.0
    leaves: dict = field(default_factory=dict)
    wall_s: float = 0.0
    reason: str = ""
    max_depth: int = 0
    confirmation: object = None


class _LeafSample:
    """Keeps at most ``cap`` boxes per kind (reservoir sampling), for the partition plot."""

    def __init__(self, cap: int = 20000, seed: int = 0):
        self.cap = cap
        self.rng = np.random.default_rng(seed)
        self.store: dict[str, list] = {"proven": [], "excluded": [], "open": []}
        self.seen = {"proven": 0, "excluded": 0, "open": 0}

    def add(self, kind: str, lo: np.ndarray, hi: np.ndarray) -> None:
        for k in range(lo.shape[1]):
            self.seen[kind] += 1
            bucket = self.store[kind]
            if len(bucket) < self.cap:
                bucket.append((lo[:, k].copy(), hi[:, k].copy()))
            else:
                j = self.rng.integers(0, self.seen[kind])
                if j < self.cap:
                    bucket[j] = (lo[:, k].copy(), hi[:, k].copy())

    def arrays(self) -> dict:
        out = {}
        for kind, boxes in self.store.items():
            if boxes:
                out[kind] = (np.array([b[0] for b in boxes]).T, np.array([b[1] for b in boxes]).T)
        return out


def branch_and_bound(
    problem,
    *,
    max_boxes: int = 2_000_000,
    max_seconds: float = 120.0,
    batch: int = 4096,
    fill: int = 64,
    combine_below: int = 256,
    progress=None,
) -> BnBOutcome:
    """Prove or refute ``problem`` (a :class:`~ehopt.verify.claims.Problem`) by interval B&B.

    Parameters
    ----------
    problem : Problem
        The claim to check.
    max_boxes, max_seconds : int, float
        Budget; when exhausted the outcome is undecided.
    batch : int
        Boxes evaluated per vectorised interval call.
    fill : int
        While a batch's open boxes would give fewer than ``fill`` children, each is split
        again (up to :data:`_FILL_ROUNDS` bisections in all), so the next call holds about
        ``fill`` boxes: a call costs about the same per instruction for 1 box as for 100, so a
        narrow frontier (a claim closed in a few dozen boxes, a corner) pays the call's
        overhead once per several bisection levels instead of once per level. 1: plain
        bisection (one split per box and call).
    combine_below : int
        Batches of at most this many boxes, after a batch that left most of its boxes open,
        get the condition and its gradient from one walk of a Function with both (they share
        most nodes: one call's overhead instead of two); other batches the gradient on the
        open boxes only. 0: always separate. Either way the enclosures are the same (an
        interval depends only on its node's operands).
    progress : callable, optional
        Called as ``progress(processed, remaining_volume_fraction)`` after each batch.
    """
    start = time.perf_counter()
    n = len(problem.names)
    sound = problem.sound
    # the exact form: constants as symbols with their enclosures, domain conditions as outputs
    F = IntervalFunction(sound.check_function(), track_jumps=True)
    Gi = IntervalFunction(sound.gradient_function())
    # small batches: condition and gradient in one walk (a call costs about the same per
    # instruction for 1 box as for a few hundred, and the two programs share most nodes); big
    # ones: the gradient only on the open boxes
    FG = IntervalFunction(sound.check_gradient_function(), track_jumps=True)
    p_lo, p_hi = sound.p_lo[:, None], sound.p_hi[:, None]
    # V continuous on a neighbourhood of the closed box, not only on it (issue 14 point 2): a
    # state fixed at a jump of V, or a face on one, leaves every comparison constant on the box
    # while V jumps the instant the flow moves. V's discontinuous operations are evaluated on
    # the box widened outwards by an ulp (only when V has any)
    VJ = _jump_function(sound)
    # the eliminated states in V and the kink symbols of the Dini derivative (see SoundForm)
    t_lo, t_hi = -np.ones(1 + len(sound.kappas)), np.ones(1 + len(sound.kappas))
    dom_strict = sound.domain_strict[:, None]
    point = _Mapped(problem.check)
    dom_point = _Mapped(sound.domain_point_function()) if sound.domain else None
    lo0, hi0 = problem.lo.astype(float), problem.hi.astype(float)
    width0 = _width(lo0, hi0)
    scale = np.where(width0 > 0, width0, 1.0)
    collapsible = np.zeros(n, dtype=bool)
    # inputs the neighbourhood does not depend on (a bound claim has none: all variables, unless
    # it has a region: a face of the box may lie outside {V <= C} while its inside does not)
    for i in range(n):
        zi = problem.z[i]
        collapsible[i] = (not problem.strict and problem.region is None) or (
            i >= problem.n_states and not ca.depends_on(problem.neighbourhood, zi)
            and not ca.depends_on(sound.neighbourhood, zi))
    # region {V <= C}: a box whose V enclosure (exact form) lies above C is outside the domain
    confirm_budget = [_CONFIRMATIONS]
    queue_lo, queue_hi, queue_depth = [lo0[:, None]], [hi0[:, None]], [np.zeros(1, dtype=int)]
    stuck_lo, stuck_hi = [], []
    out = BnBOutcome(status="undecided")
    leaves = _LeafSample()
    level = problem.level
    open_share = 0.0  # of the last batch's boxes, the share left open

    def finish(status: str, reason: str, cex=None):
        out.status, out.reason, out.counterexample = status, reason, cex
        rest_lo, rest_hi = queue_lo + stuck_lo, queue_hi + stuck_hi
        if rest_lo:
            out.remaining_lo, out.remaining_hi = np.hstack(rest_lo), np.hstack(rest_hi)
            rel = np.where(width0[:, None] > 0,
                           _width(out.remaining_lo, out.remaining_hi) / scale[:, None], 1.0)
            out.remaining_volume_fraction = float(np.sum(np.prod(rel, axis=0)))
        else:
            out.remaining_lo = out.remaining_hi = np.zeros((n, 0))
        out.leaves = leaves.arrays()
        out.wall_s = time.perf_counter() - start
        return out

    unsafe = floating_point_environment()
    if unsafe:  # every rounding bound below assumes IEEE round-to-nearest, gradual underflow
        return finish("undecided", unsafe)
    while queue_lo:
        # last in, first out: depth first keeps the queue short and finds corners early
        lo, hi, depth = queue_lo.pop(), queue_hi.pop(), queue_depth.pop()
        if lo.shape[1] > batch:
            queue_lo.append(lo[:, batch:])
            queue_hi.append(hi[:, batch:])
            queue_depth.append(depth[batch:])
            lo, hi, depth = lo[:, :batch], hi[:, :batch], depth[:batch]
        B = lo.shape[1]
        out.processed += B
        out.max_depth = max(out.max_depth, int(depth.max()))
        # combined only where the gradient will likely be needed: the last batch left most of
        # its boxes open (the first box is evaluated alone: a claim proven on it pays nothing)
        small = B <= combine_below and open_share > 0.5
        f_out = (FG if small else F)([lo, p_lo, t_lo], [hi, p_hi, t_hi])
        jumps = (FG if small else F).jumps
        (c_lo, n_lo, d_lo), (c_hi, n_hi, d_hi) = _triple(f_out)
        # every domain condition of the claim as written holds on the whole box
        domain_ok = np.all(np.where(dom_strict, d_lo > 0, d_lo >= 0), axis=0)
        # V proven continuous on the box: the derivative of a V that jumps (sign, a comparison,
        # if_else, atan2's cut) says nothing about V along trajectories, which cross the jump
        v_ok = ~jumps[3][0]
        if VJ is not None:
            VJ([_down(lo), p_lo, t_lo], [_up(hi), p_hi, t_hi])
            v_ok &= ~VJ.jumps[0][0]
        continuous = (~jumps[0][0] & np.isfinite(c_lo) & np.isfinite(c_hi) & domain_ok
                      & v_ok)
        excluded = domain_ok & ((n_hi <= level) if problem.strict else np.zeros(B, dtype=bool))
        proven = domain_ok & v_ok & ~excluded & ((c_hi < 0) if problem.strict else (c_hi <= 0))
        if problem.region is not None:  # V is F's last output (no eliminated states here)
            outside = f_out[0][3][0] > problem.region
            excluded |= outside
            proven &= ~outside
        open_ = ~(excluded | proven)
        open_share = float(open_.mean())
        out.excluded += int(excluded.sum())
        out.proven += int(proven.sum())
        leaves.add("excluded", lo[:, excluded], hi[:, excluded])
        leaves.add("proven", lo[:, proven], hi[:, proven])
        if open_.any():
            lo, hi, depth = lo[:, open_], hi[:, open_], depth[open_]
            if small:
                g_lo, g_hi = f_out[0][4][:, open_], f_out[1][4][:, open_]
            continuous = continuous[open_]
            cex = _counterexample(problem, (point, dom_point, dom_strict), lo, hi, batch,
                                  confirm_budget)
            if cex is not None:
                queue_lo.append(lo)
                queue_hi.append(hi)
                queue_depth.append(depth)
                out.confirmation = cex[1]
                return finish("refuted", "a point violates the claim in exact arithmetic",
                              cex[0])
            # collapse only where the condition is proven continuous (and defined) on the box:
            # a derivative says nothing across a jump of sign, if_else, a comparison, atan2...
            # one gradient enclosure per box serves both the collapse and the split (it is the
            # costliest evaluation: about the condition's size again, issue 14 point 7)
            if not small:
                (g_lo,), (g_hi,) = Gi([lo, p_lo], [hi, p_hi])
            lo, hi, changed = _collapse(g_lo, g_hi, lo, hi, collapsible, continuous)
            if changed.any():  # a face of the box: evaluate it again before splitting
                queue_lo.append(lo[:, changed])
                queue_hi.append(hi[:, changed])
                queue_depth.append(depth[changed])
                lo, hi, depth = lo[:, ~changed], hi[:, ~changed], depth[~changed]
                g_lo, g_hi = g_lo[:, ~changed], g_hi[:, ~changed]
            continuous = continuous[~changed]
            lo1, hi1, lo2, hi2, tiny = _split(g_lo, g_hi, lo, hi, scale, width0, continuous)
            if tiny.any():  # cannot be split further in floating point: give up on these
                leaves.add("open", lo[:, tiny], hi[:, tiny])
                stuck_lo.append(lo[:, tiny])
                stuck_hi.append(hi[:, tiny])
            keep = ~tiny
            if keep.any():
                parts = _fill(g_lo[:, keep], g_hi[:, keep], np.hstack([lo1[:, keep], lo2[:, keep]]),
                              np.hstack([hi1[:, keep], hi2[:, keep]]),
                              np.concatenate([depth[keep] + 1, depth[keep] + 1]),
                              continuous[keep], scale, width0, fill)
                queue_lo.append(parts[0])
                queue_hi.append(parts[1])
                queue_depth.append(parts[2])
        if progress is not None:
            progress(out.processed, None)
        if queue_lo and out.processed >= max_boxes:
            return finish("undecided", f"budget of {max_boxes} boxes exhausted")
        if queue_lo and time.perf_counter() - start > max_seconds:
            return finish("undecided", f"budget of {max_seconds:g} s exhausted")
    if stuck_lo:
        k = sum(b.shape[1] for b in stuck_lo)
        return finish("undecided", f"{k} boxes too small to split further in floating point")
    unsafe = floating_point_environment()  # (a library loaded meanwhile may have changed it)
    if unsafe:
        return finish("undecided", unsafe)
    return finish("certified", "every box proven or excluded")


def floating_point_environment() -> str | None:
    """Why the process's floating-point mode is not the one the outward rounding assumes
    (IEEE 754 round-to-nearest with subnormals), or None.

    The mode is per thread and any shared library may change it: one linked with -ffast-math
    sets flush-to-zero and denormals-are-zero when it is loaded (ctypes, a Python extension),
    after which ``_up(0) = 0 + tiny`` is 0 and a false bound claim was certified
    (docs/verification.md, rule 18).
    """
    one, tiny = np.array([1.0]), np.array([2.0**-1074])
    with np.errstate(all="ignore"):
        if not (tiny > 0.0)[0] or not ((np.array([2.0**-1022]) / 4.0) > 0.0)[0]:
            return ("the floating-point mode flushes subnormals to zero (a library built with "
                    "-ffast-math is loaded?): no interval bound can be trusted")
        h = 2.0**-53 + 2.0**-105  # just above half an ulp of 1
        if not ((one + 2.0**-53)[0] == 1.0 and (one + h)[0] > 1.0 and (-one - h)[0] < -1.0):
            return ("the floating-point rounding mode is not round-to-nearest: no interval "
                    "bound can be trusted")
    return None


def _jump_function(sound):
    """V's continuity flags from its discontinuous operations only, or None if it has none."""
    from .interval import _JUMPS

    f = ca.Function("v_jumps", [sound.z, sound.p, ca.vertcat(ELIMINATED, *sound.kappas)],
                    [sound.lyapunov])
    if not any(f.instruction_id(k) in _JUMPS for k in range(f.n_instructions())):
        return None
    return IntervalFunction(f, track_jumps="ops")


class _Mapped:
    """A Function evaluated on many points at once, mapped to the next power of two (converting
    a padded array of the largest batch costs more than the evaluation)."""

    def __init__(self, f):
        self.f, self.maps = f, {}

    def __call__(self, pts):
        m = pts.shape[1]
        size = 1 << max(0, (m - 1).bit_length())
        if size not in self.maps:
            self.maps[size] = self.f.map(size, "serial")
        if m < size:
            pts = np.hstack([pts, np.repeat(pts[:, :1], size - m, axis=1)])
        res = self.maps[size](pts)
        res = res if isinstance(res, (list, tuple)) else [res]
        return [np.asarray(v)[:, :m] for v in res]


def _triple(result):
    lo, hi = result
    return (lo[0][0], lo[1][0], lo[2]), (hi[0][0], hi[1][0], hi[2])


_CONFIRMATIONS = 64  # exact confirmations tried per search (each costs a few milliseconds)


def _counterexample(problem, point_fn, lo, hi, batch, budget):
    """Centre and two corners of each open box, evaluated in floating point; the worst violating
    points are then confirmed in exact arithmetic (:mod:`ehopt.verify.exact`). Returns
    ``(point, confirmation)`` or None."""
    pts = np.hstack([_midpoint(lo, hi), lo, hi])
    point_fn, dom_fn, dom_strict = point_fn
    cond, neigh = (np.asarray(v).ravel() for v in point_fn(pts))
    # candidates: float violations, and points where the claim as written may be undefined
    undefined = np.isnan(cond)
    if dom_fn is not None:
        dom = np.asarray(dom_fn(pts)[0])
        undefined |= np.any(np.where(dom_strict, ~(dom > 0), ~(dom >= 0)), axis=0)
    bad = problem.violates(cond, neigh, pts) | undefined
    if not bad.any() or budget[0] <= 0:
        return None
    score = np.where(undefined, np.inf, np.where(bad, cond, -np.inf))
    order = np.argsort(score)[::-1][: min(4, int(bad.sum()))]
    for k in order:
        if budget[0] <= 0:
            break
        budget[0] -= 1
        z = pts[:, k].copy()
        c = problem.confirm(z)
        if c.confirmed:
            return z, c
    return None


def _collapse(g_lo, g_hi, lo, hi, collapsible, continuous):
    """Collapse variables in which the condition is monotone (its gradient enclosure g_lo, g_hi
    over the box is sign-definite) to the face where it is largest, on the boxes where it is
    proven continuous and defined.

    Returns the new bounds and which boxes changed (those must be evaluated again).
    """
    if not collapsible.any() or lo.shape[1] == 0 or not continuous.any():
        return lo, hi, np.zeros(lo.shape[1], dtype=bool)
    ok = collapsible[:, None] & (hi > lo) & continuous[None, :]
    inc = (g_lo >= 0) & ok
    dec = (g_hi <= 0) & ok & ~inc
    new_lo = np.where(inc, hi, lo)
    new_hi = np.where(dec, lo, hi)
    return new_lo, new_hi, (inc | dec).any(axis=0)


def _split(g_lo, g_hi, lo, hi, scale, width0, continuous):
    """Bisect each box along its smear-maximising dimension (a heuristic: any choice is sound);
    where the condition may jump the smear is blind to the jump, so the widest dimension is
    split instead."""
    width = _width(lo, hi)
    g = np.maximum(np.abs(g_lo), np.abs(g_hi))
    with np.errstate(invalid="ignore"):  # 0 * inf on fixed dimensions, not chosen below
        smear = np.where(width > 0, width * np.where(np.isfinite(g), g, np.inf), -1.0)
    rel = np.where(width0[:, None] > 0, width / scale[:, None], 0.0)
    # fall back to the widest relative dimension where the smear says nothing useful
    bad = ~np.isfinite(smear).all(axis=0) | (smear.max(axis=0) <= 0) | ~continuous
    dim = np.where(
        bad, np.argmax(rel, axis=0), np.argmax(np.where(np.isfinite(smear), smear, np.inf), axis=0)
    )
    cols = np.arange(lo.shape[1])
    mid = _midpoint(lo[dim, cols], hi[dim, cols])
    tiny = rel.max(axis=0) < _MIN_REL_WIDTH
    lo1, hi1, lo2, hi2 = lo.copy(), hi.copy(), lo.copy(), hi.copy()
    hi1[dim, cols] = mid
    lo2[dim, cols] = mid
    return lo1, hi1, lo2, hi2, tiny


_FILL_ROUNDS = 6  # bisections of one box in one step at most (64 children)


def _fill(g_lo, g_hi, lo, hi, depth, continuous, scale, width0, fill):
    """Split the children ``lo, hi`` (of k parents whose gradient enclosures are ``g_lo, g_hi``,
    columns ``[first children, second children]``) again while there are fewer than ``fill``
    of them. A parent's gradient enclosure also encloses the gradient over each child, so the
    smear rule still picks a sensible dimension; the children of each round cover their box
    exactly as plain bisection does (any split is sound). Boxes too small to split are left
    as they are (evaluated, then given up on if open)."""
    reps = 2
    while lo.shape[1] < fill and reps < 2**_FILL_ROUNDS:
        gl, gh = np.tile(g_lo, reps), np.tile(g_hi, reps)
        cont = np.tile(continuous, reps)
        lo1, hi1, lo2, hi2, tiny = _split(gl, gh, lo, hi, scale, width0, cont)
        if tiny.any():
            break
        # children ordered [round-1 children, round-2 children]: column c has parent c mod k
        lo, hi = np.hstack([lo1, lo2]), np.hstack([hi1, hi2])
        depth = np.concatenate([depth + 1, depth + 1])
        reps *= 2
    return lo, hi, depth


def _width(lo, hi):
    """Half the width of boxes (hi - lo overflows for boxes wider than the largest double; only
    ratios of widths are used)."""
    return 0.5 * hi - 0.5 * lo


def _midpoint(lo, hi):
    """A midpoint inside [lo, hi] without overflow (lo + hi overflows near the largest double,
    0.5*lo + 0.5*hi may round below lo for subnormals)."""
    with np.errstate(over="ignore"):
        mid = 0.5 * (lo + hi)
    mid = np.where(np.isfinite(mid), mid, 0.5 * lo + 0.5 * hi)
    return np.minimum(np.maximum(mid, lo), hi)
