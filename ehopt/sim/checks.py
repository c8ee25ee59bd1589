"""The checks every run shares, single or batched: input numbers, and a state that went wrong.

A run stops (``status == "failed"``, arrays or figures up to the last good sample) at the first
output sample whose state is not finite or whose chamber pressure left ``[p_r, p_s]`` by more
than a tolerance (1 % of ``p_s - p_r`` by default). :class:`~ehopt.sim.single.Simulator` checks
one run's states per call, :class:`~ehopt.sim.batch.BatchSimulator` every lane's recorded
pressures and state sum; both word the reason with :func:`pressure_message`.
"""

from __future__ import annotations

import math

from ..errors import InputError

__all__ = ["positive", "pressure_bounds", "pressure_message", "first_violation"]


def positive(name: str, value: float, unit: str = "s") -> float:
    """``value`` as a float if it is a finite number > 0, else an :class:`InputError`."""
    if (
        isinstance(value, bool)
        or not isinstance(value, (int, float))
        or not math.isfinite(value)
        or value <= 0
    ):
        raise InputError(name, value, f"a finite number > 0 {unit}")
    return float(value)


def pressure_bounds(return_pressure, supply_pressure, tolerance=None):
    """``(lo, hi)``: the allowed chamber pressure range [Pa] (arrays for a batch of plants).

    ``tolerance`` [Pa] defaults to 1 % of ``p_s - p_r``.
    """
    tol = 0.01 * (supply_pressure - return_pressure) if tolerance is None else tolerance
    return return_pressure - tol, supply_pressure + tol


def pressure_message(name: str, value: float, lo: float, hi: float) -> str:
    """Why a run stopped: pressure ``name`` = ``value`` [Pa] outside ``[lo, hi]``."""
    where = ("fell below the return pressure" if value < lo
             else "rose above the supply pressure")
    return (f"pressure {name} = {value:.4g} Pa {where} (range [{lo:.4g}, {hi:.4g}] Pa with "
            "tolerance)")


def first_violation(X, names: tuple[str, ...], p_lo: float, p_hi: float):
    """Index of the first row of ``X`` (samples x states) with a non-finite state or a pressure
    out of ``[p_lo, p_hi]``, and why; ``(None, "")`` if there is none."""
    import numpy as np  # here: runplan's checks of the command line import this module

    i1, i2 = names.index("p1"), names.index("p2")
    pres = X[:, [i1, i2]]
    # the common case in four reductions: a finite sum has no inf or NaN in it
    if math.isfinite(X.sum()) and pres.min() >= p_lo and pres.max() <= p_hi:
        return None, ""
    finite = np.isfinite(X).all(axis=1)
    in_range = (pres >= p_lo).all(axis=1) & (pres <= p_hi).all(axis=1)
    good = finite & in_range
    if good.all():
        return None, ""
    k = int(np.argmin(good))
    if not finite[k]:
        name = names[int(np.argmin(np.isfinite(X[k])))]
        return k, f"state {name} is not finite ({X[k, names.index(name)]})"
    for name, col in (("p1", i1), ("p2", i2)):
        val = X[k, col]
        if val < p_lo or val > p_hi:
            return k, pressure_message(name, val, p_lo, p_hi)
    return k, "invalid state"  # pragma: no cover - one of the branches above always applies
