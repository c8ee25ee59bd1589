"""A time budget for the whole check of a claim, parsing included (issue 14 point 6).

``--max-seconds`` (or the claim's ``[budget] max_seconds``) bounds everything
:func:`~ehopt.verify.check.verify_claim` does: parsing and building the claim, sampling, the
search and the branch-and-bound. :func:`deadline` sets it for a block (a context variable, so
nothing global is mutated); long loops call :func:`check`, which raises :class:`BudgetExhausted`
once it has passed. Each single step between two checks is itself bounded by the parser's limits
(docs/verification.md, "Parser limits"), so a check is never far away.
"""

from __future__ import annotations

import contextvars
import time
from contextlib import contextmanager

__all__ = ["BudgetExhausted", "deadline", "check", "remaining"]

_DEADLINE: contextvars.ContextVar[float | None] = contextvars.ContextVar("ehopt_deadline",
                                                                        default=None)


class BudgetExhausted(Exception):
    """The time budget ran out; ``where`` says during what."""

    def __init__(self, where: str):
        super().__init__(where)
        self.where = where


@contextmanager
def deadline(seconds: float | None):
    """Bound the block by ``seconds`` from now (None: no bound; an outer bound stays)."""
    if seconds is None:
        yield
        return
    end = time.perf_counter() + float(seconds)
    outer = _DEADLINE.get()
    token = _DEADLINE.set(end if outer is None else min(end, outer))
    try:
        yield
    finally:
        _DEADLINE.reset(token)


def check(where: str) -> None:
    """Raise :class:`BudgetExhausted` if the deadline has passed."""
    end = _DEADLINE.get()
    if end is not None and time.perf_counter() > end:
        raise BudgetExhausted(where)


def remaining() -> float | None:
    """Seconds left (None without a deadline)."""
    end = _DEADLINE.get()
    return None if end is None else end - time.perf_counter()
