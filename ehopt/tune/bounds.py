"""The LMI route's P-step: peak and H2 bounds of the frozen-time linear models at fixed gains.

* **Invariant ellipsoid / peak-to-peak bound**: with ``|w_j| <= 1`` and ``x' = A_i x + B_i w`` at
  every operating point i, the ellipsoid ``x' Q^-1 x <= 1`` is invariant if, for some alpha > 0
  and multipliers ``mu_ij >= 0`` with ``sum_j mu_ij <= alpha``,
  ``[[A_i Q + Q A_i' + alpha Q, B_i], [B_i', -diag(mu_i)]] <= 0`` (S-procedure on
  ``V' + alpha (V - 1) + sum_j mu_j (1 - w_j^2) <= 0``); then ``|e1| <= sqrt(c Q c')`` for all
  times from x(0) = 0. For fixed alpha the least bound over Q and mu has a closed form
  (:func:`peak_bound`), so the P-step is a scalar search over alpha; the SDP form
  (:func:`peak_bound_sdp`, cvxpy + Clarabel) is kept as the reference it is tested against.
* **H2 bound**: ``A_i X + X A_i' + B B' <= 0`` for every i gives ``X`` above each controllability
  Gramian, so ``trace(C_i X C_i')`` bounds the squared RMS of du/dt from the filtered noise
  (:func:`h2_bound`, exact by the Lyapunov equation at fixed gains).
* **e3 proxy** (:func:`e3_proxy`): the model's view of max |e3|, which the certified bound's e3
  input follows inside a solve.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
from scipy.linalg import solve_continuous_lyapunov

from .models import TIME_SCALE, Models

__all__ = ["peak_bound", "peak_bound_sdp", "output_peak", "e3_proxy", "h2_bound",
           "E3_PEAK_FACTOR"]

_EPS = 1e-7
_SOLVER = {"solver": "CLARABEL"}
_GOLDEN = (math.sqrt(5) - 1) / 2


class _PeakSDP:
    """min max_i c_i Q_i c_i' subject to each point's invariance LMI (parameters: A_i, B_i,
    c_i' c_i, alpha; DPP). One ellipsoid per frozen-time model: their common Lyapunov function
    would be a robust claim that the frozen-time approximation does not support anyway."""

    def __init__(self, n: int, m: int, count: int):
        import cvxpy as cp

        self.A = [cp.Parameter((n, n)) for _ in range(count)]
        self.B = [cp.Parameter((n, m)) for _ in range(count)]
        self.CC = [cp.Parameter((n, n)) for _ in range(count)]
        self.alpha = cp.Parameter(nonneg=True)
        self.Q = [cp.Variable((n, n), symmetric=True) for _ in range(count)]
        self.M = [cp.Variable(m, nonneg=True) for _ in range(count)]
        self.t = cp.Variable()
        cons = []
        for A, B, CC, Q, M in zip(self.A, self.B, self.CC, self.Q, self.M):
            lmi = cp.bmat([[A @ Q + Q @ A.T + self.alpha * Q, B], [B.T, -cp.diag(M)]])
            cons += [Q >> _EPS * np.eye(n), 0.5 * (lmi + lmi.T) << 0,
                     cp.sum(M) <= self.alpha, cp.sum(cp.multiply(CC, Q)) <= self.t]
        self.prob = cp.Problem(cp.Minimize(self.t), cons)

    def solve(self, models: Models, alpha: float):
        import cvxpy as cp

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
        for _ in range(3):
            c, d = hi - _GOLDEN * (hi - lo), lo + _GOLDEN * (hi - lo)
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


class _Channels:
    """``q_j(alpha) = c Q_j c'``, with ``Q_j`` the solution of ``(A + alpha/2) Q + Q (A +
    alpha/2)' + b_j b_j' = 0``, for every column b_j of B at once.

    ``c Q_j c' = int_0^inf (c exp((A + alpha/2) t) b_j)^2 dt``; with ``A = V diag(lam) V^-1``,
    ``g_ij = (c V)_i (V^-1 B)_ij``, it is ``-sum_ik g_ij g_kj / (lam_i + lam_k + alpha)``: one
    eigendecomposition per model, then a few microseconds per alpha (the P-step's line search
    evaluates it about 40 times per model). An ill-conditioned eigenvector matrix falls back to
    the Lyapunov equation of the dual, ``q_j = b_j' P b_j``.
    """

    def __init__(self, A: np.ndarray, B: np.ndarray, c: np.ndarray):
        self.A, self.B, self.c = A, B, c
        self.decay = math.inf
        self.modal = False
        lam, V = np.linalg.eig(A)
        self.decay = float(-lam.real.max())
        if np.linalg.cond(V) < 1e6:
            self.lam = lam
            self.g = (c @ V).ravel()[:, None] * np.linalg.solve(V, B)
            self.modal = True

    def __call__(self, alpha: float) -> np.ndarray:
        if self.modal:
            K = 1.0 / (self.lam[:, None] + self.lam[None, :] + alpha)
            q = -np.einsum("ij,ik,kj->j", self.g, K, self.g).real
        else:
            Ab = self.A + 0.5 * alpha * np.eye(self.A.shape[0])
            P = solve_continuous_lyapunov(Ab.T, -self.c.T @ self.c)
            q = np.einsum("ij,ik,kj->j", self.B, 0.5 * (P + P.T), self.B)
        return np.maximum(q, 0.0)

    def peak_sq(self, alpha: float) -> float:
        """``(sum_j sqrt(q_j))^2 / alpha``: the least ``c Q c'`` at this alpha."""
        return float(np.sum(np.sqrt(self(alpha)))) ** 2 / alpha


