"""Linearised closed loop with sensor-noise and load inputs, as CasADi Functions of the gains.

The tuning routes need, at operating points taken from a simulation, the frozen-time linear model ::

    dx' = A dx + B_f df + B_n n,     e1 = dx_1,     u = C_u dx + D_n n

of the closed loop, where ``df`` is a change of the rod force [N] and ``n = (n_y, n_p1, n_p2)`` the
sensor noise on position [m] and the two chamber pressures [Pa]. It is assembled from the rig's
own split loop (:func:`ehopt.rig.loop.build_sampled_loop`: ``plant`` with the spool states,
``measure``, ``law``, ``control_dot``), so the law, the ESO-velocity option and the valve are
exactly the ones the simulator runs. Approximations, stated in docs/tuning.md:

* the sampled controller is taken as continuous (its Euler-discretised ESO as the continuous ESO),
  and the zero-order hold as a delay of Ts/2 (first-order Pade, one extra state);
* the adaptive RBF weights (states ``w_*``) are frozen at their operating values (their
  adaptation is orders of magnitude slower than the loop);
* saturations are inactive at the operating points.

The open loop broken at the valve command, *without* the valve (the law assumes an ideal valve),
gives ``H(s) = C_u (sI - A_ol)^-1 B_u`` whose crossover is the loop bandwidth that must stay below
a fraction of the valve's.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..rig.loop import build_sampled_loop
from ..rig.params import RigParams

__all__ = ["LinearModel", "OperatingPoint", "build_linear_model", "loop_gain", "crossover"]


@dataclass(frozen=True)
class OperatingPoint:
    """Closed-loop state, time signals (reference derivatives, rod force, load) at one time."""

    t: float
    x: np.ndarray
    signals: np.ndarray


@dataclass(frozen=True)
class LinearModel:
    """``matrices(xp, xc, s, p) -> A, B_f, B_n, C_u, D_n, A_ol, B_u, C_ol`` (kept states).

    ``x`` of an operating point is the simulator's state; :meth:`at` picks the plant (with spool)
    and controller rows. ``p`` is the simulator's parameter vector (``loop.pack``).
    """

    loop: object
    keep: tuple[int, ...]
    n_plant: int
    n_control: int
    matrices: ca.Function
    e3_row: ca.Function | None = None
    """``e3_row(xp, xc, t, p)``: d e3/dx of the recorded force error (kept states, the ZOH lag
    included as 0), for the e3 input of the certified bound; None if the law records no e3."""

    def at(self, op: OperatingPoint, p: np.ndarray) -> dict:
        """Numeric matrices at an operating point (dict of ndarrays); ``C_e3`` when available."""
        xp = op.x[: self.n_plant]
        xc = op.x[self.n_plant: self.n_plant + self.n_control]
        out = self.matrices(xp, xc, op.signals, p)
        keys = ("A", "B_f", "B_n", "C_u", "D_n", "A_ol", "B_u", "C_ol")
        m = {k: np.asarray(v, dtype=float) for k, v in zip(keys, out)}
        if self.e3_row is not None:
            m["C_e3"] = np.asarray(self.e3_row(xp, xc, op.t, p), dtype=float)
        return m


def build_linear_model(controller, rig: RigParams | None = None) -> LinearModel:
    """Linearise the (rig) loop of ``controller`` (name or instance); see the module docstring."""
    rig = RigParams() if rig is None else rig
    L = build_sampled_loop(controller, valve_order=rig.valve_order, velocity=rig.velocity)
    fn = L.functions
    npar = fn["plant"].size1_in(3)
    n_p, n_k = L.n_plant, L.n_control
    ns = fn["signals"].size1_out(0)
    xp, xc = ca.SX.sym("xp", n_p), ca.SX.sym("xc", n_k)
    s, p, noise = ca.SX.sym("s", ns), ca.SX.sym("p", npar), ca.SX.sym("n", 3)
    force = s[ns - 2]
    xm = fn["measure"](xp, noise, p)
    u = fn["law"](xm, xc, s, p)
    names = L.state_names[n_p: n_p + n_k]
    keep_c = [i for i, nm in enumerate(names) if not nm.startswith("w_")]
    xck = ca.vertcat(*[xc[i] for i in keep_c])
    Ts = 1.0 / rig.sample_rate if rig.sample_rate > 0 else 0.0
    if Ts > 0:  # ZOH ~ delay Ts/2 ~ first-order Pade: lag l' = (4/Ts)(u - l), u_valve = 2 l - u
        lag = ca.SX.sym("zoh")
        u_valve = 2 * lag - u
        lag_dot = 4.0 / Ts * (u - lag)
    else:
        lag, u_valve, lag_dot = ca.SX(0, 1), u, ca.SX(0, 1)
    f_plant = fn["plant"](xp, u_valve, force, p)
    f_ctrl = fn["control_dot"](xm, xc, s, u, p)
    x = ca.vertcat(xp, xck, lag)
    f = ca.vertcat(f_plant, ca.vertcat(*[f_ctrl[i] for i in keep_c]), lag_dot)
    # open loop at the command, ideal valve: the plant's first four states driven by u_ext
    u_ext = ca.SX.sym("u_ext")
    xp4 = xp[:4]
    L0 = build_sampled_loop(controller, valve_order=0, velocity=rig.velocity)
    f_ol_p = L0.functions["plant"](xp4, u_ext, force, p)
    f_ol_c = fn["control_dot"](xm, xc, s, u_ext, p)
    x_ol = ca.vertcat(xp4, xck)
    f_ol = ca.vertcat(f_ol_p, ca.vertcat(*[f_ol_c[i] for i in keep_c]))
    zero = ca.DM.zeros(3)

    def j(expr, wrt):  # at zero noise; the open loop at the closed loop's command
        d = ca.substitute(ca.jacobian(expr, wrt), u_ext, u)
        d = ca.substitute(d, noise, zero)
        return ca.substitute(d, lag, u) if Ts > 0 else d

    outs = [j(f, x), j(f, force), j(f, noise), j(u, x), j(u, noise), j(f_ol, x_ol),
            j(f_ol, u_ext), j(u, x_ol)]
    mats = ca.Function("linear_model", [xp, xc, s, p], outs, ["xp", "xc", "s", "p"],
                       ["A", "B_f", "B_n", "C_u", "D_n", "A_ol", "B_u", "C_ol"])
    if mats.has_free():
        raise ValueError(f"linear model has free symbols {mats.free_sx()}")
    keep = tuple(range(n_p)) + tuple(n_p + i for i in keep_c)
    return LinearModel(loop=L, keep=keep, n_plant=n_p, n_control=n_k, matrices=mats,
                       e3_row=_e3_row(L, xp, xc, x, p))


def _e3_row(L, xp, xc, x, p) -> ca.Function | None:
    """d e3/dx of the loop's recorded ``e3`` (computed on the true state, so no noise term)."""
    if "e3" not in L.output_names:
        return None
    out = L.functions["outputs"]
    n_held = out.size1_in(0) - xp.numel() - xc.numel()
    t = ca.SX.sym("t")
    held = ca.SX.sym("held", n_held)
    e3 = out(ca.vertcat(xp, xc, held), t, p)[L.output_names.index("e3")]
    if ca.depends_on(e3, held):  # the held command is not a state of the linear model
        return None
    row = ca.jacobian(e3, x)  # x: kept plant and controller states, then the ZOH lag (if any)
    return ca.Function("e3_row", [xp, xc, t, p], [row], ["xp", "xc", "t", "p"], ["C_e3"])


def loop_gain(m: dict, omegas: np.ndarray) -> np.ndarray:
    """``|H(j w)|`` of the loop broken at the valve command (ideal valve)."""
    A, B, C = m["A_ol"], m["B_u"], m["C_ol"]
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
    a, b = np.log(g[k]), np.log(g[k + 1])
    return float(np.exp(np.log(w[k]) + (np.log(w[k + 1]) - np.log(w[k])) * a / (a - b)))
