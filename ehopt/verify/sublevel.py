"""Whether a sublevel set ``{V <= C}`` stays inside the claim's box, proven with intervals.

Below both :mod:`ehopt.verify.check` (a certified claim with a region says whether its region
is inside the box) and :mod:`ehopt.verify.region` (the largest certified region), which both
import it; :func:`interval_function` keeps the interval form of a CasADi Function for reuse.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

__all__ = ["inside_box", "interval_function"]

_INTERVAL_CACHE: dict = {}


def interval_function(fn: ca.Function):
    """The :class:`~ehopt.verify.interval.IntervalFunction` of ``fn``, kept for reuse (a few)."""
    from .interval import IntervalFunction

    key = id(fn)
    hit = _INTERVAL_CACHE.get(key)
    if hit is None or hit[0] is not fn:
        if len(_INTERVAL_CACHE) >= 16:
            _INTERVAL_CACHE.pop(next(iter(_INTERVAL_CACHE)))
        hit = _INTERVAL_CACHE[key] = (fn, IntervalFunction(fn))
    return hit[1]


def inside_box(problem, C: float, max_pieces: int = 20000) -> bool:
    """Whether V > C is proven on every face of the box (over the states that vary), and every
    fixed state's rate is proven exactly 0 on the box.

    Then the connected part of ``{V <= C}`` around the origin cannot reach the box's boundary,
    and (with the neighbourhood ``{V <= level}``) a trajectory starting in it stays in it: a
    certified region is then a region of attraction, not only a statement about the box.
    """
    F = interval_function(problem.region_sound_function())
    p_lo, p_hi = problem.sound.p_lo[:, None], problem.sound.p_hi[:, None]
    fixed = [i for i in range(problem.n_states) if not problem.hi[i] > problem.lo[i]]
    if fixed:
        # a fixed state is a pair of faces that the whole box lies on: trajectories leave the
        # box through them unless its rate is proven exactly 0 on the box (issue 14 point 3)
        sound = problem.sound
        rates = interval_function(ca.Function("rates", [sound.z, sound.p], [sound.f]))
        (r_lo,), (r_hi,) = rates([problem.lo[:, None], p_lo], [problem.hi[:, None], p_hi])
        if not all(r_lo[i, 0] == 0 and r_hi[i, 0] == 0 for i in fixed):
            return False
    faces_lo, faces_hi = [], []
    for i in range(problem.n_states):
        if problem.hi[i] > problem.lo[i]:
            for end in (problem.lo[i], problem.hi[i]):
                lo, hi = problem.lo.copy(), problem.hi.copy()
                lo[i] = hi[i] = end
                faces_lo.append(lo)
                faces_hi.append(hi)
    if not faces_lo:  # every state fixed (and still): no face to reach, but nothing shown
        return False
    lo, hi = np.array(faces_lo).T, np.array(faces_hi).T
    from .bnb import _midpoint, _width  # overflow-safe for boxes near the largest double

    scale = np.where(problem.hi > problem.lo, _width(problem.lo, problem.hi), 1.0)[:, None]
    done = 0
    while lo.shape[1]:
        (v_lo,), _ = F([lo, p_lo], [hi, p_hi])
        open_ = ~(v_lo[0] > C)
        lo, hi = lo[:, open_], hi[:, open_]
        done += lo.shape[1]
        if not lo.shape[1]:
            return True
        mid = _midpoint(lo, hi)  # 0.5 (lo + hi) is inf near 1.7e308: pieces with lo > hi
        if done > max_pieces or (problem.in_region(mid)).any():
            return False
        dim = np.argmax(_width(lo, hi) / scale
                        * (np.arange(len(scale)) < problem.n_states)[:, None], axis=0)
        cols = np.arange(lo.shape[1])
        lo2, hi1 = lo.copy(), hi.copy()
        hi1[dim, cols] = mid[dim, cols]
        lo2[dim, cols] = mid[dim, cols]
        lo, hi = np.hstack([lo, lo2]), np.hstack([hi1, hi])
    return True
