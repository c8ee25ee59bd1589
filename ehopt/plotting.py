"""Figures in the style of the paper (tracking and error, observer performance)."""

from __future__ import annotations

import io
import os
from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from .records import atomic_write_bytes  # noqa: E402
from .results import SimulationResult  # noqa: E402

__all__ = ["plot_tracking", "plot_eso", "save_figure", "error_scale"]


def save_figure(fig, path: str | os.PathLike, dpi: int = 120) -> Path:
    """Save a matplotlib figure as PNG atomically and close it."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())
    return Path(path)


def error_scale(error_m: np.ndarray) -> tuple[float, str]:
    """Factor and unit for plotting an error: um when it stays sub-millimetre, else mm."""
    finite = np.abs(error_m[np.isfinite(error_m)])
    peak = float(finite.max()) if finite.size else 0.0
    return (1e6, "um") if peak < 1e-3 else (1e3, "mm")


def _legend_above(ax, ncol: int = 2) -> None:
    """Legend in a row above the axes, so it never hides a curve."""
    ax.legend(loc="lower left", bbox_to_anchor=(0.0, 1.0), ncol=ncol, frameon=False, fontsize=9,
              borderaxespad=0.2)


def _title(fig, result: SimulationResult, what: str, title: str | None) -> None:
    info = result.info
    label = f"{info.get('controller', '')} / {info.get('scenario', '')}"
    fig.suptitle(title or f"{label}: {what}", fontsize=11)


def plot_tracking(result: SimulationResult, title: str | None = None):
    """Reference and position (top) and tracking error (bottom), like the paper's Fig. 5.

    The error is in um when it stays below 1 mm (the RBFSMESO laws), else in mm.
    """
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    t = result.t
    ax1.plot(t, 1e3 * result["x1d"], "k--", lw=1.2, label="reference $x_{1d}$")
    ax1.plot(t, 1e3 * result["y"], "r", lw=0.9, label="position $y$")
    ax1.set_ylabel("position [mm]")
    _legend_above(ax1)
    ax1.grid(alpha=0.3)
    err = result["error"]
    factor, unit = error_scale(err)
    ax2.plot(t, factor * err, "b", lw=0.8)
    ax2.set_ylabel(f"error $y - x_{{1d}}$ [{unit}]")
    ax2.set_xlabel("time [s]")
    ax2.grid(alpha=0.3)
    m = result.metrics.get("max_abs_error_m", float("nan"))
    _title(fig, result, f"max |e| = {factor * m:.4g} {unit}", title)
    fig.tight_layout()
    return fig


def plot_eso(result: SimulationResult, title: str | None = None):
    """Disturbance and its ESO estimate in kN (top), observation error in N (bottom), Fig. 7."""
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    t = result.t
    err = result["eso_error_N"]
    ax1.plot(t, result["disturbance_N"] / 1e3, "k--", lw=1.2, label="disturbance $m\\,d_1$")
    ax1.plot(
        t, result["disturbance_estimate_N"] / 1e3, "r", lw=0.9, label="ESO estimate $m\\,\\hat d_1$"
    )
    ax1.set_ylabel("force [kN]")
    _legend_above(ax1)
    ax1.grid(alpha=0.3)
    ax2.plot(t, err, "b", lw=0.8)
    ax2.set_ylabel("observation error [N]")
    ax2.set_xlabel("time [s]")
    ax2.grid(alpha=0.3)
    _title(fig, result, f"ESO, max |error| = {np.max(np.abs(err)):.4g} N", title)
    fig.tight_layout()
    return fig
