"""Frozen-time linear models of the tuning problem at operating points, as functions of the gains.

For a gain vector (log-gains ``z`` of the varied gains) and each operating point (state of the
fine simulation at a few times of each scenario), :class:`ModelSet` gives

* the **peak system** ``xi' = A xi + B_pk w``, ``|w_j| <= 1``: the load-rate channel
  ``A^-1 B_f F'_max`` (the load enters through ``xi = x - x_ss(f)``, whose input is f', because the
  ESO's integral action makes the DC gain from f to e1 vanish; the remainder ``|C A^-1 B_f| F_max``
  is added to the bound) and the noise channels ``B_n diag(n_max)``; output ``e1 = xi_1``;
* the **H2 system** from unit white noise through a second-order noise filter (bandwidth and RMS
  of the noise model) to ``du/dt = C_u x' + D_n n'`` (no feedthrough, so the H2 norm is finite);
* the loop gain ``|H(jw)|`` above the admissible crossover.

All in balanced coordinates (one diagonal similarity for every point) and scaled time, so the SDPs
are well conditioned.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import matrix_balance

from ..observer import load_rate_bound
from ..scenarios import ScenarioSignals
from .linear import LinearModel, OperatingPoint, build_linear_model, loop_gain

__all__ = ["operating_points", "ModelSet", "Models"]

TIME_SCALE = 1e3
"""Time unit of the SDPs [1/s]: eigenvalues of 1e1-1e4 1/s become 1e-2-1e1."""
ZETA = 0.7


def operating_points(problem, evals, per_scenario: int = 1) -> list[tuple[int, OperatingPoint]]:
    """``per_scenario`` evenly spaced times (after the soft start) plus the worst-error time."""
    ref, _ = ScenarioSignals.build().functions()
    out = []
    for k, (scen, ev) in enumerate(zip(problem.scenarios, evals)):
        res = ev.result
        n = len(res.t)
        idx = set(np.linspace(n // 10, n - 1, per_scenario).astype(int).tolist())
        idx.add(int(np.argmax(np.abs(res["error"]))))
        sv = scen.to_vector()
        for i in sorted(idx):
            t = float(res.t[i])
            r = np.asarray(ref(t, sv)).ravel()
            force = float(scen.load_sign * res["load"][i])
            out.append((k, OperatingPoint(t=t, x=res.states[i].copy(), reference=r, force=force)))
    return out


@dataclass
class Models:
    """Numeric models at one gain vector (lists over operating points)."""

    A: list
    B_pk: list
    A_h2: list
    B_h2: np.ndarray
    C_h2: list
    dc_part: float
    loop_peak: float
    stable: bool


class ModelSet:
    """Linear models of a problem at fixed operating points, evaluated at any gains."""

    def __init__(self, problem, loop, evals, lm: LinearModel | None = None):
        self.problem = problem
        self.loop = loop
        self.lm = lm or build_linear_model(loop)
        self.ops = operating_points(problem, evals)
        P, noise = problem.plant, problem.noise
        self.fdot_max = [P.mass * load_rate_bound(s, P.mass) for s in problem.scenarios]
        self.f_max = [abs(s.load_step) + abs(s.load_sine) for s in problem.scenarios]
        self.n_max = noise.peak_factor * noise.sigmas
        wl = problem.loop_bandwidth_max
        self.omegas = None if wl is None else wl * np.geomspace(1, 30, 8)
        self._T = None

    def _raw(self, gains, k, op):
        p = self.loop.pack(self.problem.plant, gains, self.problem.scenarios[k])
        return self.lm.at(op, p)

    def __call__(self, gains) -> Models:
        noise = self.problem.noise
        raws = [(k, self._raw(gains, k, op)) for k, op in self.ops]
        if self._T is None:  # one similarity for all points and all gains of this run
            _, T = matrix_balance(raws[0][1]["A"], permute=False, separate=True)
            self._T = T[0] if isinstance(T, tuple) else T
        T = self._T
        s = TIME_SCALE
        n = raws[0][1]["A"].shape[0]
        nn = len(self.n_max)
        wn = noise.bandwidth / s
        g = math.sqrt(4 * ZETA * wn**3)  # unit-variance filter output
        A_l, Bpk_l, Ah_l, Ch_l = [], [], [], []
        dc, peak, stable = 0.0, 0.0, True
        for k, m in raws:
            A = (m["A"] * T[None, :]) / T[:, None]  # x = T xi
            Bf, Bn = m["B_f"] / T[:, None], m["B_n"] / T[:, None]
            Cu = m["C_u"] * T[None, :]
            if np.linalg.eigvals(A).real.max() >= 0:
                stable = False
            As = A / s
            Ainv_Bf = np.linalg.solve(A, Bf)
            dc = max(dc, abs((Ainv_Bf[0] * T[0]).item()) * self.f_max[k])
            Bpk = Ainv_Bf * self.fdot_max[k] / s
            if self.problem.noisy_plant:  # the ideal plant has no sensor noise to bound
                Bpk = np.hstack([Bpk, Bn * self.n_max[None, :] / s])
            # H2 system on [x, eta, eta'] (eta: unit-variance filtered noise), time scaled
            sig = noise.sigmas
            Ah = np.zeros((n + 2 * nn, n + 2 * nn))
            Ah[:n, :n] = As
            Ah[:n, n:n + nn] = Bn * sig[None, :] / s
            Ah[n:n + nn, n + nn:] = np.eye(nn)
            Ah[n + nn:, n:n + nn] = -wn**2 * np.eye(nn)
            Ah[n + nn:, n + nn:] = -2 * ZETA * wn * np.eye(nn)
            # du/dt in V per scaled time unit: C_u x' + D_n n'
            Ch = np.hstack([Cu @ As, Cu @ (Bn * sig[None, :]) / s, m["D_n"] * sig[None, :]])
            A_l.append(As)
            Bpk_l.append(Bpk)
            Ah_l.append(Ah)
            Ch_l.append(Ch)
            if self.omegas is not None:
                peak = max(peak, float(loop_gain(m, self.omegas).max()))
        Bh = np.zeros((n + 2 * nn, nn))
        Bh[n + nn:, :] = g * np.eye(nn)
        return Models(A=A_l, B_pk=Bpk_l, A_h2=Ah_l, B_h2=Bh, C_h2=Ch_l, dc_part=dc,
                      loop_peak=peak, stable=stable)

    @property
    def e1_scale(self) -> float:
        """e1 = T[0] xi_1 [m per balanced unit]."""
        return float(self._T[0])
