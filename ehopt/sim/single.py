"""Single runs: one closed loop, one scenario, every state and output at each output sample.

A :class:`Simulator` freezes one closed loop, integration method and step. A run goes through
the batched C kernel of :mod:`ehopt.sim.kernel` as a *batch of one* (its one-lane, scalar build:
``backend="native"``), which advances the state through whole stretches of output samples per
call and records every state and output; Python only loops over those calls (``chunk`` samples,
then twice as many each call), where the progress bar and the checks of :mod:`ehopt.sim.checks`
run. Parameters, gains and the scenario are inputs of the compiled code, so one compilation
serves every parameter set of a structure.

The same equations also exist as CasADi Functions (:mod:`ehopt.sim.chunks`): a chunk of output
samples as nested ``mapaccum``s, compiled by :mod:`ehopt.jit` (``backend="casadi"``) or run on
CasADi's virtual machine (``"vm"``, no compiler needed); CVODES integrates the loop's ODE
(``method="cvodes"``). The kernel computes what the CasADi chunk computes, to the last bit on
x86-64 (same statements, no fused multiply-adds, signals at the same rounded times).

With a non-ideal :class:`~ehopt.rig.RigParams` (``rig=``) the simulator runs the sampled loop of
:mod:`ehopt.sim.sampled` instead: spool dynamics, noisy sensors, a controller held by a ZOH.

Outputs are recorded every ``output_dt`` (1 ms by default) whatever the integration step, so memory
grows with the duration, not with the number of steps.
"""

from __future__ import annotations

import math
import time

import numpy as np

from ..closedloop import ClosedLoop, build_closed_loop
from ..controllers.base import Controller
from ..errors import InputError
from ..integrators import get_method
from ..jit import _note, compile_functions
from ..params import PlantParams
from ..progress import Progress
from ..records import Record
from ..results import SimulationResult, tracking_metrics
from ..rig.params import RigParams
from ..scenarios import Scenario
from .checks import first_violation, positive, pressure_bounds
from .chunks import cvodes_chunk, ideal_chunk_function
from .kernel import aligned_empty

__all__ = ["Simulator", "simulate", "BACKENDS"]

BACKENDS = ("auto", "native", "casadi", "vm")
"""``native``: the batched C kernel as a batch of one (:mod:`ehopt.sim.kernel`); ``casadi``:
CasADi's generated chunk, compiled; ``vm``: the same chunk on CasADi's virtual machine; ``auto``:
the first that works, in that order, with a one-line note when it falls back."""


