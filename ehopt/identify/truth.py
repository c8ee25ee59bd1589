"""Test rigs for identification studies: a params set with its fitted fields moved (seeded)."""

from __future__ import annotations

import numpy as np

from ..rig.files import ParamSet
from .model import default_fields

__all__ = ["moved_params"]


def moved_params(start: ParamSet, seed: int, reach: float,
                 fields: tuple[str, ...] | None = None) -> tuple[ParamSet, dict]:
    """``start`` with each of ``fields`` (default: the fields :func:`ehopt.identify.identify`
    fits by default) multiplied by a factor drawn uniformly from ``[1 - reach, 1 + reach]`` by
    ``numpy.random.default_rng(seed)``; returns the moved set and the factors."""
    rng = np.random.default_rng(seed)
    fields = default_fields(start.rig.valve_order) if fields is None else fields
    factors = {f: float(1.0 + reach * (2.0 * rng.random() - 1.0)) for f in fields}
    names = set(type(start.plant).names())
    plant = start.plant.replace(**{f: getattr(start.plant, f) * k for f, k in factors.items()
                                   if f in names})
    rig = start.rig.replace(**{f: getattr(start.rig, f) * k for f, k in factors.items()
                               if f not in names})
    return ParamSet(plant, rig, f"{start.source} moved (seed {seed}, +-{reach:g})"), factors
