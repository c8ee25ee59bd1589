"""NLP route: IPOPT through the discretised closed loop, exact AD gradients, on windows.

Decision variables are the log-gains ``z`` (plus the epigraph variables of the objective and of
max |e3|). The closed loop is integrated by the simulator's own compiled-step construction
(RK4 ``mapaccum``, parameters as inputs) at a coarser step, over **windows** around the worst-error
times of the fine simulation at the start gains (each window starts from the fine simulation's
state there); the max |e1|, |u| and pressure constraints are epigraph constraints at every output
sample of the windows. The certified bound enters through the step-1 claim's own formula (the
s1 radius by unrolled Newton iterations), the loop bandwidth through the designed loop rates.
CasADi differentiates all of it exactly (forward mode: few decision variables, many
constraints); IPOPT uses a limited-memory Hessian.

The windows and the frozen initial states are approximations; :mod:`ehopt.tune.run` validates
every result on the fine grid over the whole horizon and re-solves with a tightened bound if needed.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ..jit import compile_functions
from ..nlpsol import IterationCallback
from ..observer import load_rate_bound
from .certify import ESO_POSITION_NOISE_L1
from .formulation import designed_rates

__all__ = ["NLPResult", "solve_nlp", "windows"]


@dataclass
class NLPResult:
    values: np.ndarray
    history: list = field(default_factory=list)
    windows: list = field(default_factory=list)
    stats: dict = field(default_factory=dict)


def windows(evals, width: float, count: int) -> list[tuple[int, int, int]]:
    """``(scenario index, first sample, last sample)``: per scenario, around the worst |e1| and,
    for ``count`` >= 2, the worst |e3| (the force-loop error the certified bound depends on), then
    further |e1| peaks, each ``width`` long (80 % before the peak)."""
    out = []
    for k, ev in enumerate(evals):
        res = ev.result
        dt = float(res.t[1] - res.t[0])
        n_before, n_after = int(0.8 * width / dt), int(0.2 * width / dt)
        signals = [np.abs(res["error"]).copy()]
        if "e3" in res.output_names:
            signals.append(np.abs(res["e3"]).copy())
        taken = np.zeros(len(res.t), dtype=bool)
        for j in range(count):
            sig = signals[min(j, len(signals) - 1)] if j < 2 else signals[0]
            sig = np.where(taken, 0, sig)
            i = int(np.argmax(sig))
            if sig[i] <= 0:
                break
            a, b = max(0, i - n_before), min(len(sig) - 1, i + n_after)
            out.append((k, a, b))
            taken[max(0, a - n_after):b + n_before] = True  # the next window elsewhere
    return out


def _s1_radius(mu, eta1, K1, rhs, iters: int = 40):
    """Newton from below on the concave increasing ``mu r + (2/pi) eta1 atan(K1 r) = rhs``."""
    c = 2 / math.pi * eta1
    r = rhs / (mu + c * K1)
    for _ in range(iters):
        f = mu * r + c * ca.atan(K1 * r) - rhs
        r = r - f / (mu + c * K1 / (1 + (K1 * r) ** 2))
    return r


def _rollout(problem, ev, dt: float, out_dt: float, n_samples: int):
    """``roll(x0, t0, noise_columns, p) -> X, Y`` over ``n_samples`` outputs, and the noise.

    The engine's own chunk construction (:mod:`ehopt.sim.chunks`, the differentiable form of a
    run): the continuous loop's for the ideal plant, the sampled loop's (ZOH, spool, noise as an
    input) for a rig; noise columns are the run's seeded sequence, sliced at the window.
    """
    from ..integrators import get_method

    if problem.rig.is_ideal:
        from ..sim.chunks import ideal_chunk_function

        chunk = ideal_chunk_function(ev.loop, get_method("rk4"), max(1, round(out_dt / dt)),
                                     n_samples)

        def roll(x0, t0, k0, p):
            T = t0 + ca.DM(out_dt * np.arange(n_samples)).T
            return chunk(x0, T, dt, p)
        return roll, None
    from ..rig.noise import noise_sequence
    from ..sim.sampled import SampledChunks

    sc = SampledChunks(ev.loop.controller, problem.rig, get_method("rk4"), dt,
                       max(1, round(out_dt / dt)), n_samples, "vm")
    chunk = sc.chunk_function()
    m = sc.samples_per_chunk
    dur = problem.duration or max(s.duration for s in problem.scenarios)
    noise = noise_sequence(problem.rig, int(math.ceil(dur / sc.period)) + m + 2, sc.period).T

    def roll(x0, t0, k0, p):
        return chunk(x0, t0, noise[:, k0:k0 + m], dt, p)
    return roll, sc.period


def solve_nlp(problem, ev, evals, *, width: float = 1.0, count: int = 2,
              dt: float | None = None, max_iter: int = 30, target: float | None = None,
              progress=None, backend: str = "auto", lm=None) -> NLPResult:
    """Solve the tuning NLP from ``problem.start`` (see the module docstring).

    The NLP is one Function ``F(x, p) -> (f, g)`` whose numeric data (window states and times,
    parameter vectors, scalings) are all in ``p``, so its compiled library (with its Jacobian) is
    cached by structure and reused by later runs.
    """
    clock = time.perf_counter()
    P = problem.plant
    target = problem.bound if target is None else target
    names = problem.names
    nz = len(names)
    loop = ev.loop
    rig = problem.rig
    if dt is None:  # one RK4 step per controller sample on a rig, twice the fine step otherwise
        dt = 1.0 / rig.sample_rate if rig.sample_rate > 0 else 2 * problem.dt
    out_dt = float(evals[0].result.t[1] - evals[0].result.t[0])
    wins = windows(evals, width, count)
    wins += [wins[-1]] * (count * len(evals) - len(wins))  # fixed structure
    n_samples = max(1, int(round(width / out_dt)))
    roll, period = _rollout(problem, ev, dt, out_dt, n_samples)
    oi = {n: i for i, n in enumerate(loop.output_names)}
    si = {n: i for i, n in enumerate(loop.state_names)}
    ga, ng = 2 * len(P.names()), len(problem.start.names())

    z, E3, tau = ca.MX.sym("z", nz), ca.MX.sym("E3"), ca.MX.sym("tau")
    pars, values = [], []

    def par(name, value):
        value = np.atleast_1d(np.asarray(value, dtype=float)).ravel()
        sym = ca.MX.sym(name, value.size)
        pars.append(sym)
        values.append(value)
        return sym

    gvec0 = problem.start.to_vector()
    gnames = problem.start.names()
    fixed = par("fixed_gains", gvec0)
    gains = [ca.exp(z[names.index(n)]) if n in names else fixed[i] for i, n in enumerate(gnames)]
    G = dict(zip(gnames, gains))
    gains_mx = ca.vertcat(*gains)
    E3_0 = max(1.5 * max(ev.max_abs_e3 for ev in evals), 1e-9)
    inv_bound, inv_u = par("inv_bound", 1 / problem.bound), par("inv_u", 1 / (problem.u_margin
                                                                              * P.input_limit))
    e3_scale = par("e3_scale", 1 / E3_0)
    cons, lbg, ubg, act_terms = [], [], [], []
    err_ub = 0.0 if problem.objective == "error" else target / problem.bound
    span = P.supply_pressure - P.return_pressure
    for w, (k, a, _b) in enumerate(wins):
        pw = par(f"p{w}", ev.pack(problem.start, problem.scenarios[k]))
        p = ca.vertcat(pw[:ga], gains_mx, pw[ga + ng:])
        res = evals[k].result
        a = max(0, min(a, len(res.t) - 1 - n_samples))
        x0 = par(f"x{w}", res.states[a])
        t0 = par(f"t{w}", res.t[a])
        k0 = 0 if period is None else int(round(res.t[a] / period))
        X, Y = roll(x0, t0, k0, p)
        X, Y = X[:, :n_samples], Y[:, :n_samples]
        e, u = Y[oi["error"], :], Y[oi["u"], :]
        shift = tau if problem.objective == "error" else 0
        cons += [ca.vec(e) * inv_bound - shift, -ca.vec(e) * inv_bound - shift]
        lbg += [-np.inf * np.ones(n_samples)] * 2
        ubg += [err_ub * np.ones(n_samples)] * 2
        cons.append(ca.vec(u) * inv_u)
        lbg.append(-np.ones(n_samples))
        ubg.append(np.ones(n_samples))
        for name in ("p1", "p2"):
            pr = (X[si[name], ::10] - P.return_pressure) / span
            cons.append(ca.vec(pr))
            lbg.append(np.zeros(pr.numel()))
            ubg.append(np.ones(pr.numel()))
        if "e3" in oi:
            e3 = ca.vec(1.5 * Y[oi["e3"], :]) * e3_scale
            cons += [e3 - E3, -e3 - E3]
            lbg += [-np.inf * np.ones(n_samples)] * 2
            ubg += [np.zeros(n_samples)] * 2
        du = (u[1:] - u[:-1]) / out_dt
        act_terms.append(ca.sumsqr(du) / (n_samples - 1))
    activity_sq = sum(act_terms) / len(act_terms)
    # certified bound by the claim's formula (2 % below the bound: the claim rounds up)
    nm = problem.noise
    for k, scen in enumerate(problem.scenarios):
        rate = par(f"rate{k}", load_rate_bound(scen, P.mass))
        D = 3.0 / G["omega_e"] * rate
        if problem.noisy_plant:
            D = D + G["omega_e"] ** 2 * ESO_POSITION_NOISE_L1 * nm.peak_factor * nm.sigma_y \
                + 2 * P.area * nm.peak_factor * nm.sigma_p / P.mass
        r = _s1_radius(G["mu"], G["eta1"], G["K1"], D + E3 / (e3_scale * P.mass))
        bnd = 1.1 * r / (G["c_e1"] + G["k1"])
        if problem.noisy_plant:
            bnd = bnd + nm.peak_factor * nm.sigma_y
        cons.append(bnd * inv_bound / 0.98)
        lbg.append([-np.inf])
        ubg.append([1.0])
    # loop bandwidth: every designed loop rate below the admissible fraction of the valve's
    wl = problem.loop_bandwidth_max
    if wl is not None:
        inv_wl = par("inv_w_limit", 1.0 / wl)
        for rate in designed_rates(G).values():
            cons.append(rate * inv_wl)
            lbg.append([-np.inf])
            ubg.append([1.0])
    xvar = ca.vertcat(z, E3, tau)
    pvar = ca.vertcat(*pars)
    pval = np.concatenate(values)
    if problem.objective == "activity":
        a_fun = ca.Function("a", [xvar, pvar], [activity_sq])
        x_start = np.concatenate([np.log(problem.values(problem.start)), [1.0, 1.0]])
        a0 = max(float(a_fun(x_start, pval)), 1e-30)
        obj = activity_sq / par("a0", a0)
        pvar, pval = ca.vertcat(*pars), np.concatenate(values)
    elif problem.objective == "error":
        obj = tau
    else:
        obj = z[names.index("omega_e")] - par("log_omega0", math.log(problem.start.omega_e))
        pvar, pval = ca.vertcat(*pars), np.concatenate(values)
    g = ca.vertcat(*cons)
    F = ca.Function("tune_nlp", [xvar, pvar], [obj, g], ["x", "p"], ["f", "g"])
    # Jacobian with respect to x only (forward mode, nz + 2 directions); the p blocks are
    # structurally zero. CasADi's external loader uses "jac_<name>" for the derivatives.
    f_out, g_out = ca.MX.sym("f", 1), ca.MX.sym("g", g.numel())
    J = ca.Function(
        "jac_tune_nlp", [xvar, pvar, f_out, g_out],
        [ca.jacobian(obj, xvar), ca.MX(1, pvar.numel()), ca.jacobian(g, xvar),
         ca.MX(g.numel(), pvar.numel())],
        ["x", "p", "out_f", "out_g"], ["jac_f_x", "jac_f_p", "jac_g_x", "jac_g_p"],
    )
    compiled = compile_functions([F, J], name="tune_nlp", backend=backend,
                                 flags=("-O1", "-fPIC", "-shared"))
    nlp_fun = compiled.functions["tune_nlp"]
    opts = {"ipopt": {"hessian_approximation": "limited-memory", "max_iter": max_iter,
                      "tol": 1e-4, "acceptable_tol": 1e-3, "acceptable_iter": 3,
                      "print_level": 0, "mu_strategy": "adaptive"},
            "print_time": False}
    if progress is not None:
        opts["iteration_callback"] = IterationCallback(lambda k, f: progress(k, max_iter),
                                                      xvar.numel(), g.numel(), "tune_progress")
    solver = ca.nlpsol("tune", "ipopt", nlp_fun, opts)
    lo = np.log([d.lo for d in problem.vary])
    hi = np.log([d.hi for d in problem.vary])
    x0 = np.concatenate([np.log(problem.values(problem.start)), [1.0, 1.0]])
    sol = solver(x0=x0, p=pval, lbx=np.concatenate([lo, [0.0, 0.0]]),
                 ubx=np.concatenate([hi, [1e3, 1e3]]),
                 lbg=np.concatenate([np.ravel(v) for v in lbg]),
                 ubg=np.concatenate([np.ravel(v) for v in ubg]))
    st = solver.stats()
    it = st.get("iterations", {})
    history = [{"iteration": i, "objective": float(o), "violation": float(v)}
               for i, (o, v) in enumerate(zip(it.get("obj", []), it.get("inf_pr", [])))]
    zs = np.asarray(sol["x"]).ravel()[:nz]
    return NLPResult(
        values=np.exp(zs), history=history, windows=[(problem.scenarios[k].name,
                                                      float(evals[k].result.t[a]),
                                                      float(evals[k].result.t[b]))
                                                     for k, a, b in wins],
        stats={"return_status": st.get("return_status"), "success": bool(st.get("success")),
               "iterations": int(st.get("iter_count", 0)), "windows": len(wins),
               "window_s": width, "nlp_dt": dt, "constraints": int(g.numel()),
               "objective": float(sol["f"]), "backend": compiled.backend,
               "compile_s": compiled.compile_s, "wall_s": time.perf_counter() - clock},
    )
