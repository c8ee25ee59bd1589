"""Simulation results: arrays, metrics and run information, saved to .npz and .csv."""

from __future__ import annotations

import io
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .outputs import dumps_json
from .records import atomic_write_bytes, atomic_write_text

__all__ = ["SimulationResult", "tracking_metrics"]


def tracking_metrics(
    error: np.ndarray, u: np.ndarray, output_dt: float | None = None
) -> dict[str, float]:
    """``max_abs_error_m``, ``rms_error_m`` and ``max_abs_u`` of recorded signals.

    With ``output_dt`` [s] also ``rms_du_dt``: the RMS of the difference quotient of the recorded
    u over the output interval [V/s], the control activity (valve wear, noise passed to the valve).
    """
    if error.size == 0:
        out = {
            "max_abs_error_m": float("nan"),
            "rms_error_m": float("nan"),
            "max_abs_u": float("nan"),
        }
    else:
        out = {
            "max_abs_error_m": float(np.max(np.abs(error))),
            "rms_error_m": float(np.sqrt(np.mean(error**2))),
            "max_abs_u": float(np.max(np.abs(u))),
        }
    if output_dt is not None:
        du = np.diff(u) / output_dt
        out["rms_du_dt"] = float(np.sqrt(np.mean(du**2))) if du.size else float("nan")
    return out


@dataclass
class SimulationResult:
    """Outcome of one simulation.

    Attributes
    ----------
    status : str
        ``"ok"``, or ``"failed"`` when the run stopped early (see ``message``).
    message : str
        What happened, in one line; names the time of a failure.
    t : ndarray, shape (n,)
        Output times [s], including t = 0.
    states : ndarray, shape (n, n_states)
        States at the output times (names in ``state_names``).
    outputs : ndarray, shape (n, n_outputs)
        Recorded signals (names in ``output_names``).
    metrics : dict
        ``max_abs_error_m``, ``rms_error_m``, ``max_abs_u`` and controller-specific figures.
    info : dict
        Scenario, controller, method, dt, steps, wall_s, compile_s, backend, ...
    """

    status: str
    message: str
    t: np.ndarray
    states: np.ndarray
    outputs: np.ndarray
    state_names: tuple[str, ...]
    output_names: tuple[str, ...]
    metrics: dict = field(default_factory=dict)
    info: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def __getitem__(self, name: str) -> np.ndarray:
        """A state or output signal by name."""
        if name == "t":
            return self.t
        if name in self.state_names:
            return self.states[:, self.state_names.index(name)]
        if name in self.output_names:
            return self.outputs[:, self.output_names.index(name)]
        raise KeyError(
            f"{name!r} is not a signal; signals: t, "
            f"{', '.join(self.state_names + self.output_names)}"
        )

    def summary(self) -> dict:
        """JSON-ready summary: info, metrics, status and message."""
        return {**self.info, **self.metrics, "status": self.status, "message": self.message}

    def _columns(self) -> tuple[list[str], np.ndarray]:
        names = ["t", *self.state_names, *self.output_names]
        return names, np.column_stack([self.t, self.states, self.outputs])

    def save_npz(self, path: str | os.PathLike) -> Path:
        """Write all signals, names and the JSON summary to a compressed .npz file (atomically)."""
        buf = io.BytesIO()
        np.savez_compressed(
            buf,
            t=self.t,
            states=self.states,
            outputs=self.outputs,
            state_names=np.array(self.state_names),
            output_names=np.array(self.output_names),
            status=np.array(self.status),
            message=np.array(self.message),
            # standard JSON: NaN/inf become null (other parsers reject bare NaN)
            metrics=np.array(dumps_json(self.metrics)),
            info=np.array(dumps_json(self.info)),
        )
        atomic_write_bytes(path, buf.getvalue())
        return Path(path)

    def save_csv(self, path: str | os.PathLike) -> Path:
        """Write all signals as a CSV table with a header row (atomically)."""
        names, data = self._columns()
        buf = io.StringIO()
        np.savetxt(buf, data, delimiter=",", header=",".join(names), comments="", fmt="%.10g")
        atomic_write_text(path, buf.getvalue())
        return Path(path)

    @classmethod
    def load_npz(cls, path: str | os.PathLike) -> SimulationResult:
        """Read a result written by :meth:`save_npz`."""
        with np.load(path, allow_pickle=False) as data:
            return cls(
                str(data["status"]),
                str(data["message"]),
                data["t"],
                data["states"],
                data["outputs"],
                tuple(str(s) for s in data["state_names"]),
                tuple(str(s) for s in data["output_names"]),
                json.loads(str(data["metrics"])),
                json.loads(str(data["info"])),
            )

