"""Convex route: LMIs on the linearised error dynamics, gains by alternating P-steps and gain-steps.

**P-step** (analysis at fixed gains, :mod:`ehopt.tune.bounds`): the invariant-ellipsoid peak
bound on e1 (closed form: one scalar search over alpha, no SDP), the H2 bound from the sensor
noise to du/dt (Lyapunov), and the e3 proxy of the certified bound's input.

**Gain-step** (the bilinear part; an SDP, cvxpy + Clarabel): with Q, X from the P-step, the
products ``A(z + dz)(Q + dQ)`` are linearised in ``(dz, dQ)`` (the ``dz dQ`` term dropped), as
are the certified-bound and loop-gain constraints (finite differences in the log-gains z),
inside a trust region; the step is accepted only if a new P-step at ``z + dz`` confirms that the
merit (objective plus weighted constraint violation) decreased, otherwise the trust region
halves. One parametrised (DPP) problem, canonicalised once per solve and re-solved with new
parameter values; the data of a rejected step's point is kept for the retry.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, field

import cvxpy as cp
import numpy as np

from .bounds import e3_proxy, h2_bound, peak_bound
from .models import Models

__all__ = ["LMIResult", "solve_lmi"]

_EPS = 1e-7
_SOLVERS = ({"solver": "CLARABEL", "equilibrate_enable": False}, {"solver": "CLARABEL"})
"""Clarabel without its equilibration first: the gain-step's data are scaled already (unit
ellipsoids, e1 in units of the target, log-gains), and on the rig preset it then converges in
12-14 interior-point iterations instead of 20-23, to the same step (1e-5 in the log-gains); the
default settings are the fallback if that fails."""
PENALTY = 100.0


def _sym(n):
    return cp.Variable((n, n), symmetric=True)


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

    def e3_of(mods, alphas=None, gramians=None):
        if e3_scale is None:
            return None, None
        proxy, used = e3_proxy(mods, count, noisy, alphas, gramians)
        return e3_scale * proxy, used

    def analyse(z, hint=None) -> _Point:
        gains = problem.gains(np.exp(z))
        mods = modelset(gains)
        pk, a, Q, M = peak_bound(mods, hint)
        h2, X = h2_bound(mods)
        e3, e3_alphas = e3_of(mods, gramians=X)
        psteps[0] += 1
        cert = cert_fn(gains, e3=e3) if e3 is None or np.all(np.isfinite(e3)) else math.inf
        return _Point(z, mods, pk, a, Q, M, h2, X, cert, e3, e3_alphas)

    def cert_smooth(gains, mods, alphas, gramians):
        e3, _ = e3_of(mods, alphas, gramians)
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
            # t is e1 in units of the target already (peak_max = 1 in _linearise); t / peak_max
            # would divide by a parameter, which is not DPP: cvxpy then canonicalised the whole
            # problem again at every solve (1.6 s of 2.2 s per gain-step on the rig)
            obj = t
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
        for settings in _SOLVERS:
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    self.prob.solve(**settings)
            except cp.error.SolverError:
                continue
            if self.prob.status in ("optimal", "optimal_inaccurate") and self.d.value is not None:
                return np.asarray(self.d.value)
        return None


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
    cert0 = cert_smooth(problem.gains(np.exp(pt.z)), base, pt.e3_alphas, pt.X)
    for j in range(nz):
        zj = pt.z.copy()
        zj[j] += h
        gj = problem.gains(np.exp(zj))
        mj = modelset(gj)
        diffs.append(mj)
        h2j, Xj = h2_bound(mj)
        dcert[j] = (cert_smooth(gj, mj, pt.e3_alphas, Xj) - cert0) / h
        dh2[j] = (h2j - pt.h2) / h
        if wl is not None:
            dloop[j] = (math.log(max(mj.loop_peak, 1e-300))
                        - math.log(max(base.loop_peak, 1e-300))) / h
    # the static part |C A^-1 B_f| F_max is constant in the SDP; on a plant the controller's
    # model does not match (a robust working set) it is no longer ~0 and can exceed the
    # target, which made the SDP's scale 1e-30 and Clarabel fail (dual cost 1e51). Its
    # dynamic part is then asked for a quarter of the target at least; the merit, which
    # includes the static part at the candidate gains, decides whether the step is taken
    scale = max(target - base.dc_part, 0.25 * target)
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
