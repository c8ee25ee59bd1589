"""What ``ehopt identify`` will cost, estimated before anything is read, built or compiled.

The cost model of :mod:`ehopt.runplan` (issue 17 point 8), for a least-squares fit:

* **time**: a fit is at most :data:`PASSES` IPOPT passes over the whole logs (the node states
  alone, then everything, then the refit with the residuals' noise levels) and, for logs of
  :data:`~ehopt.identify.fit.WINDOWS` three times over or longer, two more over their windows,
  each at most ``--max-iter`` iterations. One iteration costs :data:`~ehopt.runplan.IDENTIFY_ITER_S`
  plus :data:`~ehopt.runplan.IDENTIFY_ROW_STEP_S` per RK4 step of the rows it covers (rows times
  command parts times RK4 steps per part); once, :data:`~ehopt.runplan.IDENTIFY_ROW_S` per row
  (reading, building, covariance, outputs) and :data:`~ehopt.runplan.IDENTIFY_FIXED_S`. The
  estimate is a **bound**: every pass at ``--max-iter`` (fits stop well before: 16 iterations
  in all for the 8 s log of ``benchmarks/bench_cost.py``, 121 for the 20 s logs of
  ``studies/identify_rig.py``); compiling (once per model structure, cached) is not counted.
* **memory**: :data:`~ehopt.runplan.IDENTIFY_BYTES_PER_ROW` per row (measured at ``--segment
  50``, scaled by 50 / K for shorter segments as if all of it were per segment) plus, for a
  CSV, :data:`~ehopt.runplan.IDENTIFY_BYTES_PER_CELL` per cell while it is read.

:func:`check_files` applies it to the files' row counts (newlines of a CSV, array headers of an
NPZ: nothing is parsed) with one RK4 step per row, a lower bound, so a huge log is refused in
a moment; :func:`check_logs` to the loaded logs with their exact steps, before the problem is
built. :func:`check_design` does the same for ``--design-input``. :class:`FitStatus` is the
status line of a running fit (IPOPT's iteration callback).
"""

from __future__ import annotations

import os
import sys
import time
import zipfile
from dataclasses import dataclass
from pathlib import Path

from .. import runplan
from ..runplan import human_bytes, human_seconds, plan_job

__all__ = ["PASSES", "WINDOW_PASSES", "FitCost", "fit_cost", "check_files", "check_logs",
           "check_design", "file_rows", "FitStatus", "STATUS_ENV"]

PASSES = 3
"""IPOPT passes over the whole logs at most (states, all, refit)."""
WINDOW_PASSES = 2
"""IPOPT passes over the windows of a long log (states, all)."""
DESIGN_SIMULATIONS = 8
"""Open-loop simulations of ``--design-input`` at most (amplitude search; in DESIGN_ROW_S)."""
STATUS_ENV = "EHOPT_STATUS_INTERVAL_S"
"""For tests only: seconds between the status lines of a fit off a terminal (default
:data:`ehopt.progress.STATUS_INTERVAL_S`, 30 s)."""
_SEGMENT_REF = 50


@dataclass(frozen=True)
class FitCost:
    """The estimate of a fit (:func:`fit_cost`); seconds and iterations are bounds."""

    rows: int
    row_steps: int
    iterations: int
    iteration_s: float
    seconds: float
    bytes_estimate: float

    def describe(self) -> str:
        return (f"at most {self.iterations} IPOPT iterations x <= {self.iteration_s:.3g} s "
                f"({self.rows:.3g} log rows, {self.row_steps:.3g} RK4 steps each iteration): "
                f"<= ~{human_seconds(self.seconds)}, ~{human_bytes(self.bytes_estimate)}")


def _iteration_s(row_steps: float) -> float:
    return runplan.IDENTIFY_ITER_S + row_steps * runplan.IDENTIFY_ROW_STEP_S


def fit_cost(logs, *, segment: int, max_iter: int) -> FitCost:
    """Bound of a fit's time and estimate of its memory.

    Parameters
    ----------
    logs : list of (rows, steps_per_row, window_rows, cells)
        Per log: measurement rows, RK4 steps per row (command parts times steps per part),
        rows of its windows (0: fitted in one stage), CSV cells read (0 for arrays).
    segment, max_iter : int
        ``--segment`` and ``--max-iter``.
    """
    rows = sum(r for r, _, _, _ in logs)
    steps = sum(r * s for r, s, _, _ in logs)
    window_steps = sum(w * s for _, s, w, _ in logs)
    whole = _iteration_s(steps)
    seconds = (PASSES * max_iter * whole + rows * runplan.IDENTIFY_ROW_S
               + runplan.IDENTIFY_FIXED_S)
    iterations = PASSES * max_iter
    if window_steps:
        seconds += WINDOW_PASSES * max_iter * _iteration_s(window_steps)
        iterations += WINDOW_PASSES * max_iter
    per_row = runplan.IDENTIFY_BYTES_PER_ROW * max(1.0, _SEGMENT_REF / max(segment, 1))
    memory = rows * per_row + max((c for *_, c in logs), default=0) * \
        runplan.IDENTIFY_BYTES_PER_CELL
    return FitCost(int(rows), int(steps), iterations, whole, seconds, memory)


def _check(cost: FitCost, force: bool, rows_known: bool, max_iter: int) -> FitCost:
    what = "log rows" if rows_known else "log rows (from the files)"
    plan_job(runs=1, steps=cost.row_steps, step_seconds=cost.seconds,
             bytes_estimate=cost.bytes_estimate, force=force, field="LOG/--max-iter",
             value=f"{cost.rows} {what} / {max_iter}", detail=cost.describe(),
             hint="shorten or split the logs, or lower --max-iter; or pass --force to run it")
    return cost


