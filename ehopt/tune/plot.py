"""Figure of a tuning run: objective and constraint violation per solver iteration, and for a
robust run the outer rounds (working-set size, worst plant found) beside them."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

__all__ = ["plot_iterations", "plot_robust"]


def _iterations(outcome, ax1, ax2) -> None:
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


def plot_iterations(outcome):
    """Objective (normalised to the start) and violation against the iteration, per outer run."""
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    _iterations(outcome, ax1, ax2)
    method = outcome.solver.get("method", "")
    ax1.set_title(f"ehopt tune --method {method}: {outcome.problem.controller}, "
                  f"bound {1e6 * outcome.problem.bound:.3g} um")
    fig.tight_layout()
    return fig


def plot_robust(robust):
    """Left: the last round's solver iterations; right: per outer round, the working-set size
    and the worst plant's max |e1| the analysis found (and the worst over the working set)."""
    fig, axes = plt.subplots(2, 2, figsize=(11, 5.5))
    _iterations(robust.outcome, axes[0, 0], axes[1, 0])
    axes[0, 0].set_title("last round: solver iterations", fontsize=9)
    rounds = [r for r in robust.rounds if r.get("feasible")]
    xs = [r["round"] + 1 for r in rounds]
    ax1, ax2 = axes[0, 1], axes[1, 1]
    ax1.plot(xs, [r["working_set_size"] for r in rounds], "o-")
    ax1.set_ylabel("working-set size")
    ax1.set_title(f"robust tune: {robust.outcome.problem.controller}", fontsize=9)
    worst = [1e3 * max(v["max_abs_error_m"] for v in r["worst"]["scenarios"].values())
             for r in rounds]
    if xs:
        ax2.semilogy(xs, worst, "o-", color="C3", label="worst plant found (analysis)")
        ax2.semilogy(xs, [1e3 * r["simulated_max_abs_error_m"] for r in rounds], "s--",
                     color="C0", label="worst over the working set")
    ax2.axhline(1e3 * robust.outcome.problem.bound, color="0.4", ls=":", label="--bound")
    ax2.set_ylabel("max |e1| [mm]")
    ax2.set_xlabel("outer round")
    ax2.legend(fontsize=8)
    fig.tight_layout()
    return fig
