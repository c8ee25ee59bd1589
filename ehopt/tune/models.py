"""Frozen-time linear models of the tuning problem at operating points, as functions of the gains.

For a gain vector (log-gains ``z`` of the varied gains) and each operating point (state of the
fine simulation at a few times of each scenario), :class:`ModelSet` gives

* the **peak system** ``xi' = A xi + B_pk w``, ``|w_j| <= 1``: the load-rate channel
  ``A^-1 B_f F'_max`` (the load enters through ``xi = x - x_ss(f)``, whose input is f', because the
  ESO's integral action makes the DC gain from f to e1 vanish; the remainder ``|C A^-1 B_f| F_max``
  is added to the bound) and the noise channels ``B_n diag(n_max)``; output ``e1 = xi_1``;
* the **H2 system** from unit white noise through a second-order noise filter (bandwidth and RMS
  of the noise model) to ``du/dt = C_u x' + D_n n'`` (no feedthrough, so the H2 norm is finite);
* the loop-bandwidth ratio: fastest designed loop rate over its limit.

All in balanced coordinates (one diagonal similarity for every point) and scaled time, so the SDPs
are well conditioned.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import matrix_balance

from ..observer import load_rate_bound
from .formulation import loop_bandwidth
from .linear import LinearModel, OperatingPoint, build_linear_model

__all__ = ["operating_points", "drop_common_mode", "ModelSet", "ModelUnion", "Models"]

TIME_SCALE = 1e3
"""Time unit of the SDPs [1/s]: eigenvalues of 1e1-1e4 1/s become 1e-2-1e1."""
ZETA = 0.7


def operating_points(problem, evals, lm: LinearModel,
                     per_scenario: int = 1) -> list[tuple[int, OperatingPoint]]:
    """``per_scenario`` evenly spaced times (after the soft start) plus the worst-error time."""
    signals = lm.loop.functions["signals"]
    vf = problem.plant.friction_velocity
    out = []
    for k, (scen, ev) in enumerate(zip(problem.scenarios, evals)):
        res = ev.result
        n = len(res.t)
        # away from velocity reversals: there the friction shape tanh(v/v_f) has a slope of
        # A_f/v_f and a frozen-time linearisation says nothing about the loop passing through
        moving = np.nonzero(np.abs(res["v"]) > 10 * vf)[0]
        moving = moving[moving >= n // 10] if np.any(moving >= n // 10) else np.arange(n)
        idx = set(moving[np.linspace(0, len(moving) - 1, per_scenario).astype(int)].tolist())
        worst = int(np.argmax(np.abs(res["error"])))
        idx.add(int(moving[np.argmin(np.abs(moving - worst))]))
        pv = lm.loop.pack(problem.plant, problem.start, scen, problem.rig, problem.nominal)
        for i in sorted(idx):
            t = float(res.t[i])
            s = np.asarray(signals(t, pv)).ravel()
            out.append((k, OperatingPoint(t=t, x=res.states[i].copy(), signals=s)))
    return out


def drop_common_mode(m: dict) -> dict:
    """Replace (p1, p2) by p_L = p1 - p2 and freeze the common mode p1 + p2.

    The common-mode pressure is unobservable in e1 and in u to first order (the law uses
    x3 = A p_L) and decays only through the valve's pressure sensitivity (about 0.5 1/s on the
    rig), which makes the invariant-ellipsoid LMI ill-posed without changing the bound on e1.
    With x = S z, z = (..., p_L, p_S, ...): A_z = S^-1 A S, and p_S's row and column are dropped.
    """
    n = m["A"].shape[0]
    S = np.eye(n)
    S[2:4, 2:4] = [[0.5, 0.5], [-0.5, 0.5]]  # p1 = (p_L + p_S)/2, p2 = (p_S - p_L)/2
    Si = np.linalg.inv(S)
    keep = [i for i in range(n) if i != 3]
    out = dict(m)
    out["A"] = (Si @ m["A"] @ S)[np.ix_(keep, keep)]
    for key in ("B_f", "B_n"):
        out[key] = (Si @ m[key])[keep]
    for key in ("C_u", "C_e3"):
        if key in m:
            out[key] = (m[key] @ S)[:, keep]
    return out


@dataclass
class Models:
    """Numeric models at one gain vector (lists over operating points)."""

    A: list
    B_pk: list
    c_pk: list
    A_h2: list
    B_h2: np.ndarray
    C_h2: list
    dc_part: float
    loop_peak: float
    stable: bool
    c_e3: list | None = None
    """Per point, the e3 row in the peak system's coordinates (None: the law records no e3)."""
    e3_dc: list | None = None
    """Per point, ``|C_e3 A^-1 B_f| F_max`` [N]: e3's share of the load itself."""
    c_e3_h2: list | None = None
    """Per point, the e3 row on the H2 system's state."""
    scenario: list | None = None
    """Per point, the index of its scenario."""


