"""Figure of a tuning run: objective and constraint violation per solver iteration."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

__all__ = ["plot_iterations"]


def plot_iterations(outcome):
    """Objective (normalised to the start) and violation against the iteration, per outer run."""
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    hist = outcome.history
    xs = list(range(len(hist)))
    ax1.plot(xs, [h["objective"] for h in hist], "o-", ms=3)
    ax1.set_ylabel(f"objective ({outcome.problem.objective}, start = 1)")
    ax2.semilogy(xs, [max(h["violation"], 1e-12) for h in hist], "o-", ms=3, color="C3")
    ax2.set_ylabel("constraint violation")
    ax2.set_xlabel("iteration (all outer runs)")
    for k in range(1, len(outcome.outer)):
        first = next((i for i, h in enumerate(hist) if h.get("outer") == k), None)
        if first is not None:
            for ax in (ax1, ax2):
                ax.axvline(first, color="0.6", ls="--", lw=0.8)
    method = outcome.solver.get("method", "")
    ax1.set_title(f"ehopt tune --method {method}: {outcome.problem.controller}, "
                  f"bound {1e6 * outcome.problem.bound:.3g} um")
    fig.tight_layout()
    return fig
