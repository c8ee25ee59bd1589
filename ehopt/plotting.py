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

__all__ = ["plot_tracking", "plot_eso", "save_figure"]


def save_figure(fig, path: str | os.PathLike, dpi: int = 120) -> Path:
    """Save a matplotlib figure as PNG atomically and close it."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())
    return Path(path)


def plot_tracking(result: SimulationResult, title: str | None = None):
    """Reference and position (top) and tracking error in mm (bottom), like the paper's Fig. 5."""
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    t = result.t
    ax1.plot(t, 1e3 * result["x1d"], "k--", lw=1.2, label="reference $x_{1d}$")
    ax1.plot(t, 1e3 * result["y"], "r", lw=0.9, label="position $y$")
    ax1.set_ylabel("position [mm]")
    ax1.legend(loc="upper right")
    ax1.grid(alpha=0.3)
    ax2.plot(t, 1e3 * result["error"], "b", lw=0.8)
    ax2.set_ylabel("error $y - x_{1d}$ [mm]")
    ax2.set_xlabel("time [s]")
    ax2.grid(alpha=0.3)
    info = result.info
    m = result.metrics
    ax1.set_title(
        title
        or f"{info.get('controller', '')} / {info.get('scenario', '')}: "
        f"max |e| = {1e3 * m.get('max_abs_error_m', float('nan')):.4g} mm"
    )
    fig.tight_layout()
    return fig


def plot_eso(result: SimulationResult, title: str | None = None):
    """Disturbance and its ESO estimate in N (top), observation error (bottom), like Fig. 7."""
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    t = result.t
    err = result["eso_error_N"]
    ax1.plot(t, result["disturbance_N"] / 1e3, "k--", lw=1.2, label="disturbance $m\\,d_1$")
    ax1.plot(
        t, result["disturbance_estimate_N"] / 1e3, "r", lw=0.9, label="ESO estimate $m\\,\\hat d_1$"
    )
    ax1.set_ylabel("force [kN]")
    ax1.legend(loc="upper left")
    ax1.grid(alpha=0.3)
    ax2.plot(t, err, "b", lw=0.8)
    ax2.set_ylabel("observation error [N]")
    ax2.set_xlabel("time [s]")
    ax2.grid(alpha=0.3)
    info = result.info
    ax1.set_title(
        title
        or f"ESO ({info.get('controller', '')} / {info.get('scenario', '')}): "
        f"max |error| = {np.max(np.abs(err)):.4g} N"
    )
    fig.tight_layout()
    return fig
