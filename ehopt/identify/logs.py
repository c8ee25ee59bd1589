"""Rig logs for identification: reading, mapping ``ehopt simulate`` output, checking.

A log is a table with a header row (CSV) or named arrays (NPZ):

===========  ======  ==========================================================================
column       unit    meaning
===========  ======  ==========================================================================
``t``        s       time of the measurement, strictly increasing, evenly spaced
``u``        V       valve command held (zero-order hold) from ``t[k]`` to ``t[k+1]``
``y``        m       measured rod position
``p1``       Pa      measured pressure of chamber 1 (optional)
``p2``       Pa      measured pressure of chamber 2 (optional)
``v``        m/s     measured rod velocity (optional; rigs rarely have it)
``F_load``   N       external force on the rod, positive along +y (optional; 0 if absent)
===========  ======  ==========================================================================

What ``ehopt simulate --out`` writes is read as such a log (its CSV, with the JSON summary
beside it, or its NPZ): the *measured* columns ``y_measured``, ``p1_measured``,
``p2_measured`` (never the true states), the held command ``u`` and the load (``load`` times
the scenario's ``load_sign``). On the rig those measurements are taken at the controller's
sample instants, one period before the row's time stamp, and the command of every other
controller sample is not recorded at a 1 kHz output rate: :func:`load_log` shifts the time
stamps and interpolates the missing commands (see ``docs/identify.md``).

Every check runs before any work and raises :class:`~ehopt.errors.InputError` naming the file,
the row or the column: missing columns, non-numbers, NaN or infinite values, time not
increasing, gaps, irregular sampling, too short a log, too low a sample rate for the valve, and
units that can be told wrong (positions beyond the stroke, pressures above the supply).
"""

from __future__ import annotations

import csv
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..params import PlantParams

__all__ = ["Log", "load_log", "log_from_arrays", "check_log", "COLUMNS", "REQUIRED",
           "MIN_SAMPLES", "MIN_DURATION", "RATE_FACTOR"]

COLUMNS = {"t": "s", "u": "V", "y": "m", "p1": "Pa", "p2": "Pa", "v": "m/s", "F_load": "N"}
"""Log columns and their units."""
REQUIRED = ("t", "u", "y")
MIN_SAMPLES = 200
"""Fewest rows a log may have."""
MIN_DURATION = 0.2
"""Shortest log [s]: a few oil-column periods and a few valve time constants."""
RATE_FACTOR = 5.0
"""The sample rate must be at least this many times the valve bandwidth and the oil-column
frequency."""
GAP_FACTOR = 1.5
"""A time step larger than this many times the median step is a gap."""
JITTER = 0.05
"""Relative deviation of a time step from the median allowed without calling it a gap."""

_SIM_MAP = {"y": "y_measured", "p1": "p1_measured", "p2": "p2_measured"}


@dataclass(frozen=True)
class Log:
    """One log, in the form the estimator uses (SI units).

    Attributes
    ----------
    name : str
        Where it came from (file name).
    t : ndarray (N,)
        Measurement times [s].
    u : ndarray (N - 1, m)
        Command [V] held over ``m`` equal parts of each interval ``[t[k], t[k+1])`` (m = 1
        for an ordinary log; the controller's samples per row for a mapped rig simulation).
    channels : dict of str to ndarray (N,)
        Measured signals by name (``y`` and any of ``p1``, ``p2``, ``v``).
    force : ndarray (N,)
        External force on the rod along +y at the measurement times [N] (zeros if not logged).
    note : str
        How the file was read (mapping, time shift), for the report.
    """

    name: str
    t: np.ndarray
    u: np.ndarray
    channels: dict
    force: np.ndarray
    note: str = ""

    @property
    def n(self) -> int:
        return len(self.t)

    @property
    def step(self) -> float:
        """Median sample interval [s]."""
        return float(np.median(np.diff(self.t)))

    @property
    def rate(self) -> float:
        """Sample rate [Hz]."""
        return 1.0 / self.step

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0])

    def window(self, start: int, stop: int) -> Log:
        """Rows ``start:stop`` as a log of their own."""
        return Log(self.name, self.t[start:stop], self.u[start:stop - 1],
                   {k: v[start:stop] for k, v in self.channels.items()},
                   self.force[start:stop], self.note)


