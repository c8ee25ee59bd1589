"""Compiled simulation of the sampled loop: controller at the sample rate, plant at the fine step.

One controller sample of period ``Ts = n_c dt`` is one CasADi Function: measure (true state plus
this sample's noise, quantised), evaluate the law, saturate and hold u, advance the controller
states by one forward-Euler step over Ts (below), then
integrate plant and spool over ``n_c`` fine steps with u held (inner ``mapaccum``). Samples are
unrolled with a second ``mapaccum`` up to the output grid and a third over the chunk, so the
whole chunk is compiled code; Python only loops over chunks, as in :mod:`ehopt.sim.single`.
:meth:`SampledChunks.chunk_function` is also the differentiable rollout of ``ehopt tune`` on a rig.

**Discretisation of the controller.** Its continuous design (ESO, adaptive RBF weights, PID
integrator) is advanced by forward Euler over one sample, ``xc[k+1] = xc[k] + Ts f(xm[k], xc[k],
r(t_k), u[k])``: the discrete ESO a digital servo controller runs (Han's form). Euler makes the
ESO a one-step *predictor*: its estimate at t_{k+1} is formed from the measurement at t_k, so it
does not lag. Integrating the same ODE exactly (or by RK4) against the held measurement instead
estimates the staircase, which lags the plant by Ts/2; a first version of this module did that
(RK4 over Ts) and the corrected law's error grew by two orders of magnitude at 10 kHz. The price
is Euler's stability limit on the ESO's triple pole, omega_e Ts < 2 (omega_e < 4000 rad/s at
2 kHz), a real limit of sampled observers that the tuning must respect. The command computed at
t_k acts from t_k (no computation delay).
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from ..errors import InputError
from ..integrators import FixedStep
from ..jit import compile_functions
from ..rig.loop import SampledLoop, build_sampled_loop
from ..rig.noise import noise_sequence
from ..rig.params import RigParams

__all__ = ["SampledChunks"]


def _whole(ratio: float) -> int | None:
    n = round(ratio)
    return n if n >= 1 and abs(ratio - n) <= 1e-9 * max(1.0, ratio) else None


class SampledChunks:
    """The compiled chunk function of a sampled loop and how to feed it.

    Parameters
    ----------
    controller : Controller
        The controller (with its structural options).
    rig : RigParams
        Rig settings; ``valve_order``, ``sample_rate`` and ``velocity`` are compiled in.
    method : FixedStep
        Integration method of plant, spool and controller states.
    dt : float
        Fine integration step [s].
    n_out : int
        Fine steps per output sample.
    chunk : int
        Output samples per compiled call (rounded up to whole samples).
    backend : str
        See :func:`ehopt.jit.compile_functions`.
    """

    def __init__(self, controller, rig: RigParams, method: FixedStep, dt: float, n_out: int,
                 chunk: int, backend: str):
        self.structure = rig.structure()
        self.loop: SampledLoop = build_sampled_loop(
            controller, valve_order=rig.valve_order, velocity=rig.velocity
        )
        self.method = method
        self.period = rig.control_period(dt)
        n_c = _whole(self.period / dt)
        if n_c is None:
            raise InputError(
                "rig.sample_rate", rig.sample_rate,
                f"a rate whose period is a whole number of integration steps dt = {dt:g} s",
            )
        self.n_c, self.n_out = n_c, n_out
        if n_out % n_c == 0:
            self.per_output, self.outputs_per_sample = n_out // n_c, 1
        elif n_c % n_out == 0:
            self.per_output, self.outputs_per_sample = 1, n_c // n_out
        else:
            raise InputError(
                "output_dt", n_out * dt,
                f"a multiple or a divisor of the controller period {self.period:g} s",
            )
        r = self.outputs_per_sample
        self.chunk = math.ceil(chunk / r) * r
        self.samples_per_chunk = self.chunk * self.per_output // r
        compiled = compile_functions([self.chunk_function()], name="rig", backend=backend)
        self.run_chunk = compiled.functions["chunk"]
        self.backend, self.compile_s = compiled.backend, compiled.compile_s
        self.backend_detail = compiled.describe()

    # -- building ----------------------------------------------------------------------------------
    def _sample(self) -> ca.Function:
        """One controller sample: (x, noise, t, h, p) -> (x at t + Ts, states at the outputs)."""
        L, r = self.loop, self.outputs_per_sample
        fn = L.functions
        npar, nx, n_p, n_k = fn["plant"].size1_in(3), L.n_states, L.n_plant, L.n_control
        x, nz, t, h = ca.MX.sym("x", nx), ca.MX.sym("noise", 3), ca.MX.sym("t"), ca.MX.sym("h")
        p = ca.MX.sym("p", npar)
        xp, xc = x[:n_p], x[n_p:n_p + n_k]
        Ts = h * self.n_c
        s0 = fn["signals"](t, p)
        xm = fn["measure"](xp, nz, p)
        u_cmd = fn["law"](xm, xc, s0, p)
        u_max = p[_input_limit_index()]
        u = ca.fmin(ca.fmax(u_cmd, -u_max), u_max)
        # forward Euler: the discrete ESO / adaptive law a digital controller runs (module doc)
        xc_next = xc + Ts * fn["control_dot"](xm, xc, s0, u, p) if n_k else xc
        held = ca.vertcat(u, u_cmd, xm[0], xm[2], xm[3])
        if r == 1:
            xp_next = _held_steps(L, self.method, self.n_c)(xp, u, t, h, p)
            x_next = ca.vertcat(xp_next, xc_next, held)
            return ca.Function("sample", [x, nz, t, h, p], [x_next, x_next])
        # outputs inside the sample: r blocks of n_c / r fine steps each
        n_o = self.n_c // r
        sub = _held_steps(L, self.method, n_o)
        XP = sub.mapaccum("blocks", r)(xp, u, t + (h * n_o) * ca.DM(np.arange(r)).T, h, p)
        rest = ca.repmat(ca.vertcat(xc_next, held), 1, r)
        X = ca.vertcat(XP, rest)
        return ca.Function("sample", [x, nz, t, h, p], [X[:, -1], X])

    def chunk_function(self) -> ca.Function:
        """``chunk(x0, t0, N, h, p) -> X, Y``: one chunk of output samples from ``t0`` [s], with
        the noise ``N`` (3 x ``samples_per_chunk``: one column per controller sample), the fine
        step ``h`` [s] and the parameter vector ``p`` (:meth:`SampledLoop.pack`); a CasADi (MX)
        Function, differentiable in ``x0`` and ``p``."""
        L, q = self.loop, self.per_output
        nx, npar = L.n_states, L.functions["plant"].size1_in(3)
        m = self.samples_per_chunk
        sample = self._sample()
        x0, t0, h = ca.MX.sym("x0", nx), ca.MX.sym("t0"), ca.MX.sym("h")
        p, N = ca.MX.sym("p", npar), ca.MX.sym("N", 3, m)
        Ts = h * self.n_c
        Tk = t0 + Ts * ca.DM(np.arange(m)).T
        _, X = sample.mapaccum("samples", m)(x0, N, Tk, h, p)
        if q > 1:  # q samples per output: keep every q-th state
            X = X[:, q - 1::q]
        T_out = t0 + (h * self.n_out) * ca.DM(np.arange(1, self.chunk + 1)).T
        Y = L.outputs.map(self.chunk)(X, T_out, p)
        return ca.Function("chunk", [x0, t0, N, h, p], [X, Y], ["x0", "t0", "N", "h", "p"],
                           ["X", "Y"])

    # -- running -----------------------------------------------------------------------------------
    def noise(self, rig: RigParams, n_chunks: int) -> np.ndarray:
        """The run's noise, shape (3, samples), one column per controller sample."""
        return noise_sequence(rig, n_chunks * self.samples_per_chunk, self.period).T

    def advance(self, x, t0: float, noise: np.ndarray, k: int, dt: float, p):
        """States and outputs of chunk ``k`` (rows are output samples)."""
        m = self.samples_per_chunk
        X, Y = self.run_chunk(x, t0, noise[:, k * m:(k + 1) * m], dt, p)
        return np.asarray(X).T, np.asarray(Y).T


def _input_limit_index() -> int:
    from ..params import PlantParams

    return PlantParams.names().index("input_limit")


def _held_steps(L: SampledLoop, method: FixedStep, n: int) -> ca.Function:
    """``n`` integration steps of plant and spool with u held: ``(xp, u, t, h, p) -> xp``.

    The rod force is evaluated once per distinct stage time of a step.
    """
    F, plant = L.functions["force"], L.functions["plant"]
    xp, u, t, h = ca.MX.sym("xp", L.n_plant), ca.MX.sym("u"), ca.MX.sym("t"), ca.MX.sym("h")
    p = ca.MX.sym("p", plant.size1_in(3))
    forces = {}

    def f(x, c):
        if c not in forces:
            forces[c] = F(t + c * h, p)
        return plant(x, u, forces[c], p)

    step = ca.Function("fine", [xp, u, t, h, p], [method.step(f, xp, h)])
    if n == 1:
        return step
    X = step.mapaccum("fine_acc", n)(xp, u, t + h * ca.DM(np.arange(n)).T, h, p)
    return ca.Function("held_steps", [xp, u, t, h, p], [X[:, -1]])