def _golden(f, lo: float, hi: float, iters: int) -> tuple[float, float]:
    """Minimise ``f(exp(s))`` over ``s`` in [lo, hi] by golden section: ``(alpha, value)``."""
    c, d = hi - _GOLDEN * (hi - lo), lo + _GOLDEN * (hi - lo)
    fc, fd = f(math.exp(c)), f(math.exp(d))
    for _ in range(iters):
        if fc < fd:
            hi, d, fd = d, c, fc
            c = hi - _GOLDEN * (hi - lo)
            fc = f(math.exp(c))
        else:
            lo, c, fc = c, d, fd
            d = lo + _GOLDEN * (hi - lo)
            fd = f(math.exp(d))
    return (math.exp(c), fc) if fc < fd else (math.exp(d), fd)


def _search(f, decay: float, hint: float | None, iters: int = 16) -> tuple[float, float]:
    """Least ``f(alpha)`` over ``(0, 2 decay)``: a log grid (narrow around ``hint`` if given),
    then golden section on the bracket of its best point (the bound is flat at its minimum:
    1 % in alpha is 1e-4 in the bound)."""
    top = 2 * decay * (1 - 1e-6)
    if hint is None:
        grid = np.geomspace(2e-4 * decay, top, 13)
    else:
        a0 = min(hint, 0.99 * top)
        grid = np.geomspace(a0 / 4, min(4 * a0, top), 5)
    vals = [f(float(a)) for a in grid]
    k = int(np.argmin(vals))
    a, v = _golden(f, math.log(grid[max(k - 1, 0)]), math.log(grid[min(k + 1, len(grid) - 1)]),
                   iters)
    return (a, v) if v < vals[k] else (float(grid[k]), vals[k])


