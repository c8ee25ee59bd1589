"""Excitation commands for identification experiments: ``ehopt identify --design-input``.

Two signals, both periodic over the experiment and with zero mean, so the open-loop rod does not
drift away:

* ``multisine``: components at whole multiples of ``1 / duration`` spaced logarithmically from
  ``max(2 / duration, 0.5 Hz)`` to ``min(0.4 rate, 2 f_v)`` (``f_v`` the valve bandwidth, 100 Hz
  for an ideal valve), amplitudes rising as ``sqrt(f)`` (low frequencies move the rod far, high
  ones excite the oil column and the valve), seeded random phases;
* ``prbs``: one period of a maximum-length pseudo-random binary sequence (linear feedback shift
  register, at least two samples per bit) over the experiment.

The amplitude is then scaled until the command, simulated open loop on the *start* (nominal)
plant and valve with ehopt's model (:func:`~ehopt.identify.model.row_step`), keeps the rod
within :data:`STROKE_SHARE` of the stroke and both chamber pressures at least
:data:`PRESSURE_MARGIN` of the supply range away from the return and supply pressures. The
final simulation is the check: ``Design.ok`` is its outcome, never assumed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ..jit import compile_functions
from ..outputs import ResultFolder, provenance, write_json
from ..records import atomic_write_text
from ..rig.files import ParamSet
from .model import ModelSpec, row_step

__all__ = ["Design", "design_input", "write_design", "SIGNALS", "STROKE_SHARE",
           "PRESSURE_MARGIN"]

SIGNALS = ("multisine", "prbs")
STROKE_SHARE = 0.2
"""The rod stays within this share of the stroke (max_stroke of the plant, +-124 mm for the
paper's: +-25 mm)."""
PRESSURE_MARGIN = 0.05
"""Chamber pressures stay this share of (p_s - p_r) away from both ends."""


@dataclass
class Design:
    """An excitation command and its check on the nominal plant."""

    signal: str
    t: np.ndarray
    u: np.ndarray
    amplitude: float
    check: dict
    ok: bool
    message: str
    response: dict = field(default_factory=dict)
    details: dict = field(default_factory=dict)


def _multisine(n: int, rate: float, duration: float, f_max: float, seed: int):
    rng = np.random.default_rng(seed)
    f0 = 1.0 / duration
    lo = max(2.0 / duration, 0.5)
    hi = max(min(0.4 * rate, f_max), 2 * lo)
    harmonics = np.unique(np.round(np.geomspace(lo, hi, 40) / f0).astype(int))
    harmonics = harmonics[harmonics >= 1]
    freqs = harmonics * f0
    phases = rng.uniform(0, 2 * np.pi, len(freqs))
    t = np.arange(n) / rate
    amps = np.sqrt(freqs / freqs[0])
    u = (amps[None, :] * np.sin(2 * np.pi * freqs[None, :] * t[:, None] + phases)).sum(axis=1)
    return u / np.max(np.abs(u)), {"frequencies_hz": freqs.tolist()}


def _prbs(n: int, rate: float, seed: int):
    """One period of a maximum-length sequence (+-1) stretched over the n samples."""
    order = max(5, min(16, int(math.log2(n / 2 + 1))))
    taps = {5: (5, 3), 6: (6, 5), 7: (7, 6), 8: (8, 6, 5, 4), 9: (9, 5), 10: (10, 7),
            11: (11, 9), 12: (12, 6, 4, 1), 13: (13, 4, 3, 1), 14: (14, 5, 3, 1),
            15: (15, 14), 16: (16, 15, 13, 4)}[order]
    period = 2**order - 1
    state = (seed % period) + 1
    seq = np.empty(period)
    for k in range(period):  # one period of the register (at most 65535 bits, set-up only)
        bit = 0
        for tap in taps:
            bit ^= (state >> (order - tap)) & 1
        seq[k] = 1.0 if state & 1 else -1.0
        state = (state >> 1) | (bit << (order - 1))
    hold = max(1, n // period)
    u = np.zeros(n)
    body = np.repeat(seq, hold)[:n]
    u[:len(body)] = body  # the few samples left after whole bits: 0
    return u, {"register_order": order, "bit_s": hold / rate}


def _simulator(params: ParamSet, rate: float, chunk: int = 1000):
    """``sim(u) -> states (nx, n)``: the open-loop start plant and valve under the held command
    u (Python loops over chunks of ``chunk`` rows only)."""
    spec = ModelSpec((), params.rig.valve_order, parts=1,
                     steps=max(1, math.ceil(1.0 / (rate * 5e-4) - 1e-9)))
    row = compile_functions([row_step(spec)], name="excitation").functions["row"]
    block = row.mapaccum("excitation", chunk)
    base = spec.base_vector(params.plant, params.rig)
    x0 = np.zeros(spec.nx)
    x0[2] = x0[3] = 0.5 * (params.plant.supply_pressure + params.plant.return_pressure)

    def sim(u: np.ndarray) -> np.ndarray:
        n = len(u)
        U = np.concatenate([u[:-1], np.full((-(n - 1)) % chunk, u[-1])])
        out, x = [x0[:, None]], x0
        for k in range(0, len(U), chunk):
            X = np.asarray(block(x, ca.DM(0, 1), base, U[None, k:k + chunk], 0.0, 0.0,
                                 1.0 / rate))
            out.append(X)
            x = X[:, -1]
        return np.hstack(out)[:, :n]

    return sim


def _limits(params: ParamSet) -> dict:
    plant = params.plant
    span = plant.supply_pressure - plant.return_pressure
    return {"stroke_limit": STROKE_SHARE * plant.max_stroke,
            "p_low": plant.return_pressure + PRESSURE_MARGIN * span,
            "p_high": plant.supply_pressure - PRESSURE_MARGIN * span}


def _check(X: np.ndarray, limits: dict) -> dict:
    p = X[2:4]
    finite = bool(np.isfinite(X).all())
    return {**limits, "max_abs_y": float(np.max(np.abs(X[0]))) if finite else float("inf"),
            "min_p": float(np.min(p)) if finite else float("nan"),
            "max_p": float(np.max(p)) if finite else float("nan"), "finite": finite}


def _use(check: dict) -> float:
    """Largest share of a limit used (1 = at the limit)."""
    if not check["finite"]:
        return float("inf")
    mid = 0.5 * (check["p_low"] + check["p_high"])
    half = 0.5 * (check["p_high"] - check["p_low"])
    return max(check["max_abs_y"] / check["stroke_limit"],
               (check["max_p"] - mid) / half, (mid - check["min_p"]) / half)


def design_input(duration: float, params: ParamSet | None = None, *, signal: str = "multisine",
                 rate: float = 1000.0, seed: int = 0, target: float = 0.8) -> Design:
    """Design an excitation command of ``duration`` seconds at ``rate`` Hz (module docstring)."""
    from ..rig import load_params

    params = load_params(None) if params is None else params
    n = int(round(duration * rate)) + 1
    f_v = params.rig.valve_bandwidth if params.rig.valve_order else 100.0
    if signal == "multisine":
        shape, details = _multisine(n, rate, duration, 2.0 * f_v, seed)
    else:
        shape, details = _prbs(n, rate, seed)
    limits = _limits(params)
    u_max = params.plant.input_limit
    amp = 0.05 * u_max
    check, X = None, None
    simulate = _simulator(params, rate)
    for _ in range(8):
        X = simulate(amp * shape)
        check = _check(X, limits)
        use = _use(check)
        if target * 0.85 <= use <= target and amp <= u_max:
            break
        if not math.isfinite(use) or use <= 0:
            amp *= 0.25
            continue
        amp = min(u_max, amp * target / use * (0.95 if use > target else 1.0))
    use = _use(check)
    ok = bool(check["finite"] and use <= 1.0)
    message = ("within the limits" if ok else
               f"{'a state is not finite' if not check['finite'] else f'{use:.3g}x the limits'}"
               " on the nominal plant")
    t = np.arange(n) / rate
    response = {"y": X[0], "p1": X[2], "p2": X[3]}
    details.update({"limit_use": use, "target_use": target, "seed": seed, "rate_hz": rate})
    return Design(signal, t, amp * shape, float(amp), check, ok, message, response, details)


def write_design(design: Design, out) -> dict:
    """``excitation.csv`` (t [s], u [V]), ``excitation.json`` and ``excitation.png``."""
    import io

    from ..plotting import plt, save_figure

    buf = io.StringIO()
    np.savetxt(buf, np.column_stack([design.t, design.u]), delimiter=",", header="t,u",
               comments="", fmt="%.10g")
    data = {"signal": design.signal, "duration_s": float(design.t[-1]),
            "amplitude_V": design.amplitude, "check": design.check, "ok": design.ok,
            "message": design.message, **design.details,
            "columns": {"t": "s", "u": "V"}, "files": ["excitation.csv", "excitation.json",
                                                       "excitation.png"],
            "provenance": provenance()}
    fig, ax = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    ax[0].plot(design.t, design.u, lw=0.5)
    ax[0].set_ylabel("u [V]")
    ax[1].plot(design.t, 1e3 * design.response["y"], lw=0.8)
    ax[1].axhline(1e3 * design.check["stroke_limit"], color="r", lw=0.6)
    ax[1].axhline(-1e3 * design.check["stroke_limit"], color="r", lw=0.6)
    ax[1].set_ylabel("y nominal [mm]")
    for name in ("p1", "p2"):
        ax[2].plot(design.t, 1e-6 * design.response[name], lw=0.6, label=name)
    for key in ("p_low", "p_high"):
        ax[2].axhline(1e-6 * design.check[key], color="r", lw=0.6)
    ax[2].set_ylabel("pressure nominal [MPa]")
    ax[2].set_xlabel("t [s]")
    ax[2].legend(fontsize=8, frameon=False)
    fig.tight_layout()
    with ResultFolder(out, "excitation") as tmp:
        atomic_write_text(tmp / "excitation.csv", buf.getvalue())
        write_json(tmp / "excitation.json", data)
        save_figure(fig, tmp / "excitation.png")
    return data
