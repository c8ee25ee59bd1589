"""Linearised closed loop with sensor-noise and load inputs, as CasADi Functions of the gains.

The tuning routes need, at operating points taken from a simulation, the frozen-time linear model ::

    dx' = A dx + B_f df + B_n n,     e1 = C_e dx,     u = C_u dx + D_n n

of the closed loop (plant + controller states that are not adaptive weights), where ``df`` is a
change of the rod force [N] and ``n = (n_y, n_p1, n_p2)`` the sensor noise on position [m] and the
two chamber pressures [Pa]. The law is rebuilt here with the *measured* state ``x + n`` (the
closed loop of :mod:`ehopt.closedloop` has no noise input), from the same controller class, so the
noise channels are exact derivatives of the law the simulator runs. The open loop broken at the
valve input (``u_applied`` fed from outside) gives the loop transfer ``H(s) = C_u (sI - A_ol)^-1
B_u`` whose crossover is the loop bandwidth.

Adaptive RBF weights (states named ``w_*``) are frozen at their operating values: their
adaptation gains make them orders of magnitude slower than the loop (an approximation, stated in
docs/tuning.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..closedloop import ClosedLoop
from ..controllers.base import ControlContext
from ..params import PlantParams
from ..plant import truth_rhs
from ..scenarios import ScenarioSignals

__all__ = ["LinearModel", "OperatingPoint", "build_linear_model", "loop_gain"]

NOISE_CHANNELS = ("y", "p1", "p2")
"""Measured signals that carry sensor noise (rows of ``n``)."""


@dataclass(frozen=True)
class OperatingPoint:
    """Closed-loop state, reference derivatives and rod force at one time of a simulation."""

    t: float
    x: np.ndarray
    reference: np.ndarray
    force: float


@dataclass(frozen=True)
class LinearModel:
    """Functions ``matrices(x, r, f, p) -> A, B_f, B_n, C_u, D_n, A_ol, B_u`` and their use.

    ``keep`` are the indices of the closed-loop states kept (adaptive weights dropped); the
    matrices are over those states. ``p`` is the closed loop's parameter vector (``ClosedLoop.pack``).
    """

    loop: ClosedLoop
    keep: tuple[int, ...]
    matrices: ca.Function
    gains_slice: slice

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self.loop.state_names[i] for i in self.keep)

    def at(self, op: OperatingPoint, p: np.ndarray) -> dict:
        """Numeric matrices at an operating point (dict of ndarrays)."""
        out = self.matrices(op.x, op.reference, op.force, p)
        keys = ("A", "B_f", "B_n", "C_u", "D_n", "A_ol", "B_u")
        return {k: np.asarray(v, dtype=float) for k, v in zip(keys, out)}


def build_linear_model(loop: ClosedLoop) -> LinearModel:
    """Rebuild ``loop``'s law on noisy measurements and differentiate it (see module docstring)."""
    ctrl = loop.controller
    sig = ScenarioSignals.build()
    p_plant, plant = PlantParams.symbols("plant")
    p_nom, nominal = PlantParams.symbols("nominal")
    p_gain, gains = ctrl.gains_type.symbols("gains")
    n_ref = len(sig.reference)
    xp = ca.SX.sym("xp", 4)
    noise = ca.SX.sym("n", len(NOISE_CHANNELS))
    ref = ca.SX.sym("r", n_ref)
    force = ca.SX.sym("f")
    u_ext = ca.SX.sym("u_ext")
    xm = ca.SX.sym("xm", 4)  # the law needs a purely symbolic measured state
    measured = ca.vertcat(xp[0] + noise[0], xp[1], xp[2] + noise[1], xp[3] + noise[2])
    ctx = ControlContext(
        t=sig.t,
        x=xm,
        nominal=nominal,
        reference=[ref[k] for k in range(n_ref)],
        u_applied=u_ext,
        x_dot=ca.SX.sym("xdot_unused", 4),
    )
    law = ctrl.build(ctx, gains)
    xc = law.state
    x = ca.vertcat(xp, xc)
    names = loop.state_names
    keep = tuple(i for i, nm in enumerate(names) if not nm.startswith("w_"))
    # closed loop (unsaturated: operating points are checked to be inside the valve limit)
    u = ca.substitute(law.u, xm, measured)
    xc_dot = ca.substitute(law.state_dot, xm, measured)
    f_cl = ca.vertcat(truth_rhs(xp, u, force, plant), ca.substitute(xc_dot, u_ext, u))
    f_ol = ca.vertcat(truth_rhs(xp, u_ext, force, plant), xc_dot)
    xk = ca.vertcat(*[x[i] for i in keep])
    fk = ca.vertcat(*[f_cl[i] for i in keep])
    fo = ca.vertcat(*[f_ol[i] for i in keep])
    p = ca.vertcat(p_plant, p_nom, p_gain, sig.p)
    zero = ca.DM.zeros(noise.numel())

    def j(expr, wrt):  # Jacobian at zero noise, the open loop at the closed loop's input
        d = ca.substitute(ca.jacobian(expr, wrt), u_ext, u)
        return ca.substitute(d, noise, zero)

    outs = [j(fk, xk), j(fk, force), j(fk, noise), j(u, xk), j(u, noise), j(fo, xk), j(fo, u_ext)]
    # the frozen weights keep their operating values: x is an input, only xk is differentiated
    fn = ca.Function("linear_model", [x, ref, force, p], outs, ["x", "r", "f", "p"],
                     ["A", "B_f", "B_n", "C_u", "D_n", "A_ol", "B_u"])
    if fn.has_free():
        raise ValueError(f"controller {ctrl.name!r}: linear model has free symbols {fn.free_sx()}")
    start = p_plant.numel() + p_nom.numel()
    return LinearModel(loop=loop, keep=keep, matrices=fn,
                       gains_slice=slice(start, start + p_gain.numel()))


def loop_gain(m: dict, omegas: np.ndarray) -> np.ndarray:
    """``|H(j w)|`` of the loop broken at the valve input, ``H = C_u (jw - A_ol)^-1 B_u``."""
    A, B, C = m["A_ol"], m["B_u"], m["C_u"]
    n = A.shape[0]
    out = np.empty(len(omegas))
    for k, w in enumerate(omegas):
        out[k] = abs((C @ np.linalg.solve(1j * w * np.eye(n) - A, B)).item())
    return out


def crossover(m: dict, lo: float = 1.0, hi: float = 1e5, n: int = 400) -> float:
    """Highest frequency [rad/s] on a log grid where ``|H(jw)|`` falls through 1."""
    w = np.geomspace(lo, hi, n)
    g = loop_gain(m, w)
    above = np.nonzero(g >= 1.0)[0]
    if len(above) == 0:
        return lo
    k = above[-1]
    if k == len(w) - 1:
        return hi
    # log-linear interpolation between the last point above 1 and the next
    a, b = np.log(g[k]), np.log(g[k + 1])
    return float(np.exp(np.log(w[k]) + (np.log(w[k + 1]) - np.log(w[k])) * a / (a - b)))
