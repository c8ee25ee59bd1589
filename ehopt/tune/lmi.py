"""Convex route: LMIs on the linearised error dynamics, gains by alternating P-steps and gain-steps.

**P-step** (analysis, exact for the frozen-time models at fixed gains; cvxpy + Clarabel):

* invariant ellipsoid / peak-to-peak bound: with ``|w_j| <= 1`` and ``x' = A_i x + B_i w`` at every
  operating point i, the ellipsoid ``x' Q^-1 x <= 1`` is invariant if, for some alpha > 0 and
  multipliers ``mu_ij >= 0`` with ``sum_j mu_ij <= alpha``,
  ``[[A_i Q + Q A_i' + alpha Q, B_i], [B_i', -diag(mu_i)]] <= 0`` (S-procedure on
  ``V' + alpha (V - 1) + sum_j mu_j (1 - w_j^2) <= 0``); then ``|e1| <= sqrt(c Q c')`` for all
  times from x(0) = 0. The bound is minimised over Q and mu for alpha on a line search.
* H2 bound: ``A_i X + X A_i' + B B' <= 0`` for every i gives ``X`` above each controllability
  Gramian, so ``trace(C_i X C_i')`` bounds the squared RMS of du/dt from the filtered noise.

**Gain-step** (the bilinear part): with Q, X from the P-step, the products ``A(z + dz)(Q + dQ)`` are
linearised in ``(dz, dQ)`` (the ``dz dQ`` term dropped), as are the certified-bound and
loop-gain constraints (finite differences in the log-gains z), inside a trust region; the step is
accepted only if a new P-step at ``z + dz`` confirms that the merit (objective plus weighted
constraint violation) decreased, otherwise the trust region halves.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, field

import cvxpy as cp
import numpy as np
from scipy.linalg import solve_continuous_lyapunov

from .models import TIME_SCALE, Models

__all__ = ["LMIResult", "peak_bound", "h2_bound", "solve_lmi"]

_EPS = 1e-7
_SOLVER = {"solver": "CLARABEL"}
PENALTY = 100.0


def _sym(n):
    return cp.Variable((n, n), symmetric=True)


class _PeakSDP:
    """min max_i c_i Q_i c_i' subject to each point's invariance LMI (parameters: A_i, B_i,
    c_i' c_i, alpha; DPP). One ellipsoid per frozen-time model: their common Lyapunov function
    would be a robust claim that the frozen-time approximation does not support anyway."""

    def __init__(self, n: int, m: int, count: int):
        self.A = [cp.Parameter((n, n)) for _ in range(count)]
        self.B = [cp.Parameter((n, m)) for _ in range(count)]
        self.CC = [cp.Parameter((n, n)) for _ in range(count)]
        self.alpha = cp.Parameter(nonneg=True)
        self.Q = [_sym(n) for _ in range(count)]
        self.M = [cp.Variable(m, nonneg=True) for _ in range(count)]
        self.t = cp.Variable()
        cons = []
        for A, B, CC, Q, M in zip(self.A, self.B, self.CC, self.Q, self.M):
            lmi = cp.bmat([[A @ Q + Q @ A.T + self.alpha * Q, B], [B.T, -cp.diag(M)]])
            cons += [Q >> _EPS * np.eye(n), 0.5 * (lmi + lmi.T) << 0,
                     cp.sum(M) <= self.alpha, cp.sum(cp.multiply(CC, Q)) <= self.t]
        self.prob = cp.Problem(cp.Minimize(self.t), cons)

    def solve(self, models: Models, alpha: float):
        for P, v in zip(self.A, models.A):
            P.value = v
        for P, v in zip(self.B, models.B_pk):
            P.value = v
        for P, c in zip(self.CC, models.c_pk):
            P.value = c.T @ c
        self.alpha.value = alpha
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                self.prob.solve(**_SOLVER)
        except cp.error.SolverError:
            return math.inf, None
        if self.prob.status not in ("optimal", "optimal_inaccurate"):
            return math.inf, None
        return float(self.t.value), ([Q.value.copy() for Q in self.Q],
                                     [M.value.copy() for M in self.M])


def peak_bound(sdp: _PeakSDP, models: Models, alpha_hint: float | None = None):
    """Smallest peak |e1| bound [m] of the frozen-time models, over a line search on alpha.

    Returns ``(bound, alpha, Qs, Ms)``; bound is inf when no alpha gives feasible LMIs.
    """
    decay = min(-np.linalg.eigvals(A).real.max() for A in models.A)
    if decay <= 0:
        return math.inf, None, None, None
    if alpha_hint is None:
        grid = 2 * decay * np.geomspace(1e-3, 0.9, 7)
    else:
        grid = [min(alpha_hint, 1.9 * decay)]  # the previous P-step's alpha (still valid)
    best = (math.inf, None, None)
    tried = {}
    for a in grid:
        v, sol = sdp.solve(models, float(a))
        tried[float(a)] = v
        if v < best[0]:
            best = (v, float(a), sol)
    if alpha_hint is None and best[1] is not None:  # golden section in log(alpha) around the best
        k = int(np.argmin([tried[float(a)] for a in grid]))
        lo, hi = math.log(grid[max(k - 1, 0)]), math.log(grid[min(k + 1, len(grid) - 1)])
        g = (math.sqrt(5) - 1) / 2
        for _ in range(3):
            c, d = hi - g * (hi - lo), lo + g * (hi - lo)
            vc, sc = sdp.solve(models, math.exp(c))
            vd, sd = sdp.solve(models, math.exp(d))
            for v, a, sol in ((vc, math.exp(c), sc), (vd, math.exp(d), sd)):
                if v < best[0]:
                    best = (v, a, sol)
            lo, hi = (lo, d) if vc < vd else (c, hi)
    v, a, sol = best
    if sol is None:
        return math.inf, None, None, None
    return math.sqrt(max(v, 0.0)) + models.dc_part, a, sol[0], sol[1]


def h2_bound(models: Models):
    """Worst RMS of du/dt [V/s] over the frozen models from the noise model, and each Gramian.

    For a fixed stable model the smallest X with ``A X + X A' + B B' <= 0`` is the controllability
    Gramian (the Lyapunov equation), so the P-step of the H2 part is solved exactly by it; the
    gain-step keeps the LMI form with X as a variable.
    """
    worst, Xs = 0.0, []
    for A, C in zip(models.A_h2, models.C_h2):
        if np.linalg.eigvals(A).real.max() >= 0:
            return math.inf, None
        X = solve_continuous_lyapunov(A, -models.B_h2 @ models.B_h2.T)
        X = 0.5 * (X + X.T)
        Xs.append(X)
        worst = max(worst, float(np.trace(C @ X @ C.T)))
    return TIME_SCALE * math.sqrt(max(worst, 0.0)), Xs


@dataclass
class LMIResult:
    """Outcome of the convex route."""

    values: np.ndarray
    peak_m: float
    target_m: float
    activity_bound: float
    predicted_certified_m: float
    loop_peak: float
    history: list = field(default_factory=list)
    stats: dict = field(default_factory=dict)


@dataclass
class _Point:
    z: np.ndarray
    models: Models
    peak: float
    alpha: float | None
    Q: np.ndarray | None
    M: list | None
    h2: float
    X: np.ndarray | None
    cert: float


def solve_lmi(problem, modelset, cert_fn, *, target: float, max_iter: int = 15,
              progress=None, calibrate: float | None = None) -> LMIResult:
    """Alternate P-steps and gain-steps from the problem's start gains.

    Parameters
    ----------
    modelset : ModelSet
        Linear models at fixed operating points, as a function of the gains.
    cert_fn : callable
        ``cert_fn(gains) -> predicted certified e1 bound [m]`` (the step-1 claim's formula).
    target : float
        Bound the model's peak |e1| must respect [m] (the outer loop tightens it when the fine
        simulation exceeds ``--bound``).
    calibrate : float, optional
        The simulated max |e1| at the start gains [m]: the target is then scaled by the ratio of
        the LMI's peak bound to it (the LMIs give the trade-off's shape, the simulation its scale).
    """
    start = time.perf_counter()
    names = problem.names
    lo = np.log([d.lo for d in problem.vary])
    hi = np.log([d.hi for d in problem.vary])
    m0 = modelset(problem.start)
    n, mpk = m0.A[0].shape[0], m0.B_pk[0].shape[1]
    peak_sdp = _PeakSDP(n, mpk, len(m0.A))
    gain_sdp = _GainSDP(n, mpk, len(m0.A), len(names), problem.objective,
                        names.index("omega_e") if "omega_e" in names else 0)
    wl = problem.loop_bandwidth_max
    solves = [0]

    def analyse(z, hint=None) -> _Point:
        gains = problem.gains(np.exp(z))
        mods = modelset(gains)
        pk, a, Q, M = peak_bound(peak_sdp, mods, hint)
        h2, X = h2_bound(mods)
        solves[0] += 13 if hint is None else 1
        return _Point(z, mods, pk, a, Q, M, h2, X, cert_fn(gains))

    def violation(pt: _Point) -> float:
        v = max(pt.peak / target - 1, 0) if math.isfinite(pt.peak) else 1e3
        v += max(pt.cert / problem.bound - 1, 0)
        if wl is not None:
            v += max(math.log(max(pt.models.loop_peak, 1e-300)), 0)
        return v

    def objective(pt: _Point) -> float:
        if problem.objective == "activity":
            return pt.h2 / ref_h2
        if problem.objective == "error":
            return pt.peak / problem.bound
        return float(np.exp(pt.z[names.index("omega_e")])) / problem.start.omega_e

    z = np.log(problem.values(problem.start))
    pt = analyse(z)
    if calibrate and math.isfinite(pt.peak):  # the model's conservatism at the start, divided out
        target = target * pt.peak / calibrate
    ref_h2 = pt.h2 if math.isfinite(pt.h2) and pt.h2 > 0 else 1.0

    def merit(p):
        return objective(p) + PENALTY * violation(p) if math.isfinite(p.h2) else math.inf

    rho, history = 0.5, []
    history.append(_record(0, pt, objective(pt), violation(pt)))
    it = 0
    for it in range(1, max_iter + 1):
        if pt.Q is None or pt.X is None:
            break
        step = _gain_step(gain_sdp, problem, modelset, pt, rho, lo, hi, target, cert_fn, wl,
                          ref_h2)
        solves[0] += 1
        if step is None:
            rho *= 0.5
        else:
            cand = analyse(pt.z + step, pt.alpha)
            if merit(cand) < merit(pt) - 1e-6 * abs(merit(pt)):
                pt, rho = cand, min(2 * rho, 2.0)
            else:
                rho *= 0.5
        history.append(_record(it, pt, objective(pt), violation(pt)))
        if progress:
            progress(it, max_iter)
        if rho < 1e-3:
            break
    return LMIResult(
        values=np.exp(pt.z), peak_m=pt.peak, target_m=target, activity_bound=pt.h2,
        predicted_certified_m=pt.cert, loop_peak=pt.models.loop_peak, history=history,
        stats={"iterations": it, "sdp_solves": solves[0], "final_trust_region": rho,
               "violation": violation(pt), "wall_s": time.perf_counter() - start},
    )


def _record(it, pt, obj, viol):
    return {"iteration": it, "objective": obj, "violation": viol, "peak_m": pt.peak,
            "activity_bound": pt.h2, "certified_m": pt.cert, "values": np.exp(pt.z).tolist()}


class _GainSDP:
    """The convexified gain-step as a parametrised (DPP) problem: compiled once, solved often.

    Variables: the log-gain step d, one dQ_i per point (in the coordinates where the P-step's
    Q_i is the identity), the multipliers and three slacks (model peak, certified bound, loop
    gain). ``vec(dA_i)`` and ``vec(dB_i)`` are ``G_i d`` and ``H_i d`` with the finite-difference
    sensitivities in G_i, H_i.
    """

    def __init__(self, n: int, m: int, count: int, nz: int, objective: str, omega_index: int):
        P = cp.Parameter
        self.A = [P((n, n)) for _ in range(count)]
        self.G = [P((n * n, nz)) for _ in range(count)]
        self.B = [P((n, m)) for _ in range(count)]
        self.H = [P((n * m, nz)) for _ in range(count)]
        self.CC = [P((n, n)) for _ in range(count)]
        self.q = P(count)
        self.alpha, self.peak_max = P(nonneg=True), P(nonneg=True)
        self.grad, self.rho = P(nz), P(nonneg=True)
        self.zlo, self.zhi = P(nz), P(nz)
        self.cert, self.dcert = P(), P(nz)
        self.loop, self.dloop = P(), P(nz)
        d = cp.Variable(nz)
        s = cp.Variable(3, nonneg=True)
        t = cp.Variable()
        cons = [cp.abs(d) <= self.rho, d >= self.zlo, d <= self.zhi]
        eye = np.eye(n)
        for i in range(count):
            dQ = _sym(n)
            dA = cp.reshape(self.G[i] @ d, (n, n), order="F")
            Bn = self.B[i] + cp.reshape(self.H[i] @ d, (n, m), order="F")
            top = self.A[i] + self.A[i] @ dQ + dA  # (A + dA)(I + dQ), the dA dQ term dropped
            M = cp.Variable(m, nonneg=True)
            lmi = cp.bmat([[top + top.T + self.alpha * (eye + dQ), Bn], [Bn.T, -cp.diag(M)]])
            cons += [eye + dQ >> _EPS * eye, 0.5 * (lmi + lmi.T) << 0,
                     cp.sum(M) <= self.alpha,
                     self.q[i] + cp.sum(cp.multiply(self.CC[i], dQ)) <= t]
        cons += [t <= self.peak_max * (1 + s[0]), self.cert + self.dcert @ d <= s[1],
                 self.loop + self.dloop @ d <= s[2]]
        if objective == "error":
            obj = t / self.peak_max
        elif objective == "omega":
            obj = d[omega_index]
        else:
            obj = self.grad @ d
        self.d = d
        self.prob = cp.Problem(cp.Minimize(obj + PENALTY * cp.sum(s)), cons)

    def solve(self, **values):
        for k, v in values.items():
            target = getattr(self, k)
            if isinstance(target, list):
                for p, x in zip(target, v):
                    p.value = x
            else:
                target.value = v
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                self.prob.solve(**_SOLVER)
        except cp.error.SolverError:
            return None
        if self.prob.status not in ("optimal", "optimal_inaccurate") or self.d.value is None:
            return None
        return np.asarray(self.d.value)


def _gain_step(sdp: _GainSDP, problem, modelset, pt, rho, lo, hi, target, cert_fn, wl, ref_h2):
    """One convexified step (see the module docstring); None if the SDP fails."""
    nz = len(pt.z)
    h = 1e-5
    base = pt.models
    diffs, dcert, dloop, dh2 = [], np.zeros(nz), np.zeros(nz), np.zeros(nz)
    for j in range(nz):
        zj = pt.z.copy()
        zj[j] += h
        gj = problem.gains(np.exp(zj))
        mj = modelset(gj)
        diffs.append(mj)
        dcert[j] = (cert_fn(gj) - pt.cert) / h
        dh2[j] = (h2_bound(mj)[0] - pt.h2) / h
        if wl is not None:
            dloop[j] = (math.log(max(mj.loop_peak, 1e-300))
                        - math.log(max(base.loop_peak, 1e-300))) / h
    # per point, coordinates in which Q_i is the identity (Q_i = L L')
    As, Gs, Bs, Hs, CCs, qs = [], [], [], [], [], []
    for i, (A, B, c, Q) in enumerate(zip(base.A, base.B_pk, base.c_pk, pt.Q)):
        L = np.linalg.cholesky(0.5 * (Q + Q.T))
        Li = np.linalg.inv(L)
        As.append(Li @ A @ L)
        Gs.append(np.column_stack([(Li @ (diffs[j].A[i] - A) @ L / h).ravel(order="F")
                                   for j in range(nz)]))
        Bs.append(Li @ B)
        Hs.append(np.column_stack([(Li @ (diffs[j].B_pk[i] - B) / h).ravel(order="F")
                                   for j in range(nz)]))
        cl = c @ L
        CCs.append(cl.T @ cl)
        qs.append(float((cl @ cl.T).item()))
    loop = math.log(max(base.loop_peak, 1e-300)) if wl is not None else -1.0
    return sdp.solve(
        A=As, G=Gs, B=Bs, H=Hs, CC=CCs, q=np.array(qs), alpha=pt.alpha,
        peak_max=max(target - base.dc_part, 1e-30) ** 2,
        grad=dh2 / ref_h2, rho=rho, zlo=lo - pt.z, zhi=hi - pt.z,
        cert=pt.cert / problem.bound - 1, dcert=dcert / problem.bound,
        loop=loop, dloop=dloop,
    )