class Simulator:
    """Compiled simulator of one closed loop with one integration method and step.

    Parameters
    ----------
    loop : ClosedLoop, Controller or str
        The closed loop, or a controller (instance or name) to build one.
    dt : float
        Integration step [s] (for ``cvodes``: the largest step).
    method : str
        Integration method name, see :func:`ehopt.integrators.method_names`.
    output_dt : float
        Interval between recorded samples [s]; rounded to a whole number of steps.
    chunk : int
        Output samples advanced per compiled call.
    backend : {"auto", "native", "casadi", "vm"}
        See :data:`BACKENDS`; compiled code is cached on disk.
    rtol, atol : float
        Tolerances of the adaptive method.
    rig : RigParams, optional
        Rig effects (valve dynamics, sensor noise, sampled controller, estimated velocity). The
        default, or any ideal record, is the paper's continuous loop, computed exactly as without
        it. Otherwise ``loop`` becomes a :class:`~ehopt.rig.loop.SampledLoop`; a fixed-step method
        is required and ``valve_order``, ``sample_rate`` and ``velocity`` are compiled in, while
        the other rig fields may change from run to run (``run(..., rig=...)``).
    """

    def __init__(
        self,
        loop: ClosedLoop | Controller | str,
        *,
        dt: float = 1e-5,
        method: str = "rk4",
        output_dt: float = 1e-3,
        chunk: int = 1000,
        backend: str = "auto",
        rtol: float = 1e-8,
        atol: float = 1e-10,
        rig: RigParams | None = None,
    ):
        setup_start = time.perf_counter()
        self.rig = RigParams() if rig is None else rig
        if not isinstance(self.rig, RigParams):
            raise InputError("rig", type(rig).__name__, "a RigParams record")
        self.dt = positive("dt", dt)
        output_dt = positive("output_dt", output_dt)
        self.method = method
        self._fixed = get_method(method)
        self.n_sub = max(1, round(output_dt / self.dt))
        self.output_dt = self.n_sub * self.dt
        self.chunk = int(chunk)
        if self.chunk < 1:
            raise InputError("chunk", chunk, "a whole number >= 1")
        self.rtol, self.atol = rtol, atol
        self._sampled = self._kernel = self._times = None
        if backend not in BACKENDS:
            raise InputError("backend", backend, f"one of {', '.join(BACKENDS)}")
        if not self.rig.is_ideal:
            self._init_sampled(loop, backend)
            self.setup_s = time.perf_counter() - setup_start
            return
        self.loop = loop if isinstance(loop, ClosedLoop) else build_closed_loop(loop)
        why_not = None
        if self._fixed is not None and backend in ("auto", "native"):
            self._kernel, why_not = self._single_kernel(backend)
        if self._kernel is not None:
            self.backend = "native"
            self.compile_s = self._kernel.compile_s
            how = "cached" if self.compile_s == 0 else f"compiled now in {self.compile_s:.3g} s"
            self.backend_detail = f"C kernel, a batch of one run ({how})"
        elif self._fixed is not None:
            compiled = compile_functions([self.chunk_function()], name="sim",
                                         backend="vm" if backend == "vm" else "auto")
            self._run_chunk = compiled.functions["chunk"]
            self.backend = "casadi" if compiled.backend == "native" else compiled.backend
            self.compile_s = compiled.compile_s
            self.backend_detail = compiled.describe()
            if why_not and self.backend == "casadi":  # else jit's note said why already
                _note(f"{why_not}; single runs use CasADi's compiled code instead")
                # in the results too, not only on stderr: a CasADi whose instruction set the
                # emitter does not know is a slower path a user should see in backend_detail
                self.backend_detail += f"; no C kernel: {' '.join(why_not.split())}"
        else:
            self._integrator = cvodes_chunk(self.loop, self.output_dt, self.chunk, self.dt,
                                            self.rtol, self.atol)
            self.backend = "cvodes"
            self.compile_s = 0.0
            self.backend_detail = "CVODES (SUNDIALS via CasADi, no compiled code)"
        self._out_map = self.loop.outputs
        self.setup_s = time.perf_counter() - setup_start

    # -- building ----------------------------------------------------------------------------------
    def _single_kernel(self, backend: str):
        """The one-lane C kernel recording every state and output; or None and why not."""
        from ..errors import CompileError
        from .kernel import build_kernel

        try:
            return build_kernel(self.loop, self._fixed,
                                self.loop.state_names + self.loop.output_names, name="single",
                                lanes=False), None
        except CompileError as exc:
            if backend == "native":
                raise
            return None, str(exc)

    def _init_sampled(self, loop, backend: str) -> None:
        from .sampled import SampledChunks

        if self._fixed is None:
            raise InputError("method", self.method, "a fixed-step method (rk4, heun, euler) with "
                             "rig effects (the controller is sampled)")
        controller = loop.controller if isinstance(loop, ClosedLoop) else loop
        self._sampled = SampledChunks(controller, self.rig, self._fixed, self.dt, self.n_sub,
                                      self.chunk, "auto" if backend == "casadi" else backend)
        self.loop = self._sampled.loop
        self.chunk = self._sampled.chunk
        self.backend, self.compile_s = self._sampled.backend, self._sampled.compile_s
        self.backend_detail = self._sampled.backend_detail
        self._out_map = self.loop.outputs

    def _run_rig(self, rig: RigParams | None) -> RigParams:
        """The rig record of one run: the simulator's, or one with the same compiled structure."""
        if rig is None:
            return self.rig
        if not isinstance(rig, RigParams):
            raise InputError("rig", type(rig).__name__, "a RigParams record")
        if rig.structure() != self.rig.structure() or (self._sampled is None and not rig.is_ideal):
            raise InputError(
                "rig", f"valve_order, sample_rate, velocity = {rig.structure()}",
                f"the simulator's compiled structure {self.rig.structure()} "
                f"({'ideal' if self._sampled is None else 'sampled'}); build another Simulator "
                "for another structure",
            )
        return rig

    def chunk_function(self):
        """The CasADi (MX) Function of one chunk of this simulator's loop, method and steps:
        ``chunk(x0, T, h, p) -> X, Y`` (see :func:`ehopt.sim.chunks.ideal_chunk_function`);
        differentiable, which the compiled kernel is not (``ehopt tune``'s NLP uses it)."""
        if self._sampled is not None:
            return self._sampled.chunk_function()
        return ideal_chunk_function(self.loop, self._fixed, self.n_sub, self.chunk)

    # -- running -----------------------------------------------------------------------------------
    def run(
        self,
        plant: PlantParams,
        gains: Record,
        scenario: Scenario,
        *,
        duration: float | None = None,
        nominal: PlantParams | None = None,
        x0: np.ndarray | None = None,
        progress: bool = False,
        pressure_tolerance: float | None = None,
        rig: RigParams | None = None,
    ) -> SimulationResult:
        """Simulate one scenario.

        Parameters
        ----------
        plant : PlantParams
            True plant.
        gains : Record
            Gains of the loop's controller (its ``gains_type``).
        scenario : Scenario
            Reference and load.
        duration : float, optional
            Simulated time [s]; the scenario's own duration by default.
        nominal : PlantParams, optional
            The controller's model of the plant; the true plant by default.
        x0 : ndarray, optional
            Initial closed-loop state; the loop's default (rest, mid pressure) otherwise.
        progress : bool
            Draw a progress bar on a terminal for runs predicted to exceed 1 s.
        pressure_tolerance : float, optional
            How far [Pa] a chamber pressure may leave [p_r, p_s] before the run stops;
            1 % of p_s - p_r by default.
        rig : RigParams, optional
            Rig numbers of this run (noise levels and seed, valve bandwidth and damping,
            resolutions); its structure must be the simulator's. The simulator's rig by default.

        Returns
        -------
        SimulationResult
            ``status == "failed"`` (arrays up to the last good sample) if the state stopped being
            finite or a pressure left its range; ``message`` names the time.
        """
        duration = scenario.duration if duration is None else positive("duration", duration)
        rig = self._run_rig(rig)
        if self._sampled is None:
            p = self.loop.pack(plant, gains, scenario, nominal)
        else:
            p = self.loop.pack(plant, gains, scenario, rig, nominal)
        x = (
            self.loop.initial_state(plant, gains, scenario, nominal)
            if x0 is None
            else np.asarray(x0, dtype=float)
        )
        if x.shape != (self.loop.n_states,):
            raise InputError("x0", x.shape, f"a vector of {self.loop.n_states} states")
        p_lo, p_hi = pressure_bounds(plant.return_pressure, plant.supply_pressure,
                                     pressure_tolerance)

        n_out = max(1, math.ceil(duration / self.output_dt - 1e-9))
        sizes = self._chunk_sizes(n_out)
        noise = None
        if self._sampled is not None:
            self._check_velocity(x, scenario, p)
            noise = self._sampled.noise(rig, len(sizes))
        if self._kernel is not None:
            lane_x, lane_p = aligned_empty((x.size, 1)), aligned_empty((p.size, 1))
            lane_x[:, 0], lane_p[:, 0] = x, p
            buffer = np.empty((n_out + 1, self._kernel.ny, 1))  # row 0: the initial sample
            T_run = self._kernel_times(n_out)
        y0 = np.asarray(self._out_map(x, 0.0, p)).ravel()
        if self._kernel is not None:
            buffer[0, :, 0] = np.concatenate([x, y0])
        times, states, outputs = [np.zeros(1)], [x[None, :]], [y0[None, :]]
        status, message, steps = "ok", "completed", 0
        bar = Progress(len(sizes), f"{self.loop.controller.name}/{scenario.name}",
                       enabled=progress)
        start, first = time.perf_counter(), 0
        for k, keep in enumerate(sizes):
            t_start = first * self.output_dt
            if self._kernel is not None:  # the state advances in lane_x, outputs into the buffer
                # the times and signals of `chunk`-sample calls, to the bit (_kernel_times)
                T = T_run[first:first + keep]
                XY = self._kernel.run(lane_x, lane_p, T, self.dt, self.n_sub,
                                      Y=buffer[first + 1:first + 1 + keep],
                                      restart=self.chunk)[:, :, 0]
                X, Y, taken = XY[:, :x.size], XY[:, x.size:], self.n_sub * keep
            elif noise is None:
                T = t_start + self.output_dt * np.arange(self.chunk)
                X, Y, taken = self._advance(x, T, p)
            else:
                T = t_start + self.output_dt * np.arange(self.chunk)
                X, Y = self._sampled.advance(x, t_start, noise, k, self.dt, p)
                taken = self.n_sub * len(T)
            X, Y, T_end = X[:keep], Y[:keep], T[:keep] + self.output_dt
            bad, why = first_violation(X, self.loop.state_names, p_lo, p_hi)
            if bad is not None:
                status = "failed"
                message = f"{why} at t = {T_end[bad]:.6g} s"
                X, Y, T_end = X[:bad], Y[:bad], T_end[:bad]
            times.append(T_end)
            states.append(X)
            outputs.append(Y)
            steps += len(T_end) * self.n_sub if self._fixed is not None else taken
            if bad is not None:
                break
            x, first = X[-1], first + keep
            bar.update(k + 1)
        wall = time.perf_counter() - start
        bar.close()
        t = np.concatenate(times)
        if self._kernel is not None:  # the buffer holds them already: no copy
            X_all, Y_all = buffer[:t.size, :x.size, 0], buffer[:t.size, x.size:, 0]
        else:
            X_all, Y_all = np.vstack(states), np.vstack(outputs)
        result = SimulationResult(
            status=status,
            message=message,
            t=t,
            states=X_all,
            outputs=Y_all,
            state_names=self.loop.state_names,
            output_names=self.loop.output_names,
        )
        result.metrics = tracking_metrics(result["error"], result["u"], self.output_dt)
        result.info = {
            "scenario": scenario.name,
            "controller": self.loop.controller.name,
            "method": self.method,
            "dt": self.dt,
            "output_dt": self.output_dt,
            "duration": float(result.t[-1]),
            "steps": int(steps),
            "wall_s": wall,
            "compile_s": self.compile_s,
            "backend": self.backend,
            "rig": rig.to_dict(),
            "backend_detail": self.backend_detail,
        }
        return result

    def _chunk_sizes(self, n_out: int) -> list[int]:
        """Output samples per compiled call: ``chunk`` each, or for the C kernel (any length per
        call) ``chunk``, then twice as many each call, so that a run pays few calls from Python
        and a failing one stops within twice the samples it has run."""
        if self._kernel is None:
            n = math.ceil(n_out / self.chunk)
            return [min(self.chunk, n_out - k * self.chunk) for k in range(n)]
        sizes, size = [], self.chunk
        while sum(sizes) < n_out:
            sizes.append(min(size, n_out - sum(sizes)))
            size *= 2
        return sizes

    def _kernel_times(self, n_out: int) -> np.ndarray:
        """Start times of the output samples, rounded as the ``chunk``-sample calls of the
        CasADi chunk compute them (chunk start ``k chunk output_dt``, plus ``j output_dt``)."""
        if self._times is None or self._times.size != n_out:
            i = np.arange(n_out)
            start = (i // self.chunk * self.chunk).astype(float) * self.output_dt
            self._times = start + self.output_dt * (i % self.chunk).astype(float)
            self._times.flags.writeable = False
        return self._times

    def _check_velocity(self, x: np.ndarray, scenario: Scenario, p: np.ndarray) -> None:
        """With ``velocity = "eso"``, refuse a law that still acts on the measured velocity."""
        if self.rig.velocity != "eso":
            return
        fn = self.loop.functions
        n_p, n_k = self.loop.n_plant, self.loop.n_control
        xm = x[:4]
        du_dv = float(fn["du_dv"](xm, x[n_p:n_p + n_k], fn["signals"](0.0, p), p))
        if du_dv != 0.0:
            raise InputError(
                "rig.velocity", "eso",
                f"a law without a measured-velocity term: {self.loop.controller.name} has no ESO "
                f"and its law depends on v (du/dv = {du_dv:g} V s/m; for the PID, set kd = 0 or "
                "velocity = 'measured')",
            )

    def _advance(self, x: np.ndarray, T: np.ndarray, p: np.ndarray):
        if self._fixed is not None:
            X, Y = self._run_chunk(x, T[None, :], self.dt, p)
            return np.asarray(X).T, np.asarray(Y).T, self.n_sub * len(T)
        sol = self._integrator(x0=x, p=np.append(p, T[0]))
        X = np.asarray(sol["xf"])
        Y = np.asarray(self._out_map.map(X.shape[1])(X, (T + self.output_dt)[None, :], p))
        return X.T, Y.T, int(self._integrator.stats().get("nsteps", 0) or 0)


def simulate(
    controller: str | ClosedLoop,
    plant: PlantParams | None = None,
    gains: Record | None = None,
    scenario: Scenario | None = None,
    *,
    dt: float = 1e-5,
    method: str = "rk4",
    duration: float | None = None,
    rig: RigParams | None = None,
    **kwargs,
) -> SimulationResult:
    """Build (or reuse from the compile cache) a simulator and run one scenario.

    Parameters
    ----------
    controller : str or ClosedLoop
        Controller name or a built closed loop.
    plant, gains, scenario
        Defaults: :class:`PlantParams`, the controller's default gains, the low-speed scenario.
    dt, method, duration, rig
        See :class:`Simulator` and :meth:`Simulator.run`.
    **kwargs
        Passed to :meth:`Simulator.run`.
    """
    from ..scenarios import load_scenario

    sim = Simulator(controller, dt=dt, method=method, rig=rig)
    plant = plant or PlantParams()
    gains = gains or sim.loop.controller.default_gains()
    scenario = scenario or load_scenario("low-speed")
    return sim.run(plant, gains, scenario, duration=duration, **kwargs)
