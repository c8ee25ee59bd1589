"""Rig-like plant: servo-valve dynamics, sensor noise, sampled controller, estimated velocity.

See ``docs/rig.md``. :class:`RigParams` is the ``[rig]`` table of a params file;
:func:`load_params` reads a params file or the ``rig`` preset; ``Simulator(..., rig=...)`` runs it.
"""

from .files import PRESETS, ParamSet, load_params, resolve_params
from .noise import noise_sequence
from .params import VELOCITY_SOURCES, RigParams

__all__ = ["RigParams", "VELOCITY_SOURCES", "ParamSet", "PRESETS", "load_params",
           "resolve_params", "noise_sequence"]
