"""Run budgets: what a simulation request will cost, checked before anything is built.

:func:`plan_run` turns a requested step and duration into step and sample counts and a memory
estimate, and refuses, in one line naming the option, what cannot be meant:

* a step larger than the duration (the run would silently become one step long);
* a step below :data:`DT_FLOOR_S` (round-off only; CasADi cannot build such a grid);
* more than :data:`MAX_STEPS` integration steps or an output set above :data:`MAX_OUTPUT_BYTES`
  unless ``force`` (``--force`` on the command line); the message gives the estimate.

Runs whose outputs are estimated above :data:`NOTE_BYTES` go ahead with a one-line note giving
the estimated memory. :func:`check_scenario_fits` refuses a reference amplitude beyond the
plant's stroke. Commands such as ``simulate``, ``tune`` or ``montecarlo`` call these first.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass

from .errors import InputError

__all__ = [
    "DT_FLOOR_S",
    "MAX_STEPS",
    "MAX_OUTPUT_BYTES",
    "NOTE_BYTES",
    "RunPlan",
    "plan_run",
    "check_scenario_fits",
    "human_bytes",
]

DT_FLOOR_S = 1e-9
"""Smallest accepted step [s]: 2e10 steps for the 20-s scenarios; below it only round-off grows."""
MAX_STEPS = 10**8
"""Step budget without ``--force``: ~25 s of compiled PID, minutes for the 61-state laws."""
MAX_OUTPUT_BYTES = 2 * 10**9
"""Estimated output memory (arrays while running, plus copies when saving) without ``--force``."""
NOTE_BYTES = 2 * 10**8
"""Estimated output memory above which a run says how much it will take."""
_BYTES_PER_VALUE = 8 * 3  # float64, held in chunks, stacked once, copied into the CSV text


def human_bytes(n: float) -> str:
    """``1.2 GB``-style size."""
    for unit, size in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= size:
            return f"{n / size:.3g} {unit}"
    return f"{n:.0f} B"


@dataclass(frozen=True)
class RunPlan:
    """What a run will take.

    Attributes
    ----------
    dt, duration : float
        Step (largest step for CVODES) and simulated time [s].
    output_dt : float
        Interval of the recorded samples [s] (a whole number of steps).
    steps : int
        Integration steps (for CVODES: at least this many).
    samples : int
        Recorded samples, t = 0 included.
    bytes_estimate : float
        Estimated memory of the recorded signals [bytes].
    """

    dt: float
    duration: float
    output_dt: float
    steps: int
    samples: int
    bytes_estimate: float

    def describe(self) -> str:
        return (
            f"{self.duration:g} s at dt = {self.dt:g} s: {self.steps:.3g} steps, "
            f"{self.samples:.3g} samples, ~{human_bytes(self.bytes_estimate)} of outputs"
        )


def _finite_positive(field: str, value, unit: str = "s") -> float:
    if (
        isinstance(value, bool)
        or not isinstance(value, (int, float))
        or not math.isfinite(value)
        or value <= 0
    ):
        raise InputError(field, value, f"a finite number > 0 {unit}")
    return float(value)


def plan_run(
    *,
    dt: float,
    duration: float,
    n_signals: int,
    output_dt: float = 1e-3,
    force: bool = False,
    dt_field: str = "--dt",
    duration_field: str = "--duration",
    note=None,
    force_option: str | None = "--force",
) -> RunPlan:
    """Check a step and a duration against the rules above; return the plan.

    Parameters
    ----------
    dt, duration : float
        Requested step and simulated time [s].
    n_signals : int
        States plus recorded outputs per sample (for the memory estimate).
    output_dt : float
        Requested output interval [s]; rounded to a whole number of steps as the simulator does.
    force : bool
        Accept runs above the step and memory budgets.
    dt_field, duration_field : str
        Option names for the messages.
    note : callable, optional
        Receives the one-line memory note (default: printed on stderr).
    force_option : str or None
        The command's option that accepts a run above the budgets, named in the message (None:
        the command has none).

    Raises
    ------
    InputError
        One line naming the option, the value and the rule.
    """
    dt = _finite_positive(dt_field, dt)
    duration = _finite_positive(duration_field, duration)
    if dt < DT_FLOOR_S:
        raise InputError(
            dt_field, dt, f"a step >= {DT_FLOOR_S:g} s (smaller steps only add round-off)"
        )
    if dt > duration:
        raise InputError(dt_field, dt, f"a step <= {duration_field} = {duration:g} s")
    n_sub = max(1, round(output_dt / dt))
    out_dt = n_sub * dt
    samples = math.ceil(duration / out_dt - 1e-9) + 1
    steps = math.ceil(duration / dt - 1e-9)
    plan = RunPlan(dt, duration, out_dt, steps, samples, samples * (1 + n_signals)
                   * _BYTES_PER_VALUE)
    hint = f"; pass {force_option} to run it" if force_option else ""
    if not force:
        if steps > MAX_STEPS:
            raise InputError(
                f"{duration_field}/{dt_field}",
                f"{duration:g} s / {dt:g} s",
                f"at most {MAX_STEPS:.0e} steps ({plan.describe()}){hint}",
            )
        if plan.bytes_estimate > MAX_OUTPUT_BYTES:
            raise InputError(
                duration_field,
                duration,
                f"outputs within {human_bytes(MAX_OUTPUT_BYTES)} ({plan.describe()}){hint}",
            )
    if plan.bytes_estimate > NOTE_BYTES:
        line = f"ehopt: note: estimated memory for the outputs: {plan.describe()}"
        (note or (lambda text: print(text, file=sys.stderr, flush=True)))(line)
    return plan


def check_scenario_fits(plant, scenario, field: str = "scenario.amplitude") -> None:
    """Refuse a reference amplitude at or beyond the plant's stroke (chamber volume <= 0).

    Raises
    ------
    InputError
        If ``scenario.amplitude >= plant.max_stroke``.
    """
    stroke = plant.max_stroke
    if scenario.amplitude >= stroke:
        raise InputError(
            field,
            scenario.amplitude,
            f"an amplitude below the plant's stroke {stroke:g} m (min(volume_1, volume_2) / "
            "area, where a chamber volume reaches zero)",
        )
