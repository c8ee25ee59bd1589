"""A minimal progress bar on standard error, shown only on a terminal for runs longer than ~1 s."""

from __future__ import annotations

import sys
import time

__all__ = ["Progress"]


class Progress:
    """Progress of ``total`` units of work, drawn on stderr when it is a terminal.

    The bar appears only once the work is predicted to last more than ``min_seconds``, so short
    runs print nothing.
    """

    def __init__(
        self,
        total: float,
        label: str = "",
        *,
        enabled: bool = True,
        min_seconds: float = 1.0,
        stream=None,
    ):
        self.total = float(total) if total else 1.0
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled and hasattr(self.stream, "isatty") and self.stream.isatty()
        self.min_seconds = min_seconds
        self.start = time.perf_counter()
        self.shown = False

    def update(self, done: float) -> None:
        """Report that ``done`` units of ``total`` are complete."""
        if not self.enabled or done <= 0:
            return
        elapsed = time.perf_counter() - self.start
        predicted = elapsed * self.total / done
        if not self.shown and predicted < self.min_seconds:
            return
        self.shown = True
        frac = min(done / self.total, 1.0)
        width = 30
        bar = "#" * int(frac * width) + "-" * (width - int(frac * width))
        eta = max(predicted - elapsed, 0.0)
        self.stream.write(f"\r{self.label} [{bar}] {100 * frac:5.1f}%  eta {eta:5.1f} s")
        self.stream.flush()

    def close(self) -> None:
        """Finish the line if a bar was drawn."""
        if self.shown:
            self.stream.write("\n")
            self.stream.flush()
