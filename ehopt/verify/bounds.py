"""From certified bounds on V1 to certified bounds on the tracking error e1.

With ``s1 = c_e1 e1 + e2`` and ``e2 = e1' + k1 e1``, the error obeys ``e1' = -(c_e1 + k1) e1 + s1``:
a first-order filter of s1. Once ``|s1| <= S`` for all later times, ``|e1|`` is ultimately bounded
by ``S / (c_e1 + k1)`` (exponentially fast, at the rate ``c_e1 + k1``).

A certified step-1 claim gives S:

* ``bound`` claims, ``V1' <= -c V1 + d`` (eq. 24): ``V1`` ultimately below ``d / c`` (eq. 25),
  so ``S = sqrt(2 d / c)``;
* ``decrease`` claims with ``V1 = s1^2/2`` decreasing outside ``{V1 <= level}``:
  ``S = sqrt(2 level)``.

Both hold only for trajectories that stay in the box, where the certificate applies: so the
interval ``|s1| <= m`` (``m`` the smaller of ``-lo`` and ``hi`` of the s1 box, and of ``sqrt(2 C)``
with a region ``V1 <= C``) must be invariant, which it is when ``S < m`` (then ``V1' < 0`` or
``V1' <= -c V1 + d < 0`` where ``|s1| = m``).
Otherwise there is no bound (docs/verification.md, rule 17): a claim on ``|s1| <= 1e-9`` with a
disturbance far above eta1 is true on its box, but s1 leaves it and settles near 0.14 m/s.
"""

from __future__ import annotations

import math

__all__ = ["s1_bound", "e1_bound"]


def s1_bound(result) -> float | None:
    """Ultimate bound on |s1| [m/s] from a certified step-1 claim, or None."""
    p = result.problem
    if result.status != "certified" or p is None or p.system.kind != "step1":
        return None
    lyap = p.claim.table["lyapunov"].replace(" ", "")
    if lyap not in ("0.5*s1^2", "s1^2/2", "0.5*s1**2"):
        return None
    if p.bound_rate is not None:
        if p.bound_enclosure is None:
            return None
        # the exact rate's lower and offset's upper bound, each step rounded up (an offset of
        # 1e-400 is the double 0, and nearest rounding may land below the exact bound)
        c, d = p.bound_enclosure
        if not (c > 0 and d >= 0):  # (a negative offset: no bound)
            return None
        v = _up(2 * d / c)  # inf for a tiny rate, never an exception
        s = _up(math.sqrt(v)) if math.isfinite(v) else None
    else:
        neigh = p.claim.table.get("neighbourhood", p.claim.table["lyapunov"]).replace(" ", "")
        if neigh != lyap:
            return None
        s = _up(math.sqrt(2 * p.level))
    lo, hi = p.claim.states["s1"]
    # the bound is about trajectories that stay in the box: |s1| <= min(-lo, hi) is invariant
    # only if it holds the bound strictly inside (on its ends V1 then decreases); with a
    # region {V1 <= C} the certificate covers |s1| <= sqrt(2 C) only
    m = min(-lo, hi)
    if p.region is not None:
        m = min(m, math.nextafter(math.sqrt(2 * p.region), 0.0))
    return s if s is not None and s < m else None


def e1_bound(result) -> float | None:
    """Ultimate bound on |e1| [m]: the s1 bound divided by c_e1 + k1 of the claim's gains."""
    s = s1_bound(result)
    if s is None:
        return None
    names = result.problem.system.names
    return _up(s / math.nextafter(names["c_e1"] + names["k1"], 0.0))


def _up(v: float) -> float:
    """A double above the exact result of one correctly rounded operation that gave v."""
    return math.nextafter(v, math.inf)
