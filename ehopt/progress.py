"""Progress on standard error: a bar on a terminal for runs longer than ~1 s; off a terminal
(a log, CI, a pipe) one status line every ``interval`` seconds (30 s by default) on long jobs."""

from __future__ import annotations

import sys
import time

__all__ = ["Progress", "STATUS_INTERVAL_S"]

STATUS_INTERVAL_S = 30.0
"""Seconds between status lines off a terminal; a job shorter than this prints none."""


class Progress:
    """Progress of ``total`` units of work, drawn on stderr.

    On a terminal the bar appears only once the work is predicted to last more than
    ``min_seconds``, so short runs print nothing. Off a terminal a line
    ``LABEL: 42.0 % (420 of 1000), 31 s elapsed, eta 43 s`` is written every ``interval``
    seconds, the first after ``interval`` seconds, and a last one when the job closes.
    """

    def __init__(
        self,
        total: float,
        label: str = "",
        *,
        enabled: bool = True,
        min_seconds: float = 1.0,
        interval: float = STATUS_INTERVAL_S,
        stream=None,
        clock=time.perf_counter,
    ):
        self.total = float(total) if total else 1.0
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.min_seconds = min_seconds
        self.interval = interval
        self.clock = clock
        self.start = clock()
        self.shown = False
        self.lines = 0
        self.done = 0.0

    def update(self, done: float) -> None:
        """Report that ``done`` units of ``total`` are complete."""
        if not self.enabled or done <= 0:
            return
        self.done = done
        elapsed = self.clock() - self.start
        predicted = elapsed * self.total / done
        eta = max(predicted - elapsed, 0.0)
        frac = min(done / self.total, 1.0)
        if not self.tty:
            if elapsed >= (self.lines + 1) * self.interval:
                self.lines = int(elapsed // self.interval)
                self._status(frac, done, elapsed, f"eta {eta:.0f} s")
            return
        if not self.shown and predicted < self.min_seconds:
            return
        self.shown = True
        width = 30
        bar = "#" * int(frac * width) + "-" * (width - int(frac * width))
        self.stream.write(f"\r{self.label} [{bar}] {100 * frac:5.1f}%  eta {eta:5.1f} s")
        self.stream.flush()

    def _status(self, frac: float, done: float, elapsed: float, tail: str) -> None:
        self.stream.write(f"{self.label}: {100 * frac:.1f} % ({done:.6g} of {self.total:.6g}), "
                          f"{elapsed:.0f} s elapsed, {tail}\n")
        self.stream.flush()

    def close(self) -> None:
        """Finish the line if a bar was drawn; off a terminal, a last line if any was written."""
        if self.shown:
            self.stream.write("\n")
            self.stream.flush()
        elif self.lines and self.enabled:
            self._status(min(self.done / self.total, 1.0), self.done, self.clock() - self.start,
                         "done")