def peak_bound(models: Models, alpha_hint: float | None = None, sdp: _PeakSDP | None = None):
    """Smallest peak |e1| bound [m] of the frozen-time models: the P-step, solved in closed form.

    For fixed alpha and multipliers mu > 0 the invariance LMI is, by a Schur complement,
    ``A Q + Q A' + alpha Q + B diag(mu)^-1 B' <= 0``. With ``A + alpha/2`` Hurwitz its least
    solution (in the PSD order, hence the least ``c Q c'``) is the Lyapunov solution
    ``Q = sum_j Q_j / mu_j``, so ``c Q c' = sum_j q_j / mu_j``; minimised over
    ``sum_j mu_j <= alpha`` (Cauchy-Schwarz) at ``mu_j = alpha sqrt(q_j) / S``,
    ``S = sum_j sqrt(q_j)``, it is ``S^2 / alpha``. That leaves a scalar search over alpha in
    ``(0, 2 decay)``. The same numbers the SDP gives, without an SDP solver (tested against
    :func:`peak_bound_sdp`, which, badly scaled, stopped 2.5x above this optimum on the rig).

    Returns ``(bound, alpha, Qs, Ms)`` (one ellipsoid matrix Q_i and multiplier vector per
    point, Q_i from the Lyapunov equation and the bound from ``c Q_i c'``); bound is inf when
    some model is unstable. ``alpha_hint`` narrows the bracket searched; ``sdp`` selects the SDP
    reference instead.
    """
    if sdp is not None:
        return peak_bound_sdp(sdp, models, alpha_hint)
    chans = [_Channels(A, B, c) for A, B, c in zip(models.A, models.B_pk, models.c_pk)]
    decay = min(ch.decay for ch in chans)
    if not decay > 0:
        return math.inf, None, None, None
    alpha, v = _search(lambda a: max(ch.peak_sq(a) for ch in chans), decay, alpha_hint)
    if not math.isfinite(v):
        return math.inf, None, None, None
    Qs, Ms = [], []
    for ch in chans:
        q = ch(alpha)
        S = float(np.sum(np.sqrt(q)))
        # mu_j = alpha sqrt(q_j)/S; a channel e1 does not see (q_j = 0) gets a small share so
        # that Q stays finite (it then costs a little in c Q c', which the bound below includes)
        w = np.sqrt(q) / S if S > 0 else np.full(len(q), 1.0 / len(q))
        w = np.maximum(w, 1e-6)
        M = alpha * w / w.sum()
        Ab = ch.A + 0.5 * alpha * np.eye(ch.A.shape[0])
        Q = solve_continuous_lyapunov(Ab, -(ch.B / M[None, :]) @ ch.B.T)
        Qs.append(0.5 * (Q + Q.T))
        Ms.append(M)
    worst_sq = max(float((c @ Q @ c.T).item()) for c, Q in zip(models.c_pk, Qs))
    return math.sqrt(max(worst_sq, 0.0)) + models.dc_part, alpha, Qs, Ms


def output_peak(A, B, c, alpha: float | None = None) -> tuple[float, float]:
    """Peak bound of the output ``c x`` of one frozen model (closed form of :func:`peak_bound`,
    its own alpha): ``(bound, alpha)``, bound inf if A is unstable. With ``alpha`` given it is
    evaluated there (a valid, possibly looser bound; for finite differences, where the
    envelope theorem makes the fixed alpha exact to first order)."""
    ch = _Channels(A, B, c)
    if not ch.decay > 0:
        return math.inf, math.nan
    if alpha is not None and alpha < 2 * ch.decay:
        return math.sqrt(ch.peak_sq(alpha)), alpha
    a, v = _search(ch.peak_sq, ch.decay, None)
    return math.sqrt(v), a


E3_PEAK_FACTOR = 4.5
"""Peak of Gaussian noise over a 20 s record at 2 kHz, in RMS units (``sqrt(2 ln 4e4)``)."""


def e3_proxy(models: Models, count: int, noisy: bool, alphas=None,
             gramians=None) -> tuple[np.ndarray, list]:
    """Per scenario, a model proxy of max |e3| [N]: the largest over its frozen models of the
    load-rate channel's peak bound (plus e3's share of the load, ``e3_dc``) and, on a noisy
    plant, ``E3_PEAK_FACTOR`` times e3's RMS from the noise model. NaN per scenario without an
    e3 row; also each point's alpha (pass them back for finite differences). ``gramians``: the
    H2 systems' Gramians if already computed (:func:`h2_bound`).

    The proxy is not a bound on the simulated e3 (the load is not worst case, nor is the
    noise bounded): :func:`ehopt.tune.lmi.solve_lmi` scales it to the simulation at the start
    gains, so that the certified bound's e3 input follows the gains inside a solve instead of
    lagging one solve behind. The two parts move differently with the gains (the load part
    with the s2 loop's speed, the noise part with the ESO's): on the rig preset the ratio of
    the simulated max |e3| to either part alone drifted by up to 3.4x between the start and a
    tuned gain set, to their sum by 1.3-1.9x.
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
            if gramians is not None:
                X = gramians[i]
            elif np.linalg.eigvals(models.A_h2[i]).real.max() >= 0:
                X = None
            else:
                X = solve_continuous_lyapunov(models.A_h2[i], -models.B_h2 @ models.B_h2.T)
            if X is None:
                v = math.inf
            else:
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