def file_rows(path) -> tuple[int, int] | None:
    """(data rows, columns) of a log file without parsing it, or None if it cannot be told
    (then :func:`check_logs` decides after reading). CSV: newlines counted in binary chunks,
    the header excluded; NPZ: the ``t`` (or ``ehopt simulate``'s ``states``) array's header."""
    path = Path(path)
    try:
        if path.suffix.lower() == ".npz":
            import numpy as np

            with zipfile.ZipFile(path) as z:
                names = {n[:-4] for n in z.namelist() if n.endswith(".npy")}
                key = "t" if "t" in names else "states" if "states" in names else None
                if key is None:
                    return None
                with z.open(key + ".npy") as fh:
                    fmt = np.lib.format
                    read = (fmt.read_array_header_1_0 if fmt.read_magic(fh) == (1, 0)
                            else fmt.read_array_header_2_0)
                    shape = read(fh)[0]
            return int(shape[0]), len(names)
        lines, last, cols = 0, b"\n", 0
        with open(path, "rb") as fh:
            while chunk := fh.read(1 << 22):
                if not cols:
                    cols = chunk.split(b"\n", 1)[0].count(b",") + 1
                lines += chunk.count(b"\n")
                last = chunk[-1:]
        lines += last != b"\n"
        return max(lines - 1, 0), cols
    except (OSError, ValueError, zipfile.BadZipFile, KeyError):
        return None


def check_files(paths, *, segment: int, max_iter: int, force: bool) -> None:
    """Refuse, before any log is parsed, a fit whose files alone put it over the budget (one
    RK4 step per row and no windows: a lower bound of :func:`check_logs`)."""
    logs = []
    for path in paths:
        found = file_rows(path)
        if found is not None:
            rows, cols = found
            csv = Path(path).suffix.lower() != ".npz"
            logs.append((rows, 1, 0, rows * cols if csv else 0))
    if logs:
        _check(fit_cost(logs, segment=segment, max_iter=max_iter), force, False, max_iter)


def check_logs(logs, paths, *, segment: int, max_iter: int, force: bool) -> FitCost:
    """The estimate of the fit of the loaded ``logs`` (refused beyond the budget unless
    ``force``), before the problem is built or compiled."""
    from .fit import _windows
    from .predict import steps_for

    parts = max(log.u.shape[1] for log in logs)
    step = max(log.step for log in logs)
    per_row = parts * steps_for(step, parts)
    items = []
    for log, path in zip(logs, paths):
        found = file_rows(path) if Path(path).suffix.lower() != ".npz" else None
        cells = found[0] * found[1] if found else 0
        items.append((log.n, per_row, sum(w.n for w in _windows(log)), cells))
    return _check(fit_cost(items, segment=segment, max_iter=max_iter), force, True, max_iter)


def check_design(duration: float, rate: float, *, force: bool):
    """The estimate of ``--design-input`` (refused beyond the budget unless ``force``)."""
    rows = duration * rate + 1
    seconds = rows * runplan.DESIGN_ROW_S
    memory = rows * runplan.DESIGN_BYTES_PER_ROW
    detail = (f"{rows:.3g} command samples: ~{human_seconds(seconds)}, ~{human_bytes(memory)}")
    return plan_job(runs=DESIGN_SIMULATIONS, steps=int(min(rows, 2**62)), step_seconds=seconds,
                    bytes_estimate=memory, force=force, field="--duration/--rate",
                    value=f"{duration:g} s / {rate:g} Hz", detail=detail,
                    hint="shorten --duration or lower --rate; or pass --force to run it")


class FitStatus:
    """IPOPT iteration callback of a fit: off a terminal one line every ``interval`` seconds
    (the first after ``interval``), ``identify: 40 IPOPT iterations (at most 300), objective
    1.2e+04, 31 s elapsed (estimated at most 12.6 min)``; on a terminal the same line drawn in
    place at most once a second. Costs a counter and a clock reading per iteration."""

    def __init__(self, cost: FitCost | None = None, *, interval: float | None = None,
                 stream=None, clock=time.perf_counter):
        from ..progress import STATUS_INTERVAL_S

        if interval is None:
            env = os.environ.get(STATUS_ENV)
            try:
                interval = float(env) if env else STATUS_INTERVAL_S
            except ValueError:
                interval = STATUS_INTERVAL_S
        self.cost, self.stream = cost, stream if stream is not None else sys.stderr
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.interval = 1.0 if self.tty else max(float(interval), 0.0)
        self.clock, self.start = clock, clock()
        self.iterations, self.lines, self.drawn = 0, 0, False

    def __call__(self, objective: float) -> None:
        self.iterations += 1
        elapsed = self.clock() - self.start
        if elapsed < (self.lines + 1) * self.interval:
            return
        self.lines = int(elapsed // self.interval) if self.interval > 0 else self.lines + 1
        bound = f" (at most {self.cost.iterations})" if self.cost else ""
        tail = f" (estimated at most {human_seconds(self.cost.seconds)})" if self.cost else ""
        line = (f"identify: {self.iterations} IPOPT iterations{bound}, objective "
                f"{objective:.4g}, {elapsed:.0f} s elapsed{tail}")
        if self.tty:
            self.stream.write("\r" + line)
            self.drawn = True
        else:
            self.stream.write(line + "\n")
        self.stream.flush()

    def close(self) -> None:
        if self.drawn:
            self.stream.write("\n")
            self.stream.flush()