# -- reading ---------------------------------------------------------------------------------------
def _read_csv(path: Path) -> dict[str, np.ndarray]:
    with open(path, newline="") as fh:
        reader = csv.reader(fh)
        try:
            header = [h.strip() for h in next(reader)]
        except StopIteration:
            raise InputError(str(path), "an empty file", "a CSV log with a header row") from None
        rows = list(reader)
    if not header or all(_is_float(h) for h in header if h):
        raise InputError(str(path), ",".join(header)[:60],
                         "a header row naming the columns (t, u, y, ...)")
    try:
        data = np.array(rows, dtype=float)
    except ValueError:
        data = None
    if data is None or data.ndim != 2 or data.shape[1] != len(header):
        for i, row in enumerate(rows, start=1):
            if len(row) != len(header):
                raise InputError(f"{path}: row {i} (line {i + 1})", f"{len(row)} fields",
                                 f"{len(header)} fields, one per header column")
            for name, cell in zip(header, row):
                if not _is_float(cell):
                    raise InputError(f"{path}: row {i} (line {i + 1}), column {name}", cell,
                                     "a number")
        data = np.zeros((0, len(header)))  # pragma: no cover - one of the above applies
    out = {}
    for k, name in enumerate(header):
        if name not in out:  # ehopt simulate writes 'spool' twice (state and output): first wins
            out[name] = data[:, k] if len(rows) else np.zeros(0)
    return out


def _is_float(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _read_npz(path: Path) -> tuple[dict[str, np.ndarray], dict]:
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: np.asarray(data[k]) for k in data.files}
    except (OSError, ValueError) as exc:
        raise InputError(str(path), type(exc).__name__, f"a readable .npz log ({exc})") from None
    if "states" in arrays and "state_names" in arrays:  # written by ehopt simulate
        cols = {"t": arrays["t"].astype(float)}
        for block, names in (("states", "state_names"), ("outputs", "output_names")):
            for k, name in enumerate(str(s) for s in arrays[names]):
                cols.setdefault(name, arrays[block][:, k].astype(float))
        info = json.loads(str(arrays["info"])) if "info" in arrays else {}
        return cols, info
    out = {}
    for k, v in arrays.items():
        if v.ndim != 1 or not np.issubdtype(v.dtype, np.number):
            raise InputError(f"{path}: {k}", f"an array of shape {v.shape}",
                             "one-dimensional numeric arrays named t, u, y, ...")
        out[k] = v.astype(float)
    return out, {}


def _simulate_info(path: Path, info: dict) -> dict:
    """The JSON summary ``ehopt simulate`` writes beside its CSV (or the NPZ's info)."""
    if info:
        return info
    summary = path.with_suffix(".json")
    if summary.exists():
        try:
            return json.loads(summary.read_text())
        except (OSError, ValueError):
            return {}
    return {}


def _load_sign(info: dict) -> float:
    scenario = (info.get("provenance") or {}).get("scenario") or {}
    sign = scenario.get("load_sign", -1.0)
    return float(sign) if sign in (-1, 1, -1.0, 1.0) else -1.0


def _map_simulation(path: Path, cols: dict, info: dict) -> tuple[dict, np.ndarray | None, str]:
    """Columns of an ``ehopt simulate`` trajectory as log columns (see the module docstring)."""
    info = _simulate_info(path, info)
    sign = _load_sign(info)
    t = cols["t"]
    force = sign * cols["load"] if "load" in cols else None
    if "y_measured" not in cols:  # ideal loop: exact states, continuous command
        out = {"t": t, "y": cols["y"], "p1": cols["p1"], "p2": cols["p2"]}
        u = 0.5 * (cols["u"][:-1] + cols["u"][1:])  # mean of a continuous command over a row
        if force is not None:
            out["F_load"] = force
        return out, u[:, None], "ehopt simulate, ideal loop: true states, command averaged"
    rig = info.get("rig") or {}
    rate = rig.get("sample_rate")
    if not rate:
        raise InputError(f"{path}", "an ehopt simulate log with rig columns",
                         f"its JSON summary beside it ({path.with_suffix('.json').name}) with the "
                         "rig's sample_rate (the measurements are taken one controller period "
                         "before the row's time)")
    ts = 1.0 / float(rate)
    step = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    ratio = step / ts
    r = round(ratio)
    if r < 1 or abs(ratio - r) > 1e-6 * max(1.0, ratio):
        raise InputError(f"{path}: t", f"a row step of {step:g} s",
                         f"a whole number of controller periods ({ts:g} s)")
    # row j holds the measurement taken at t_j - Ts and the command held over [t_j - Ts, t_j);
    # the r - 1 controller samples between two rows are not recorded: interpolated linearly
    keep = slice(1, None)  # row 0 is the noise-free initial state, not a measurement
    tm = t[keep] - ts
    out = {"t": tm, "y": cols["y_measured"][keep], "p1": cols["p1_measured"][keep],
           "p2": cols["p2_measured"][keep]}
    uc = cols["u"][keep]
    frac = np.arange(r) / r
    u = uc[:-1, None] + (uc[1:] - uc[:-1])[:, None] * frac[None, :]
    if force is not None:  # the load at t_j - Ts, between rows j - 1 and j
        out["F_load"] = force[keep] - (force[keep] - force[:-1]) * (ts / step)
    note = (f"ehopt simulate on a rig: measured columns, time stamps moved back by one "
            f"controller period ({ts:g} s), {r - 1} unrecorded command(s) per row interpolated")
    return out, u, note