class ModelSet:
    """Linear models of a problem at fixed operating points, evaluated at any gains."""

    def __init__(self, problem, evals, lm: LinearModel | None = None):
        self.problem = problem
        self.lm = lm or build_linear_model(problem.controller, problem.rig)
        self.ops = operating_points(problem, evals, self.lm)
        P, noise = problem.plant, problem.noise
        self.fdot_max = [P.mass * load_rate_bound(s, P.mass) for s in problem.scenarios]
        self.f_max = [abs(s.load_step) + abs(s.load_sine) for s in problem.scenarios]
        self.n_max = noise.peak_factor * noise.sigmas
        self._T = None
        self._L = []

    def _raw(self, gains, k, op):
        pb = self.problem
        return self.lm.at(op, self.lm.loop.pack(pb.plant, gains, pb.scenarios[k], pb.rig,
                                                pb.nominal))

    def __call__(self, gains) -> Models:
        noise = self.problem.noise
        raws = [(k, drop_common_mode(self._raw(gains, k, op))) for k, op in self.ops]
        if self._T is None:  # one similarity for all points and all gains of this run
            _, T = matrix_balance(raws[0][1]["A"], permute=False, separate=True)
            self._T = T[0] if isinstance(T, tuple) else T
        T = self._T
        s = TIME_SCALE
        n = raws[0][1]["A"].shape[0]
        nn = len(self.n_max)
        wn = noise.bandwidth / s
        g = math.sqrt(4 * ZETA * wn**3)  # unit-variance filter output
        A_l, Bpk_l, Ah_l, Ch_l, c_l = [], [], [], [], []
        e3_l, e3dc_l, e3h_l = [], [], []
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
            # per-point coordinates in which the peak system's Gramian is the identity (fixed at
            # the first gains of the run): the ellipsoid is then round and the SDP well posed
            i = len(A_l)
            if len(self._L) <= i:
                self._L.append(_gramian_root(As, Bpk))
            Lg = self._L[i]
            Lgi = np.linalg.inv(Lg)
            A_l.append(Lgi @ As @ Lg)
            Bpk_l.append(Lgi @ Bpk)
            c_l.append(T[0] * Lg[0][None, :])  # e1 [m] = T_0 xi_0
            if "C_e3" in m:  # e3 [N] = C_e3 x = (C_e3 T) xi
                Ce3 = m["C_e3"] * T[None, :]
                e3_l.append(Ce3 @ Lg)
                e3h_l.append(np.hstack([Ce3, np.zeros((1, 2 * nn))]))  # on [x, eta, eta']
                e3dc_l.append(abs((Ce3 @ Ainv_Bf).item()) * self.f_max[k])
            Ah_l.append(Ah)
            Ch_l.append(Ch)

        wl = self.problem.loop_bandwidth_max
        if wl is not None:  # the loop-bandwidth constraint: fastest designed rate / its limit
            peak = loop_bandwidth(gains) / wl
        Bh = np.zeros((n + 2 * nn, nn))
        Bh[n + nn:, :] = g * np.eye(nn)
        return Models(A=A_l, B_pk=Bpk_l, c_pk=c_l, A_h2=Ah_l, B_h2=Bh, C_h2=Ch_l, dc_part=dc,
                      loop_peak=peak, stable=stable,
                      c_e3=e3_l if len(e3_l) == len(A_l) else None, e3_dc=e3dc_l,
                      c_e3_h2=e3h_l,
                      scenario=[k for k, _ in raws])



class ModelUnion:
    """The frozen models of several plants (one :class:`ModelSet` each) as one set of points.

    Every bound of the LMI route is a maximum over points (peak, H2, e3 proxy per scenario), so
    the union makes each of them the worst case over the plants: a robust request's working set.
    """

    def __init__(self, sets: list[ModelSet]):
        if not sets:
            raise ValueError("ModelUnion needs at least one ModelSet")
        self.sets = list(sets)
        self.problem = sets[0].problem
        self.lm = sets[0].lm

    def __call__(self, gains) -> Models:
        parts = [m(gains) for m in self.sets]
        if len(parts) == 1:
            return parts[0]

        def cat(name):
            vals = [getattr(p, name) for p in parts]
            return None if any(v is None for v in vals) else [x for v in vals for x in v]

        return Models(A=cat("A"), B_pk=cat("B_pk"), c_pk=cat("c_pk"), A_h2=cat("A_h2"),
                      B_h2=parts[0].B_h2, C_h2=cat("C_h2"),
                      dc_part=max(p.dc_part for p in parts),
                      loop_peak=max(p.loop_peak for p in parts),
                      stable=all(p.stable for p in parts), c_e3=cat("c_e3"),
                      e3_dc=cat("e3_dc"), c_e3_h2=cat("c_e3_h2"), scenario=cat("scenario"))


def _gramian_root(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Cholesky factor of the controllability Gramian (regularised), or I if A is unstable."""
    from scipy.linalg import solve_continuous_lyapunov

    if np.linalg.eigvals(A).real.max() >= 0:
        return np.eye(A.shape[0])
    X = solve_continuous_lyapunov(A, -B @ B.T)
    X = 0.5 * (X + X.T) + 1e-9 * np.trace(X) * np.eye(A.shape[0])
    return np.linalg.cholesky(X)
