"""What ``ehopt identify --out DIR`` writes, as one set (:class:`ehopt.outputs.ResultFolder`).

``params.toml`` (read by every ``--params``), ``spread.toml`` (read by ``montecarlo
--spread-file``), ``identify.json`` (:meth:`IdentifyResult.to_json` plus provenance) and
``identify.png`` (measured against re-simulated signals, and the residuals).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..outputs import ResultFolder, provenance, write_json
from ..records import atomic_write_text
from .model import CHANNELS

__all__ = ["write_result", "plot_fit", "FILES"]

FILES = ("params.toml", "spread.toml", "identify.json", "identify.png")


def plot_fit(result, max_logs: int = 3):
    """Figure: per log, position and pressures measured and re-simulated, and the residuals."""
    from ..plotting import plt  # matplotlib only here (0.3 s to import)

    logs = result.problem.logs[:max_logs]
    fig, axes = plt.subplots(4, len(logs), figsize=(6.5 * len(logs), 9), sharex="col",
                             squeeze=False)
    for j, (log, traj) in enumerate(zip(logs, result.trajectories)):
        t = log.t
        ax = axes[0, j]
        ax.plot(t, 1e3 * log.channels["y"], lw=0.8, label="measured")
        ax.plot(t, 1e3 * traj[0], lw=0.8, ls="--", label="model")
        ax.set_ylabel("y [mm]")
        ax.set_title(Path(log.name).name, fontsize=9)
        ax.legend(fontsize=8, frameon=False)
        ax = axes[1, j]
        for c, name in ((2, "p1"), (3, "p2")):
            if name in log.channels:
                ax.plot(t, 1e-6 * log.channels[name], lw=0.6, label=f"{name} measured")
                ax.plot(t, 1e-6 * traj[c], lw=0.8, ls="--", label=f"{name} model")
        ax.set_ylabel("pressure [MPa]")
        ax.legend(fontsize=8, frameon=False, ncol=2)
        ax = axes[2, j]
        ax.plot(t, 1e6 * (log.channels["y"] - traj[0]), lw=0.5)
        ax.set_ylabel("y residual [um]")
        ax = axes[3, j]
        for c, name in ((2, "p1"), (3, "p2")):
            if name in log.channels:
                ax.plot(t, 1e-3 * (log.channels[name] - traj[c]), lw=0.4, label=name)
        ax.set_ylabel("pressure residual [kPa]")
        ax.set_xlabel("t [s]")
        ax.legend(fontsize=8, frameon=False)
    fig.tight_layout()
    return fig


def write_result(result, out, *, command_args: dict | None = None) -> dict:
    """Write the four files into ``out`` as one set; return the JSON written."""
    from ..plotting import save_figure

    data = result.to_json()
    data["provenance"] = provenance(plant=result.plant, rig=result.rig.to_dict(),
                                    start=result.start.source, **(command_args or {}))
    data["files"] = list(FILES)
    with ResultFolder(out, "identify") as tmp:
        atomic_write_text(tmp / "params.toml", result.params_toml())
        atomic_write_text(tmp / "spread.toml", result.spread_toml())
        write_json(tmp / "identify.json", data)
        save_figure(plot_fit(result), tmp / "identify.png")
    return data


def channel_rms(result) -> dict:
    """Residual RMS per channel over all logs [channel unit]."""
    out = {}
    for name in CHANNELS:
        vals = [r[name] for r in result.residual_rms if name in r]
        if vals:
            out[name] = float(np.sqrt(np.mean(np.square(vals))))
    return out
