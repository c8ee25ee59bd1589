"""Convex route: LMIs on the linearised error dynamics, gains by alternating P-steps and gain-steps.

**P-step** (analysis, exact for the frozen-time models at fixed gains):

* invariant ellipsoid / peak-to-peak bound: with ``|w_j| <= 1`` and ``x' = A_i x + B_i w`` at every
  operating point i, the ellipsoid ``x' Q^-1 x <= 1`` is invariant if, for some alpha > 0 and
  multipliers ``mu_ij >= 0`` with ``sum_j mu_ij <= alpha``,
  ``[[A_i Q + Q A_i' + alpha Q, B_i], [B_i', -diag(mu_i)]] <= 0`` (S-procedure on
  ``V' + alpha (V - 1) + sum_j mu_j (1 - w_j^2) <= 0``); then ``|e1| <= sqrt(c Q c')`` for all
  times from x(0) = 0. For fixed alpha the least bound over Q and mu has a closed form (one
  Lyapunov equation per point, :func:`peak_bound`), so the P-step is a scalar search over alpha;
  the SDP form (cvxpy + Clarabel, :func:`peak_bound_sdp`) is kept as the reference it is tested
  against.
* H2 bound: ``A_i X + X A_i' + B B' <= 0`` for every i gives ``X`` above each controllability
  Gramian, so ``trace(C_i X C_i')`` bounds the squared RMS of du/dt from the filtered noise.

**Gain-step** (the bilinear part; an SDP, cvxpy + Clarabel): with Q, X from the P-step, the
products ``A(z + dz)(Q + dQ)`` are linearised in ``(dz, dQ)`` (the ``dz dQ`` term dropped), as
are the certified-bound and loop-gain constraints (finite differences in the log-gains z),
inside a trust region; the step is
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

__all__ = ["LMIResult", "peak_bound", "peak_bound_sdp", "output_peak", "e3_proxy", "h2_bound",
           "solve_lmi"]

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


def peak_bound_sdp(sdp: _PeakSDP, models: Models, alpha_hint: float | None = None):
    """The P-step as an SDP over Q and mu for alpha on a line search (the reference that
    :func:`peak_bound`'s closed form is tested against; 13 SDP solves without a hint).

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


def _channel_weights(A: np.ndarray, B: np.ndarray, c: np.ndarray, alpha: float) -> np.ndarray:
    """``q_j = c Q_j c'`` with ``Q_j`` the solution of ``(A + alpha/2) Q + Q (A + alpha/2)' +
    b_j b_j' = 0``, for every column ``b_j`` at once: ``q_j = b_j' P b_j`` with ``P`` the dual
    (observability) solution ``(A + alpha/2)' P + P (A + alpha/2) + c' c = 0``."""
    Ab = A + 0.5 * alpha * np.eye(A.shape[0])
    P = solve_continuous_lyapunov(Ab.T, -c.T @ c)
    return np.maximum(np.einsum("ij,ik,kj->j", B, 0.5 * (P + P.T), B), 0.0)


def _peak_sq(models: Models, alpha: float) -> float:
    """``max_i (sum_j sqrt(q_ij))^2 / alpha``: the least ``c Q c'`` of the invariance LMI at this
    alpha (see :func:`peak_bound`)."""
    return max(float(np.sum(np.sqrt(_channel_weights(A, B, c, alpha)))) ** 2 / alpha
               for A, B, c in zip(models.A, models.B_pk, models.c_pk))


def peak_bound(models: Models, alpha_hint: float | None = None, sdp: _PeakSDP | None = None):
    """Smallest peak |e1| bound [m] of the frozen-time models: the P-step, solved in closed form.

    For fixed alpha and multipliers mu > 0 the invariance LMI is, by a Schur complement,
    ``A Q + Q A' + alpha Q + B diag(mu)^-1 B' <= 0``. With ``A + alpha/2`` Hurwitz its least
    solution (in the PSD order, hence the least ``c Q c'``) is the Lyapunov solution
    ``Q = sum_j Q_j / mu_j``, so ``c Q c' = sum_j q_j / mu_j``; minimised over
    ``sum_j mu_j <= alpha`` (Cauchy-Schwarz) at ``mu_j = alpha sqrt(q_j) / S``,
    ``S = sum_j sqrt(q_j)``, it is ``S^2 / alpha``. That leaves a scalar search over alpha in
    ``(0, 2 decay)``: a log grid, then golden section on the bracket of its best point. The same
    numbers the SDP gives, without an SDP solver (tested against :func:`peak_bound_sdp`).

    Returns ``(bound, alpha, Qs, Ms)`` (one ellipsoid matrix Q_i and multiplier vector per
    point); bound is inf when some model is unstable. ``alpha_hint`` only narrows the bracket
    searched; ``sdp`` selects the SDP reference instead.
    """
    if sdp is not None:
        return peak_bound_sdp(sdp, models, alpha_hint)
    decay = min(-np.linalg.eigvals(A).real.max() for A in models.A)
    if not decay > 0:
        return math.inf, None, None, None
    top = 2 * decay * (1 - 1e-6)
    if alpha_hint is None:
        grid = np.geomspace(2e-4 * decay, top, 17)
    else:
        a0 = min(alpha_hint, 0.99 * top)
        grid = np.geomspace(a0 / 4, min(4 * a0, top), 7)
    vals = [_peak_sq(models, float(a)) for a in grid]
    k = int(np.argmin(vals))
    lo, hi = math.log(grid[max(k - 1, 0)]), math.log(grid[min(k + 1, len(grid) - 1)])
    best_a, best_v = float(grid[k]), vals[k]
    g = (math.sqrt(5) - 1) / 2
    c, d = hi - g * (hi - lo), lo + g * (hi - lo)
    vc, vd = _peak_sq(models, math.exp(c)), _peak_sq(models, math.exp(d))
    for _ in range(24):  # bracket shrinks to 0.618^24 ~ 1e-5 of its log width
        if vc < vd:
            hi, d, vd = d, c, vc
            c = hi - g * (hi - lo)
            vc = _peak_sq(models, math.exp(c))
        else:
            lo, c, vc = c, d, vd
            d = lo + g * (hi - lo)
            vd = _peak_sq(models, math.exp(d))
    for a, v in ((math.exp(c), vc), (math.exp(d), vd)):
        if v < best_v:
            best_a, best_v = a, v
    if not math.isfinite(best_v):
        return math.inf, None, None, None
    Qs, Ms = [], []
    n = models.A[0].shape[0]
    for A, B, cc in zip(models.A, models.B_pk, models.c_pk):
        q = _channel_weights(A, B, cc, best_a)
        S = float(np.sum(np.sqrt(q)))
        # mu_j = alpha sqrt(q_j)/S; a channel e1 does not see (q_j = 0) gets a small share so
        # that Q stays finite (it then costs a little in c Q c', accounted below)
        w = np.sqrt(q) / S if S > 0 else np.full(len(q), 1.0 / len(q))
        w = np.maximum(w, 1e-6)
        M = best_a * w / w.sum()
        Ab = A + 0.5 * best_a * np.eye(n)
        Q = solve_continuous_lyapunov(Ab, -(B / M[None, :]) @ B.T)
        Qs.append(0.5 * (Q + Q.T))
        Ms.append(M)
    worst_sq = max(float((cc @ Q @ cc.T).item()) for cc, Q in zip(models.c_pk, Qs))
    return math.sqrt(max(worst_sq, 0.0)) + models.dc_part, best_a, Qs, Ms


def output_peak(A, B, c, alpha: float | None = None) -> tuple[float, float]:
    """Peak bound of the output ``c x`` of one frozen model (closed form of :func:`peak_bound`,
    its own alpha): ``(bound, alpha)``, bound inf if A is unstable. With ``alpha`` given it is
    evaluated there (a valid, possibly looser bound; for finite differences, where the
    envelope theorem makes the fixed alpha exact to first order)."""
    decay = -np.linalg.eigvals(A).real.max()
    if not decay > 0:
        return math.inf, math.nan

    def f(a):
        return float(np.sum(np.sqrt(_channel_weights(A, B, c, a)))) ** 2 / a

    if alpha is not None and alpha < 2 * decay:
        return math.sqrt(f(alpha)), alpha
    lo, hi = math.log(2e-4 * decay), math.log(2 * decay * (1 - 1e-6))
    g = (math.sqrt(5) - 1) / 2
    a, b = hi - g * (hi - lo), lo + g * (hi - lo)
    fa, fb = f(math.exp(a)), f(math.exp(b))
    for _ in range(30):  # quasi-convex in log(alpha) for one model
        if fa < fb:
            hi, b, fb = b, a, fa
            a = hi - g * (hi - lo)
            fa = f(math.exp(a))
        else:
            lo, a, fa = a, b, fb
            b = lo + g * (hi - lo)
            fb = f(math.exp(b))
    best = min((fa, a), (fb, b))
    return math.sqrt(best[0]), math.exp(best[1])


E3_PEAK_FACTOR = 4.5
"""Peak of Gaussian noise over a 20 s record at 2 kHz, in RMS units (``sqrt(2 ln 4e4)``)."""


def e3_proxy(models: Models, count: int, noisy: bool, alphas=None) -> tuple[np.ndarray, list]:
    """Per scenario, a model proxy of max |e3| [N]: the largest over its frozen models of the
    load-rate channel's peak bound (plus e3's share of the load, ``e3_dc``) and, on a noisy
    plant, ``E3_PEAK_FACTOR`` times e3's RMS from the noise model (Lyapunov). NaN per scenario
    without an e3 row; also each point's alpha (pass them back for finite differences).

    The proxy is not a bound on the simulated e3 (the load is not worst case, nor is the
    noise bounded): :func:`solve_lmi` scales it to the simulation at the start gains, so that
    the certified bound's e3 input follows the gains inside a solve instead of lagging one
    solve behind. The two parts move differently with the gains (the load part with the s2
    loop's speed, the noise part with the ESO's), which one scale factor on either alone did
    not follow (ratio to the simulation drifting 3x between start and result, against 1.3x).
    """
    out = np.full(count, np.nan)
    if models.c_e3 is None:
        return out, []
    used = []
    for i, (A, B, c) in enumerate(zip(models.A, models.B_pk, models.c_e3)):
        v, a = output_peak(A, B[:, :1], c, None if alphas is None else alphas[i])
        used.append(a)
        v += models.e3_dc[i]
        if noisy:
            Ah = models.A_h2[i]
            if np.linalg.eigvals(Ah).real.max() >= 0:
                v = math.inf
            else:
                X = solve_continuous_lyapunov(Ah, -models.B_h2 @ models.B_h2.T)
                ch = models.c_e3_h2[i]
                v += E3_PEAK_FACTOR * math.sqrt(max(float((ch @ X @ ch.T).item()), 0.0))
        k = models.scenario[i]
        out[k] = v if np.isnan(out[k]) else max(out[k], v)
    return out, used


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
    e3: np.ndarray | None = None
    e3_alphas: list | None = None
    linearised: dict | None = None  # the gain-step's data at this point (reused on rejection)


def solve_lmi(problem, modelset, cert_fn, *, target: float, max_iter: int = 30,
              progress=None, calibrate: float | None = None, e3_start=None,
              cert_target: float | None = None, rho0: float = 0.5,
              rho_min: float = 1e-2) -> LMIResult:
    """Alternate P-steps and gain-steps from the problem's start gains.

    Parameters
    ----------
    modelset : ModelSet
        Linear models at fixed operating points, as a function of the gains.
    cert_fn : callable
        ``cert_fn(gains, rounded=True, e3=None) -> predicted certified e1 bound [m]`` (the
        step-1 claim's formula; ``rounded=False``: without the claim's rounding, for
        derivatives; ``e3``: per scenario, the claim's e3 input [N] instead of the one measured
        at the start gains).
    target : float
        Bound the model's peak |e1| must respect [m] (the outer loop tightens it when the fine
        simulation exceeds ``--bound``).
    calibrate : float, optional
        The simulated max |e1| at the start gains [m]: the target is then scaled by the ratio of
        the LMI's peak bound to it (the LMIs give the trade-off's shape, the simulation its scale).
    e3_start : sequence of float, optional
        Per scenario, the claim's e3 input at the start gains (1.5 x the simulated max |e3|)
        [N]: the certified-bound prediction then takes e3 from :func:`e3_proxy` scaled to it,
        so it follows the gains (else e3 stays at its start value).
    cert_target : float, optional
        What the predicted certified bound must respect [m] (default ``problem.bound``; the
        driver asks for a margin below it, since the e3 proxy drifts by a few per cent).
    rho0, rho_min : float
        First trust-region radius on the log-gains, and the radius at which the iteration
        stops (1e-2: the gains move by less than 1 %).
    """
    start = time.perf_counter()
    names = problem.names
    lo = np.log([d.lo for d in problem.vary])
    hi = np.log([d.hi for d in problem.vary])
    m0 = modelset(problem.start)
    n, mpk = m0.A[0].shape[0], m0.B_pk[0].shape[1]
    gain_sdp = _GainSDP(n, mpk, len(m0.A), len(names), problem.objective,
                        names.index("omega_e") if "omega_e" in names else 0)
    wl = problem.loop_bandwidth_max
    solves, psteps = [0], [0]
    count, noisy = len(problem.scenarios), problem.noisy_plant
    e3_scale = None
    if e3_start is not None:
        proxy0, _ = e3_proxy(m0, count, noisy)
        ok = np.isfinite(proxy0) & (proxy0 > 0)
        if np.all(ok):
            e3_scale = np.asarray(e3_start, dtype=float) / proxy0

    def e3_of(mods, alphas=None):
        if e3_scale is None:
            return None, None
        proxy, used = e3_proxy(mods, count, noisy, alphas)
        return e3_scale * proxy, used

    def analyse(z, hint=None) -> _Point:
        gains = problem.gains(np.exp(z))
        mods = modelset(gains)
        pk, a, Q, M = peak_bound(mods, hint)
        h2, X = h2_bound(mods)
        e3, e3_alphas = e3_of(mods)
        psteps[0] += 1
        cert = cert_fn(gains, e3=e3) if e3 is None or np.all(np.isfinite(e3)) else math.inf
        return _Point(z, mods, pk, a, Q, M, h2, X, cert, e3, e3_alphas)

    def cert_smooth(gains, mods, alphas):
        e3, _ = e3_of(mods, alphas)
        return cert_fn(gains, rounded=False, e3=e3)

    cert_max = problem.bound if cert_target is None else cert_target

    def violation(pt: _Point) -> float:
        v = max(pt.peak / target - 1, 0) if math.isfinite(pt.peak) else 1e3
        v += max(pt.cert / cert_max - 1, 0)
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

    rho, history = rho0, []
    history.append(_record(0, pt, objective(pt), violation(pt)))
    it = 0
    for it in range(1, max_iter + 1):
        if pt.Q is None or pt.X is None:
            break
        if pt.linearised is None:
            pt.linearised = _linearise(problem, modelset, pt, lo, hi, target, cert_smooth, wl,
                                       ref_h2, cert_max)
        step = gain_sdp.solve(rho=rho, **pt.linearised)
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
        if rho < rho_min:
            break
    return LMIResult(
        values=np.exp(pt.z), peak_m=pt.peak, target_m=target, activity_bound=pt.h2,
        predicted_certified_m=pt.cert, loop_peak=pt.models.loop_peak, history=history,
        stats={"iterations": it, "sdp_solves": solves[0], "p_steps": psteps[0],
               "final_trust_region": rho, "violation": violation(pt),
               "e3_predicted_N": None if pt.e3 is None else pt.e3.tolist(),
               "wall_s": time.perf_counter() - start},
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


def _linearise(problem, modelset, pt, lo, hi, target, cert_smooth, wl, ref_h2,
               cert_max) -> dict:
    """The gain-step SDP's data at ``pt`` (see the module docstring): finite differences in the
    log-gains, coordinates in which each Q_i is the identity. Everything but the trust region,
    so a rejected step re-solves with a smaller one without recomputing it."""
    nz = len(pt.z)
    h = 1e-5
    base = pt.models
    diffs, dcert, dloop, dh2 = [], np.zeros(nz), np.zeros(nz), np.zeros(nz)
    # smooth (unrounded) certified bound, e3 proxy at this point's alphas (envelope theorem)
    cert0 = cert_smooth(problem.gains(np.exp(pt.z)), base, pt.e3_alphas)
    for j in range(nz):
        zj = pt.z.copy()
        zj[j] += h
        gj = problem.gains(np.exp(zj))
        mj = modelset(gj)
        diffs.append(mj)
        dcert[j] = (cert_smooth(gj, mj, pt.e3_alphas) - cert0) / h
        dh2[j] = (h2_bound(mj)[0] - pt.h2) / h
        if wl is not None:
            dloop[j] = (math.log(max(mj.loop_peak, 1e-300))
                        - math.log(max(base.loop_peak, 1e-300))) / h
    scale = max(target - base.dc_part, 1e-30)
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
        cl = c @ L / scale  # e1 in units of the target (c Q c' ~ 1e-6 m^2 made Clarabel's
        CCs.append(cl.T @ cl)  # tolerances loose: the peak SDP stopped 2.5x above its optimum)
        qs.append(float((cl @ cl.T).item()))
    loop = math.log(max(base.loop_peak, 1e-300)) if wl is not None else -1.0
    return dict(
        A=As, G=Gs, B=Bs, H=Hs, CC=CCs, q=np.array(qs), alpha=pt.alpha, peak_max=1.0,
        grad=dh2 / ref_h2, zlo=lo - pt.z, zhi=hi - pt.z,
        cert=pt.cert / cert_max - 1, dcert=dcert / cert_max,
        loop=loop, dloop=dloop,
    )
