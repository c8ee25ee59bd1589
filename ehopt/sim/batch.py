"""Batched simulation: many true plants of one closed loop advanced by one compiled call.

:class:`BatchSimulator` compiles the closed loop's step into a vectorised C kernel
(:mod:`ehopt.sim.kernel`) that advances ``batch`` parameter sets at once, one second of output
samples per call. Python loops over those calls only, where it checks every sample for a
non-finite state or a chamber pressure out of range (the checks of :mod:`ehopt.sim.checks`, as
:class:`ehopt.sim.single.Simulator`) and accumulates the figures of each run. A run that fails stops
counting at its last good sample, like a single run, and is reported with its time and reason.

The figures equal those of :meth:`Simulator.run` on the same plant (same equations, method,
steps and time signals; a single run is this kernel with one lane) up to rounding: the vector
math functions are within a few ulp of libm's, and the vector build fuses multiply-adds.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..closedloop import ClosedLoop, build_closed_loop
from ..errors import InputError
from ..integrators import get_method
from ..params import PlantParams
from ..records import Record
from ..rig.params import RigParams
from ..scenarios import Scenario
from .checks import positive, pressure_bounds, pressure_message
from .kernel import LANE_MULTIPLE, aligned_empty, build_kernel

__all__ = ["BatchSimulator", "BatchResult", "METRICS"]

METRICS = ("max_abs_error_m", "rms_error_m", "max_abs_u", "eso_max_error_N", "rms_du_dt")
"""Figures of each run: max |e1| [m], RMS e1 [m], max |u| [V], max |ESO error| [N] (NaN for a
controller without an ESO), RMS du/dt [V/s] (the control activity: difference quotient of the
recorded u over the output interval). Same definitions as :func:`ehopt.results.tracking_metrics`
and :func:`ehopt.reproduce.eso_metrics`, over every recorded sample including t = 0."""


@dataclass
class BatchResult:
    """Figures of a batch of runs, one entry per plant in the order given.

    Attributes
    ----------
    metrics : dict of str to ndarray
        Each name of :data:`METRICS` -> one value per run (up to its last good sample).
    status : list of str
        ``"ok"`` or ``"failed"``.
    message : list of str
        ``"completed"`` or why and when the run stopped.
    info : dict
        Controller, scenario, method, dt, output_dt, duration, wall_s, compile_s, backend.
    """

    metrics: dict
    status: list
    message: list
    info: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.status)

    def row(self, i: int) -> dict:
        """Figures, status and message of run ``i``."""
        out = {k: float(v[i]) for k, v in self.metrics.items()}
        return {**out, "status": self.status[i], "message": self.message[i]}


def _noise_block(rigs, n_samples: int, period: float) -> np.ndarray:
    from ..rig.noise import noise_sequence

    out = aligned_empty((n_samples, 3, len(rigs)))
    for j, r in enumerate(rigs):
        out[:, :, j] = noise_sequence(r, n_samples, period)
    return out


class BatchSimulator:
    """Compiled batched simulator of one closed loop with a fixed-step method.

    Parameters
    ----------
    loop : ClosedLoop or str
        The closed loop, or a controller name.
    dt : float, optional
        Integration step [s]; the controller's recommended step by default.
    method : str
        Fixed-step method name (``rk4`` by default; CVODES is not batched).
    output_dt : float
        Interval between checked samples [s]; rounded to a whole number of steps.
    chunk : int
        Output samples per compiled call (1 s at 1 kHz).
    batch : int
        Plants advanced together (rounded up to a multiple of 8).
    rig : RigParams, optional
        Rig effects (docs/rig.md). A non-ideal rig compiles the batched kernel of the sampled
        loop (:mod:`ehopt.sim.rigkernel`); its structure (valve order, sample rate, velocity)
        is fixed, the other fields may differ per run (``run(..., rigs=...)``).
    """

    def __init__(self, loop: ClosedLoop | str, *, dt: float | None = None, method: str = "rk4",
                 output_dt: float = 1e-3, chunk: int = 1000, batch: int = 64,
                 rig: RigParams | None = None):
        start = time.perf_counter()
        self.rig = RigParams() if rig is None else rig
        self.loop = build_closed_loop(loop) if isinstance(loop, str) else loop
        dt = positive("dt", self.loop.controller.recommended_dt if dt is None else dt)
        output_dt = positive("output_dt", output_dt)
        fixed = get_method(method)
        if fixed is None:
            raise InputError("method", method, "a fixed-step method (the batch does not run "
                             "cvodes)")
        self.method, self.dt = method, float(dt)
        self.n_sub = max(1, round(output_dt / self.dt))
        self.output_dt = self.n_sub * self.dt
        self.chunk = int(chunk)
        self.batch = LANE_MULTIPLE * max(1, math.ceil(int(batch) / LANE_MULTIPLE))
        self.has_eso = "eso_error_N" in self.loop.output_names
        names = ["error", "u", "p1", "p2"] + (["eso_error_N"] if self.has_eso else [])
        self._rows = {n: i for i, n in enumerate(names)}
        self._rows["finite"] = len(names)
        if self.rig.is_ideal:
            self.kernel = build_kernel(self.loop, fixed, tuple(names), finite_row=True)
        else:
            self._init_rig(fixed, tuple(names))
        self.compile_s = self.kernel.compile_s
        self.setup_s = time.perf_counter() - start

    def _init_rig(self, fixed, names) -> None:
        from ..rig.loop import build_sampled_loop
        from .rigkernel import build_rig_kernel

        period = self.rig.control_period(self.dt)
        n_c = round(period / self.dt)
        if n_c < 1 or abs(period / self.dt - n_c) > 1e-9 * max(1.0, n_c):
            raise InputError("rig.sample_rate", self.rig.sample_rate,
                             f"a rate whose period is a whole number of steps dt = {self.dt:g} s")
        if self.n_sub % n_c:
            raise InputError("rig.sample_rate", self.rig.sample_rate,
                             f"a controller period dividing the output interval "
                             f"{self.output_dt:g} s (batched rig runs)")
        self.n_c, self.per_output, self.period = n_c, self.n_sub // n_c, period
        self.loop = build_sampled_loop(self.loop.controller, valve_order=self.rig.valve_order,
                                       velocity=self.rig.velocity)
        self.kernel = build_rig_kernel(self.loop, fixed, n_c, names)

    def run(self, plants: list[PlantParams], gains: Record, scenario: Scenario, *,
            nominal: PlantParams | None = None, duration: float | None = None,
            pressure_tolerance: float | None = None, on_chunk=None,
            rigs: list[RigParams] | None = None) -> BatchResult:
        """Simulate every plant with the same controller, gains, nominal model and scenario.

        Parameters
        ----------
        plants : list of PlantParams
            True plants, one run each.
        gains : Record
            Controller gains.
        scenario : Scenario
            Reference and load (shared by all runs).
        nominal : PlantParams, optional
            The controller's model; each run's true plant by default.
        duration : float, optional
            Simulated time [s]; the scenario's by default.
        pressure_tolerance : float, optional
            As in :meth:`ehopt.sim.single.Simulator.run` (1 % of p_s - p_r of each plant).
        on_chunk : callable, optional
            Called with the number of runs times seconds simulated so far (progress).
        rigs : list of RigParams, optional
            The rig of each run (same structure as the simulator's); the simulator's by default.
        """
        duration = scenario.duration if duration is None else positive("duration", duration)
        start = time.perf_counter()
        n = len(plants)
        metrics = {k: np.full(n, np.nan) for k in METRICS}
        status, message = ["ok"] * n, ["completed"] * n
        rigs = [self.rig] * n if rigs is None else list(rigs)
        if len(rigs) != n:
            raise InputError("rigs", len(rigs), f"one rig per plant ({n})")
        for r in rigs:
            if r.structure() != self.rig.structure() or r.is_ideal != self.rig.is_ideal:
                raise InputError("rig", r.structure(),
                                 f"the simulator's structure {self.rig.structure()}")
        for lo in range(0, n, self.batch):
            group = plants[lo:lo + self.batch]
            figs, st, msg = self._run_group(group, gains, scenario, nominal, duration,
                                            pressure_tolerance, on_chunk,
                                            rigs[lo:lo + self.batch])
            for k in METRICS:
                metrics[k][lo:lo + len(group)] = figs[k]
            status[lo:lo + len(group)] = st
            message[lo:lo + len(group)] = msg
        info = {
            "controller": self.loop.controller.name,
            "scenario": scenario.name,
            "method": self.method,
            "dt": self.dt,
            "output_dt": self.output_dt,
            "duration": max(1, math.ceil(duration / self.output_dt - 1e-9)) * self.output_dt,
            "runs": n,
            "wall_s": time.perf_counter() - start,
            "compile_s": self.compile_s,
            "backend": "batched-c" if self.rig.is_ideal else "batched-c (rig)",
            "backend_detail": "batched C kernel, " + (
                "cached" if self.compile_s == 0 else f"compiled now in {self.compile_s:.3g} s"),
        }
        return BatchResult(metrics, status, message, info)

    def _noise(self, rigs, n_chunks: int) -> np.ndarray:
        """Each lane's noise sequence (its own seed), laid out (controller sample, 3, lane)."""
        return _noise_block(rigs, n_chunks * self.chunk * self.per_output, self.period)

    def _run_group(self, group, gains, scenario, nominal, duration, tol, on_chunk, rigs):
        loop, B, m = self.loop, self.batch, len(group)
        padded = list(group) + [group[-1]] * (B - m)  # padding lanes repeat the last plant
        rigs = list(rigs) + [rigs[-1]] * (B - m)
        P = aligned_empty((self.kernel.npar, B))
        X = aligned_empty((loop.n_states, B))
        for j, plant in enumerate(padded):
            if self.rig.is_ideal:
                P[:, j] = loop.pack(plant, gains, scenario, nominal)
            else:
                P[:, j] = loop.pack(plant, gains, scenario, rigs[j], nominal)
            X[:, j] = loop.initial_state(plant, gains, scenario, nominal)
        x_start = np.array(X)
        lo_p, hi_p = pressure_bounds(np.array([pl.return_pressure for pl in padded]),
                                     np.array([pl.supply_pressure for pl in padded]),
                                     None if tol is None else float(tol))

        Y0 = np.asarray(loop.outputs.map(B)(np.asarray(X), 0.0, np.asarray(P)))
        names = loop.output_names
        e0, u0 = Y0[names.index("error")], Y0[names.index("u")]
        max_e, sum_e2, count = np.abs(e0), e0**2, np.ones(B)
        max_u = np.abs(u0)
        last_u, sum_du2, n_du = np.array(u0), np.zeros(B), np.zeros(B)
        max_eso = np.abs(Y0[names.index("eso_error_N")]) if self.has_eso else np.full(B, np.nan)
        alive = np.ones(B, dtype=bool)
        alive[m:] = False
        msg = ["completed"] * B
        r = self._rows
        n_out = max(1, math.ceil(duration / self.output_dt - 1e-9))
        n_chunks = math.ceil(n_out / self.chunk)
        noise = None if self.rig.is_ideal else self._noise(rigs, n_chunks)
        for k in range(n_chunks):
            keep = min(self.chunk, n_out - k * self.chunk)
            T = k * self.chunk * self.output_dt + self.output_dt * np.arange(keep)
            if noise is None:
                Y = self.kernel.run(X, P, T, self.dt, self.n_sub)  # (keep, ny, B)
            else:  # the rig's sample and output times, as ehopt.sim.sampled computes them
                t0, q = k * self.chunk * self.output_dt, self.per_output
                TQ = t0 + (self.dt * self.n_c) * np.arange(keep * q)
                TO = t0 + (self.dt * self.n_sub) * np.arange(1, keep + 1)
                lo = k * self.chunk * q
                Y = self.kernel.run_rig(X, P, TQ, TO, self.dt, q, noise[lo:lo + keep * q])
            e, u = Y[:, r["error"]], Y[:, r["u"]]
            p1, p2 = Y[:, r["p1"]], Y[:, r["p2"]]
            finite = np.isfinite(Y[:, r["finite"]])
            low = (p1 < lo_p) | (p2 < lo_p)
            high = (p1 > hi_p) | (p2 > hi_p)
            good = finite & ~low & ~high
            first_bad = np.where(good.all(axis=0), keep, np.argmin(good, axis=0))
            valid = (np.arange(keep)[:, None] < first_bad[None, :]) & alive[None, :]
            ae = np.where(valid, np.abs(e), 0.0)
            max_e = np.maximum(max_e, ae.max(axis=0))
            sum_e2 += np.where(valid, e**2, 0.0).sum(axis=0)
            count += valid.sum(axis=0)
            max_u = np.maximum(max_u, np.where(valid, np.abs(u), 0.0).max(axis=0))
            du = np.diff(np.vstack([last_u[None, :], u]), axis=0) / self.output_dt
            sum_du2 += np.where(valid, du**2, 0.0).sum(axis=0)
            n_du += valid.sum(axis=0)
            last_u = np.where(valid[-1], u[-1], last_u)
            if self.has_eso:
                eso = np.abs(Y[:, r["eso_error_N"]])
                max_eso = np.maximum(max_eso, np.where(valid, eso, 0.0).max(axis=0))
            t_end = T + self.output_dt
            for j in np.flatnonzero(alive & (first_bad < keep)):
                i = first_bad[j]
                if not finite[i, j]:
                    why = "a state is not finite"
                else:
                    bad_p1 = not lo_p[j] <= p1[i, j] <= hi_p[j]
                    why = pressure_message("p1" if bad_p1 else "p2",
                                           p1[i, j] if bad_p1 else p2[i, j], lo_p[j], hi_p[j])
                msg[j] = f"{why} at t = {t_end[i]:.6g} s"
                alive[j] = False
                X[:, j] = x_start[:, j]  # a benign state: the lane runs on, its figures are ignored
            if on_chunk is not None:
                on_chunk(m * keep * self.output_dt)
            if not alive.any():
                break
        figs = {
            "max_abs_error_m": max_e[:m],
            "rms_error_m": np.sqrt(sum_e2 / count)[:m],
            "max_abs_u": max_u[:m],
            "eso_max_error_N": max_eso[:m],
            "rms_du_dt": np.where(n_du > 0, np.sqrt(sum_du2 / np.maximum(n_du, 1)), np.nan)[:m],
        }
        status = ["ok" if s == "completed" else "failed" for s in msg[:m]]
        return figs, status, msg[:m]