def load_log(path: str | os.PathLike, plant: PlantParams | None = None,
             valve_bandwidth: float | None = None) -> Log:
    """Read and check a log file (CSV with a header row, or NPZ).

    Parameters
    ----------
    path : str or PathLike
        The log.
    plant : PlantParams, optional
        Plant the log should come from: stroke and supply pressure for the unit checks
        (defaults: the paper's plant).
    valve_bandwidth : float, optional
        Bandwidth of the valve the model will have [Hz]; the sample rate must be
        :data:`RATE_FACTOR` times it.

    Raises
    ------
    InputError
        One line naming the file, the row or the column (see the module docstring).
    """
    p = Path(path)
    if not p.exists():
        raise InputError("LOG", str(path), "an existing .csv or .npz log file")
    if p.is_dir():
        raise InputError("LOG", str(path), "a .csv or .npz log file (it is a folder)")
    suffix = p.suffix.lower()
    if suffix == ".csv":
        cols, info = _read_csv(p), {}
    elif suffix == ".npz":
        cols, info = _read_npz(p)
    else:
        raise InputError("LOG", str(path), "a .csv or .npz log file")
    u = None
    note = "log columns"
    if "u_held" in cols or ("state_names" not in cols and "x1d" in cols and "load" in cols):
        cols, u, note = _map_simulation(p, cols, info)
    return log_from_arrays(cols, name=str(path), plant=plant, valve_bandwidth=valve_bandwidth,
                           u_sub=u, note=note)


def log_from_arrays(columns: dict, *, name: str = "log", plant: PlantParams | None = None,
                    valve_bandwidth: float | None = None, u_sub: np.ndarray | None = None,
                    note: str = "arrays") -> Log:
    """A checked :class:`Log` from named arrays (``t``, ``u``, ``y`` and optional channels).

    ``u_sub`` (N - 1, m) replaces the held command ``u[:-1]`` when the command changes ``m``
    times per row (mapped rig simulations).
    """
    check_log(columns, name=name, plant=plant, valve_bandwidth=valve_bandwidth,
              has_u=u_sub is not None)
    t = np.asarray(columns["t"], dtype=float)
    u = np.asarray(columns["u"], dtype=float)[:-1, None] if u_sub is None else np.asarray(u_sub)
    chans = {k: np.asarray(columns[k], dtype=float) for k in ("y", "p1", "p2", "v")
             if k in columns}
    force = np.asarray(columns.get("F_load", np.zeros_like(t)), dtype=float)
    return Log(name, t, u, chans, force, note)


def _first_bad(values: np.ndarray) -> int | None:
    bad = ~np.isfinite(values)
    return int(np.argmax(bad)) if bad.any() else None


