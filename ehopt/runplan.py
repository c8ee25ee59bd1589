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

**The cost model** (:func:`plan_job`): a run costs :data:`RUN_COST_S` plus its steps times
:data:`STEP_COST_S` of its engine and cost class (:func:`run_seconds`); a job's runs are
divided among its workers, plus a stated fixed part; its memory is what it keeps per run. A
job estimated above :data:`MAX_JOB_SECONDS` or :data:`MAX_JOB_BYTES` is refused unless
``force``, in one line with the estimate (``ehopt montecarlo``, ``reproduce``, ``report``).
The constants are measured by ``benchmarks/bench_cost.py`` (after compiling). ``ehopt
identify`` counts IPOPT iterations instead of runs (:data:`IDENTIFY_ITER_S`,
:data:`IDENTIFY_ROW_STEP_S`, ... ; :mod:`ehopt.identify.cost`), measured by the same benchmark.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass

from .errors import InputError
from .sim.checks import positive

__all__ = [
    "DT_FLOOR_S",
    "MAX_STEPS",
    "MAX_OUTPUT_BYTES",
    "NOTE_BYTES",
    "RunPlan",
    "plan_run",
    "check_scenario_fits",
    "human_bytes",
    "human_seconds",
    "STEP_COST_S",
    "MAX_JOB_SECONDS",
    "MAX_JOB_BYTES",
    "JobPlan",
    "RUN_COST_S",
    "cost_class",
    "run_seconds",
    "plan_job",
    "IDENTIFY_ITER_S",
    "IDENTIFY_ROW_STEP_S",
    "IDENTIFY_ROW_S",
    "IDENTIFY_FIXED_S",
    "IDENTIFY_BYTES_PER_ROW",
    "IDENTIFY_BYTES_PER_CELL",
    "DESIGN_ROW_S",
    "DESIGN_BYTES_PER_ROW",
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


MAX_JOB_SECONDS = 3600.0
"""Estimated run time of a job [s] (simulation, all workers together) without ``--force``."""
MAX_JOB_BYTES = MAX_OUTPUT_BYTES
"""Estimated memory of a job [bytes] without ``--force``."""
STEP_COST_S = {
    ("pid", "ideal", "single"): 1.2e-5,
    ("pid", "ideal", "batch"): 3.2e-7,
    ("pid", "rig", "single"): 1.2e-5,
    ("pid", "rig", "batch"): 1.4e-6,
    ("rbf", "ideal", "single"): 1.4e-5,
    ("rbf", "ideal", "batch"): 2.6e-6,
    ("rbf", "rig", "single"): 1.4e-5,
    ("rbf", "rig", "batch"): 2.6e-6,
}
"""Wall time per simulated integration step per run [s], by (cost class, loop, engine): the
5-state PID or the 61-state RBF laws; the ideal loop or the rig's sampled loop; one run through
``Simulator`` or one lane of a 64-run ``BatchSimulator`` batch. Compiling is not included.
Measured by ``benchmarks/bench_cost.py`` on the project's 2-core machine while six sessions
shared it (load 8-9; docs/outputs.md, "Cost model"), rounded up; where a rig figure came out
below the ideal loop's (noise), the ideal one is used."""
RUN_COST_S = {
    ("pid", "ideal", "single"): 0.13,
    ("pid", "ideal", "batch"): 0.004,
    ("pid", "rig", "single"): 0.13,
    ("pid", "rig", "batch"): 0.004,
    ("rbf", "ideal", "single"): 0.17,
    ("rbf", "ideal", "batch"): 0.004,
    ("rbf", "rig", "single"): 0.17,
    ("rbf", "rig", "batch"): 0.004,
}
"""Fixed wall time of one run [s] besides its steps (packing, chunk calls, checks; issue 17
point 2), same keys and source as :data:`STEP_COST_S`."""


IDENTIFY_ITER_S = 0.25
"""Fixed wall time of one IPOPT iteration of ``ehopt identify`` [s] (callbacks, the sparse
KKT solve), besides :data:`IDENTIFY_ROW_STEP_S` per RK4 step of the log rows it covers."""
IDENTIFY_ROW_STEP_S = 1.1e-4
"""Wall time per RK4 step of a log row per IPOPT iteration [s]: the rows' values, sensitivities
and Gauss-Newton blocks, line-search trials included. The largest of the measurements (rig
logs, second-order valve, all nine default fields: 15 states and parameters; fewer cost no
more), two runs: IPOPT held at 15 iterations gave 2.6e-5 and 4.0e-5 s plus 0.19 and 0.24 s
per iteration; the real command's fits of 2 s and 8 s logs 8.4e-5 and 1.0e-4 s."""
IDENTIFY_ROW_S = 3e-3
"""Wall time per log row spent once besides the iterations [s]: reading the CSV, building the
problem, the covariance and the outputs, the plot (measured 2.7e-3 and 7.4e-4 s)."""
IDENTIFY_FIXED_S = 20.0
"""Wall time of a fit besides its rows and iterations [s]: imports, plotting set-up (measured
4.7 and 18.6 s)."""
IDENTIFY_BYTES_PER_ROW = 3200.0
"""Peak memory of a fit per log row [bytes] at ``--segment 50`` (CSV read, arrays, blocks,
IPOPT; measured 3.1e3 and 3.0e3), the interpreter's ~140 MB not counted."""
IDENTIFY_BYTES_PER_CELL = 110.0
"""Peak memory of reading a CSV log per cell [bytes] (Python strings before the array; 102)."""
DESIGN_ROW_S = 1.4e-4
"""Wall time of ``ehopt identify --design-input`` per command sample [s] (up to 8 open-loop
simulations, the CSV and the plot; measured 1.1e-4 and 1.37e-4)."""
DESIGN_BYTES_PER_ROW = 800.0
"""Peak memory of ``--design-input`` per command sample [bytes] (the multisine's components;
measured 755 and 773). The IDENTIFY_* and DESIGN_* figures come from two runs of
``benchmarks/bench_cost.py --identify-only`` on the shared 2-core machine at load 8-11 (five
sessions), rounded up, as the others."""


def run_seconds(controller: str, rig: bool, engine: str, steps: int) -> float:
    """Estimated wall time of one run of ``steps`` integration steps [s], compiling excluded."""
    key = cost_class(controller, rig, engine)
    return RUN_COST_S[key] + steps * STEP_COST_S[key]


def cost_class(controller: str, rig: bool, engine: str) -> tuple[str, str, str]:
    """The :data:`STEP_COST_S` key of a controller name, a rig flag and ``single``/``batch``."""
    return ("pid" if controller == "pid" else "rbf", "rig" if rig else "ideal", engine)


def human_seconds(s: float) -> str:
    """``3.2 h``-style duration."""
    for unit, size, least in (("days", 86400.0, 2), ("h", 3600.0, 1), ("min", 60.0, 2)):
        if s >= least * size:
            return f"{s / size:.3g} {unit}"
    return f"{s:.3g} s"


@dataclass(frozen=True)
class JobPlan:
    """What a job of many runs will take (:func:`plan_job`).

    Attributes
    ----------
    runs, steps : int
        Simulations, and integration steps of all of them together.
    seconds : float
        Estimated wall time [s] with ``workers`` workers, compiling excluded.
    bytes_estimate : float
        Estimated memory [bytes].
    workers : int
        Workers the simulation time is divided among.
    """

    runs: int
    steps: int
    seconds: float
    bytes_estimate: float
    workers: int

    def describe(self) -> str:
        return (f"{self.runs:.3g} runs, {self.steps:.3g} steps: ~{human_seconds(self.seconds)} "
                f"on {self.workers} worker{'s' if self.workers != 1 else ''}, "
                f"~{human_bytes(self.bytes_estimate)}")


def plan_job(*, runs: int, steps: int, step_seconds: float, workers: int = 1,
             fixed_s: float = 0.0, bytes_estimate: float = 0.0, force: bool = False,
             field: str, value, detail: str | None = None,
             hint: str = "pass --force to run it") -> JobPlan:
    """Estimate a job and refuse it beyond the budget unless ``force``.

    Parameters
    ----------
    runs, steps : int
        Number of simulations and their integration steps in all.
    step_seconds : float
        Simulation time of all the runs on one worker [s]: the sum of :func:`run_seconds`.
    workers : int
        Workers running in parallel (``step_seconds`` is divided among them).
    fixed_s : float
        Further estimated time [s] (e.g. the verification budgets of ``report``).
    bytes_estimate : float
        Estimated memory [bytes].
    force : bool
        Accept a job above :data:`MAX_JOB_SECONDS` or :data:`MAX_JOB_BYTES`.
    field, value
        The option and value the message names (``--n``, 100000000).
    detail : str, optional
        The estimate as the message gives it (default: :meth:`JobPlan.describe`).
    hint : str
        The message's end (what to shrink, ``--force``).

    Raises
    ------
    InputError
        One line with the estimate and the budget.
    """
    workers = max(1, int(workers))
    seconds = fixed_s + step_seconds / workers
    plan = JobPlan(int(runs), int(steps), seconds, float(bytes_estimate), workers)
    if not force and (seconds > MAX_JOB_SECONDS or bytes_estimate > MAX_JOB_BYTES):
        raise InputError(field, value, f"a job within {human_seconds(MAX_JOB_SECONDS)} and "
                         f"{human_bytes(MAX_JOB_BYTES)} (estimated "
                         f"{plan.describe() if detail is None else detail}); {hint}")
    return plan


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
    dt = positive(dt_field, dt)
    duration = positive(duration_field, duration)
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
