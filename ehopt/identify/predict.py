"""A model on a log it was not fitted to: :func:`predict`.

The parameters are fixed (an identified ``params.toml``, or any :class:`~ehopt.rig.ParamSet`);
only the log's node states are fitted, by the same multiple-shooting problem with no parameter
(:class:`~ehopt.identify.problem.Problem` with ``fit = ()``). With ``continuity="all"`` the
prediction is one trajectory from a fitted initial state over the whole log; with the default
``"no-position"`` the position is re-anchored at every segment (as in the fit), which removes
the random walk of the commands a log does not record (docs/identify.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..params import PlantParams
from ..rig.files import ParamSet
from .logs import Log
from .model import CHANNELS, ModelSpec
from .problem import Problem

__all__ = ["Prediction", "predict", "fill_states"]

FINE_STEP = 5e-4
"""Largest RK4 step of the model [s] (a log's row is cut into parts and steps below it)."""


@dataclass
class Prediction:
    """The fitted model on a log: only its initial state fitted (parameters fixed).

    ``rms`` is the RMS of measured minus model per channel [channel unit]; ``noise`` the noise
    level of the fit; ``ratio`` = rms / noise.
    """

    log: str
    rms: dict
    noise: dict
    ratio: dict
    t: np.ndarray
    measured: dict
    model: dict
    status: str



def fill_states(pb: Problem, plant: PlantParams) -> list[np.ndarray]:
    """Node guesses of ``pb``, unmeasured pressures at the mid pressure."""
    states = pb.initial_states()
    mid = 0.5 * (plant.supply_pressure + plant.return_pressure)
    for S in states:
        S[np.isnan(S)] = mid
    return states


def steps_for(step: float, parts: int) -> int:
    """RK4 steps per command part that keep the step below :data:`FINE_STEP`."""
    return max(1, math.ceil(step / (parts * FINE_STEP) - 1e-9))


def predict(log: Log, params: ParamSet, noise: dict, *, segment: int = 50,
            continuity: str = "no-position") -> Prediction:
    """The model ``params`` on ``log``: RMS of measured minus model per channel, and its ratio
    to ``noise`` (the noise levels of the fit, per channel)."""
    if not isinstance(params, ParamSet):
        raise InputError("params", type(params).__name__, "a ParamSet (ehopt.rig.load_params)")
    spec = ModelSpec((), params.rig.valve_order, parts=log.u.shape[1],
                     steps=steps_for(log.step, log.u.shape[1]))
    pb = Problem(spec, [log], segment=segment, continuity=continuity)
    sigma = {c: noise.get(c) or 1.0 for c in log.channels}
    pb.set_data(spec.base_vector(params.plant, params.rig), sigma)
    w0 = pb.pack(np.zeros(0), fill_states(pb, params.plant))
    sol = pb.solve(w0, (np.zeros(0), np.zeros(0)))
    traj, _, _ = pb.values(sol.w)[0]
    rms, ratio, measured, model = {}, {}, {}, {}
    for c, name in enumerate(CHANNELS):
        if name in log.channels:
            err = log.channels[name] - traj[c, :log.n]
            rms[name] = float(np.sqrt(np.mean(err**2)))
            ratio[name] = rms[name] / noise[name] if noise.get(name) else None
            measured[name], model[name] = log.channels[name], traj[c, :log.n]
    return Prediction(log.name, rms, dict(noise), ratio, log.t, measured, model, sol.status)