def check_log(columns: dict, *, name: str = "log", plant: PlantParams | None = None,
              valve_bandwidth: float | None = None, has_u: bool = False) -> None:
    """Raise :class:`InputError` for the first problem of a log (see the module docstring).

    Rows are counted from 1 (the first data row), as a spreadsheet shows them below the header.
    """
    plant = PlantParams() if plant is None else plant
    needed = [c for c in REQUIRED if c not in columns and not (c == "u" and has_u)]
    if needed:
        have = ", ".join(sorted(columns)) or "none"
        units = ", ".join(f"{c} [{COLUMNS[c]}]" for c in REQUIRED)
        raise InputError(f"{name}: column {needed[0]}", f"columns {have}",
                         f"the columns {units}")
    n = len(columns["t"])
    for c in COLUMNS:
        if c in columns and not (c == "u" and has_u):
            if len(columns[c]) != n:
                raise InputError(f"{name}: column {c}", f"{len(columns[c])} values",
                                 f"{n} values, as many as t")
            k = _first_bad(np.asarray(columns[c], dtype=float))
            if k is not None:
                raise InputError(f"{name}: row {k + 1}, column {c}", float(columns[c][k]),
                                 f"a finite number [{COLUMNS[c]}]")
    t = np.asarray(columns["t"], dtype=float)
    if n < MIN_SAMPLES:
        raise InputError(f"{name}: rows", n, f"at least {MIN_SAMPLES} rows (too short to "
                         "identify anything)")
    dt = np.diff(t)
    k = int(np.argmax(dt <= 0)) if (dt <= 0).any() else None
    if k is not None:
        raise InputError(f"{name}: row {k + 2}, column t", float(t[k + 1]),
                         f"a time after row {k + 1}'s {t[k]:g} s (time must increase)")
    duration = float(t[-1] - t[0])
    if duration < MIN_DURATION:
        raise InputError(f"{name}: column t", f"{duration:g} s of data",
                         f"at least {MIN_DURATION:g} s (too short to identify anything)")
    step = float(np.median(dt))
    gap = dt > GAP_FACTOR * step
    if gap.any():
        k = int(np.argmax(gap))
        raise InputError(f"{name}: row {k + 2}, column t", float(t[k + 1]),
                         f"a sample {step:g} s after row {k + 1} ({t[k]:g} s): a gap of "
                         f"{dt[k]:g} s (split the log at the gap)")
    uneven = np.abs(dt - step) > JITTER * step
    if uneven.any():
        k = int(np.argmax(uneven))
        raise InputError(f"{name}: row {k + 2}, column t", float(t[k + 1]),
                         f"even sampling: a step of {step:g} s +- {100 * JITTER:g} % "
                         f"(this one is {dt[k]:g} s)")
    rate = 1.0 / step
    hydraulic = plant.hydraulic_frequency / (2 * math.pi)
    need, why = RATE_FACTOR * hydraulic, f"the oil-column frequency {hydraulic:.3g} Hz"
    if valve_bandwidth is not None and RATE_FACTOR * valve_bandwidth > need:
        need, why = RATE_FACTOR * valve_bandwidth, f"the valve bandwidth {valve_bandwidth:g} Hz"
    if rate < need:
        hint = " (is t in ms?)" if rate < 1.0 else ""
        raise InputError(f"{name}: column t", f"a sample rate of {rate:.4g} Hz",
                         f"at least {need:.4g} Hz, {RATE_FACTOR:g}x {why}{hint}")
    _check_units(columns, name, plant, has_u)


def _check_units(columns: dict, name: str, plant: PlantParams, has_u: bool) -> None:
    stroke = plant.max_stroke
    y = np.asarray(columns["y"], dtype=float)
    k = int(np.argmax(np.abs(y)))
    if abs(y[k]) >= stroke:
        raise InputError(f"{name}: row {k + 1}, column y", float(y[k]),
                         f"a position within the stroke +-{stroke:g} m [m] (is it in mm?)")
    if not has_u:
        u = np.asarray(columns["u"], dtype=float)
        k = int(np.argmax(np.abs(u)))
        if abs(u[k]) > 1.5 * plant.input_limit:
            raise InputError(f"{name}: row {k + 1}, column u", float(u[k]),
                             f"a command within the rated input +-{plant.input_limit:g} V [V] "
                             "(is it in mV?)")
    ps = plant.supply_pressure
    for c in ("p1", "p2"):
        if c not in columns:
            continue
        p = np.asarray(columns[c], dtype=float)
        k = int(np.argmax(p))
        if p[k] > 1.5 * ps:
            raise InputError(f"{name}: row {k + 1}, column {c}", float(p[k]),
                             f"a pressure below 1.5x the supply pressure {ps:g} Pa [Pa]")
        if np.max(np.abs(p)) < 0.01 * ps:
            raise InputError(f"{name}: column {c}", f"values up to {np.max(np.abs(p)):g}",
                             f"pressures in Pa around the supply pressure {ps:g} Pa (is it in "
                             "MPa or bar?)")
