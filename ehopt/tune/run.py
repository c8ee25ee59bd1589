"""Driver: solve, validate on the fine grid, certify, and re-solve with a tighter bound if needed.

Every returned gain set is re-simulated at the fine step over the whole horizon of every scenario
and its step-1 claims are proved by the sound verifier; a result is accepted only when every
constraint of :func:`ehopt.tune.formulation.violations` holds. Otherwise the solver's own bound
is tightened by the ratio it missed by (both solvers work on approximations: windows for the NLP,
frozen-time linear models for the LMIs) and it runs again from the best gains so far, at most
``outer`` times; then the request is infeasible and the binding constraint is named.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import numpy as np

from ..errors import EhoptError
from .certify import E3_FACTOR, CertifiedBound, certify, d1_bound, predicted_bound, worst
from .formulation import (
    Evaluator,
    ScenarioEval,
    TuningProblem,
    designed_rates,
    loop_bandwidth,
    violations,
)
from .linear import build_linear_model, crossover
from .models import ModelSet, ModelUnion, operating_points

__all__ = ["TuningOutcome", "Infeasible", "tune", "crossover_at_command", "CERT_MARGIN"]

CERT_MARGIN = 0.95
"""The LMI route asks its predicted certified bound for this fraction of ``--bound``: the e3
input it predicts (``ehopt.tune.lmi.e3_proxy``) missed the re-simulated one by 4-6 % on the
rig preset, and a miss costs a whole further solve."""


class Infeasible(EhoptError):
    """No gain set met every constraint; ``binding`` names the first violated one."""

    def __init__(self, binding: tuple, outcome: TuningOutcome):
        name, value, limit, unit = binding
        super().__init__(
            f"infeasible: constraint '{name}' binds ({_fmt(value)} against the limit "
            f"{_fmt(limit)} {unit}); no gains written"
        )
        self.binding = binding
        self.outcome = outcome


def _fmt(v):
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    return f"{v:.4g}" if isinstance(v, float) else str(v)


@dataclass
class TuningOutcome:
    """Everything ``tuning.json`` reports."""

    problem: TuningProblem
    gains: object
    before: list
    after: list
    certified_before: list
    certified_after: list
    bandwidth_before: float | None
    bandwidth_after: float | None
    crossover: tuple = (None, None)
    solver: dict = field(default_factory=dict)
    history: list = field(default_factory=list)
    outer: list = field(default_factory=list)
    wall_s: float = 0.0
    feasible: bool = True
    binding: tuple | None = None
    working_after: list = field(default_factory=list)
    """Per plant of the working set (the first: the problem's own), the fine-grid figures of
    the returned gains."""

    @property
    def certified_bound_m(self) -> float | None:
        return worst(self.certified_after)

    def to_json(self) -> dict:
        pb = self.problem
        per = {}
        for b, a, cb, ca_ in zip(self.before, self.after, self.certified_before,
                                 self.certified_after):
            per[a.scenario] = {"before": {**b.summary(), "certified_bound_m": cb.bound_m},
                               "after": {**a.summary(), "certified_bound_m": ca_.bound_m},
                               "certificate": ca_.to_dict()}
        return {
            "controller": pb.controller,
            "method": self.solver.get("method"),
            "objective": pb.objective,
            "bound_m": pb.bound,
            "vary": {d.name: [d.lo, d.hi] for d in pb.vary},
            "gains_before": pb.start.to_dict(),
            "gains": self.gains.to_dict(),
            "scenarios": per,
            "certified_bound_m": self.certified_bound_m,
            "loop_bandwidth_rad_s": {"before": self.bandwidth_before,
                                     "after": self.bandwidth_after,
                                     "limit": pb.loop_bandwidth_max,
                                     "definition": "fastest designed loop rate: max(c_e1 + k1, "
                                     "mu + (2/pi) eta1 K1, mu2 + (2/pi) eta2 K2)"},
            "crossover_at_command_rad_s": {"before": self.crossover[0],
                                           "after": self.crossover[1]},
            "constraints": {"u_max_V": pb.u_margin * pb.plant.input_limit,
                            "omega_max_rad_s": pb.omega_max,
                            "pressure_range_Pa": [pb.plant.return_pressure,
                                                  pb.plant.supply_pressure]},
            "feasible": self.feasible,
            "binding_constraint": None if self.binding is None else self.binding[0],
            "solver": self.solver,
            "outer_iterations": self.outer,
            "history": self.history,
            "wall_s": self.wall_s,
        }


def crossover_at_command(problem: TuningProblem, lm, gains, evals) -> float:
    """Largest crossover [rad/s] of the loop broken at the valve command (ideal valve) over the
    operating points of ``evals`` (a diagnostic: the law's model inversion keeps it near the
    hydraulic frequency whatever the gains, so it is reported, not constrained)."""
    out = 0.0
    for k, op in operating_points(problem, evals, lm, per_scenario=1):
        p = lm.loop.pack(problem.plant, gains, problem.scenarios[k], problem.rig,
                         problem.nominal)
        out = max(out, crossover(lm.at(op, p)))
    return out


def _cert_predictor(problem: TuningProblem, e3s: list[float], noise):
    E3 = [E3_FACTOR * e for e in e3s]

    def predict(g, rounded: bool = True, e3=None):
        return max(predicted_bound(g, d1_bound(g.omega_e, s, problem.plant, noise), e,
                                   problem.plant.mass, noise, rounded)
                   for s, e in zip(problem.scenarios, E3 if e3 is None else e3))
    return predict


def _set_violations(working, evals_set, extra):
    """Constraints violated on any plant of the working set (the first plant: no label)."""
    out = []
    for k, (pb, evals) in enumerate(zip(working, evals_set)):
        for v in violations(pb, evals, extra if k == 0 else None):
            out.append(v if k == 0 else (v[0][:-1] + f", plant {k})" if v[0].endswith(")")
                                         else f"{v[0]} (plant {k})", *v[1:]))
    return out


def set_e3(evals_set) -> list[float]:
    """Per scenario, the largest simulated max |e3| [N] over the working set."""
    return [max(evals[k].max_abs_e3 for evals in evals_set) for k in range(len(evals_set[0]))]


def _merged(evals_set) -> list[ScenarioEval]:
    """The first plant's evaluations with max |e3| the largest over the set (certificate input)."""
    return [replace(ev, max_abs_e3=e3) for ev, e3 in zip(evals_set[0], set_e3(evals_set))]


_RATE_GAINS = {"e1": ("k1", "c_e1"), "s1": ("mu", "eta1"), "s2": ("mu2", "K2")}


def within_bandwidth(problem: TuningProblem, gains):
    """``gains`` with every designed loop rate above the loop-bandwidth limit scaled onto it
    (0.1 % inside), through that loop's varied gains. The LMI route constrains the rate through
    a linearisation in the log-gains and a penalty, and ended 0.3 % above the limit on a robust
    set: a miss that no retightening of the error target would correct."""
    wl = problem.loop_bandwidth_max
    if wl is None:
        return gains
    rates = designed_rates(gains.to_dict())
    changes = {}
    for loop, names in _RATE_GAINS.items():
        if rates[loop] > wl:
            f = 0.999 * wl / rates[loop]
            changes.update({n: getattr(gains, n) * f for n in names if n in problem.names})
    return gains.replace(**changes) if changes else gains


def certify_set(problem: TuningProblem, gains, evals_set, working, noise, copts: dict):
    """Certificates of ``gains`` given the working set's runs: with a box (``copts["box"]``,
    :func:`ehopt.tune.certify.certify`) the set's max |e3| and runs enter its maxima; without,
    the nominal claim with e3 the largest over the set."""
    if not problem.require_certificate:
        return [CertifiedBound(s.name, "not required (--no-certificate)", None, math.nan,
                               math.nan, "", 0.0, {}) for s in problem.scenarios]
    if copts.get("box") is None:
        return certify(problem, gains, _merged(evals_set), noise)
    runs = [[(pb.plant, evs[k].result) for pb, evs in zip(working[1:], evals_set[1:])
             if evs[k].result is not None] for k in range(len(problem.scenarios))]
    return certify(problem, gains, evals_set[0], noise, e3_max=set_e3(evals_set), runs=runs,
                   **copts)


def tune(problem: TuningProblem, method: str = "lmi", *, outer: int = 3, progress=None,
         evaluator: Evaluator | None = None, solver_options: dict | None = None,
         working: list[TuningProblem] | None = None, cert_noise=None,
         certify_options: dict | None = None, start_certificates=None) -> TuningOutcome:
    """Tune ``problem`` with ``method`` (``nlp`` or ``lmi``); raise :class:`Infeasible` if no
    gain set passes the fine-grid validation and the certificate.

    ``working``: the plants every constraint must hold on (``problem.at(plant, rig)`` each;
    default: ``problem`` alone). The LMI route then bounds the worst case over their frozen
    models, the certified bound takes e3 from the largest simulated over the set and
    ``cert_noise`` (default ``problem.noise``), and ``certify_options`` (``box``, ``extremes``)
    go to :func:`ehopt.tune.certify.certify` (:func:`certify_set`). The NLP route is nominal only.
    ``start_certificates``: the start gains' certificates if already proved (a robust round
    starts from the previous round's result; each sound proof costs seconds).
    """
    clock = time.perf_counter()
    ev = evaluator or Evaluator(problem)
    working = [problem] if not working else list(working)
    if method == "nlp" and len(working) > 1:
        raise EhoptError("the NLP route tunes on one plant; a working set needs --method lmi")
    noise = (cert_noise or problem.noise) if problem.noisy_plant else None
    copts = dict(certify_options or {})
    before_set = [ev(problem.start, pb) for pb in working]
    before = before_set[0]
    cert_before = (certify_set(problem, problem.start, before_set, working, noise, copts)
                   if start_certificates is None else start_certificates)
    lm = build_linear_model(problem.controller, problem.rig)
    bw_before = loop_bandwidth(problem.start)
    xo_before = crossover_at_command(problem, lm, problem.start, before)
    target = problem.bound
    cert_target = CERT_MARGIN * problem.certified_limit
    current, cur_set = problem, before_set
    history, outers, solver_stats = [], [], {"method": method}
    best = None
    rho0 = 0.5
    opts = dict(solver_options or {})
    for k in range(outer):
        cur_evals = cur_set[0]
        if method == "nlp":
            from .nlp import solve_nlp

            res = solve_nlp(current, ev, cur_evals, target=target, progress=progress, lm=lm,
                            **opts)
        else:
            from .lmi import solve_lmi

            ms = ModelUnion([ModelSet(replace(pb, start=current.start), evs, lm)
                             for pb, evs in zip(working, cur_set)])
            e3s = set_e3(cur_set)
            predictor = (_cert_predictor(current, e3s, noise) if problem.require_certificate
                         else (lambda g, rounded=True, e3=None: 0.0))
            res = solve_lmi(current, ms, predictor, target=target,
                            calibrate=max(e.max_abs_error_m for evs in cur_set for e in evs),
                            e3_start=[E3_FACTOR * e for e in e3s],
                            cert_target=cert_target, rho0=rho0,
                            progress=progress, **opts)
        gains = within_bandwidth(current, current.gains(current.clip(res.values)))
        after_set = [ev(gains, pb) for pb in working]
        after = after_set[0]
        cert_after = certify_set(problem, gains, after_set, working, noise, copts)
        bw = loop_bandwidth(gains)
        viol = _set_violations(working, after_set, {"loop_bandwidth": bw,
                                                    "certified_bound": worst(cert_after)})
        history += [{**h, "outer": k} for h in res.history]
        solver_stats.setdefault("runs", []).append(_jsonable(res.stats))
        sim_max = max(a.max_abs_error_m for evs in after_set for a in evs)
        outers.append({"outer": k, "target_m": target, "simulated_max_abs_error_m": sim_max,
                       "certified_bound_m": worst(cert_after),
                       "violations": [v[0] for v in viol]})
        best = (gains, after, cert_after, bw, viol, after_set)
        if not viol:
            break
        cb = worst(cert_after)
        cert_ratio = (cb or 2 * problem.certified_limit) / problem.certified_limit
        if method == "nlp":
            # tighten by the ratio missed (simulated error, or certified bound) and go again;
            # first re-pick the windows at the new gains' worst errors (a miss outside them is
            # no reason to ask for less error inside them)
            if _inside_windows(res, after):
                target = target / max(sim_max / problem.bound, cert_ratio, 1.05)
        else:
            # the LMI route's e3 input was re-measured at these gains: a certificate miss is
            # the e3 proxy's drift, answered by a margin on the certified bound; only a
            # simulated-error miss tightens the model's e1 target
            if cert_ratio > 1:
                cert_target = cert_target / cert_ratio
            if sim_max > problem.bound or cert_ratio <= 1:
                target = target / max(sim_max / problem.bound, 1.05)
        if method == "lmi" and any(v[0].startswith("simulation") for v in viol):
            # a run failed (pressure out of range, not finite): the frozen models said nothing
            # of it; solve again from the same start with a smaller first step, never from the
            # failed gains (their trajectories are not a place to linearise at)
            rho0 = 0.25 * rho0
            continue
        rho0 = 0.1
        current = replace(current, start=gains)
        cur_set = after_set
    gains, after, cert_after, bw, viol, after_set = best
    xo_after = crossover_at_command(problem, lm, gains, after)
    outcome = TuningOutcome(
        problem=problem, gains=gains, before=before, after=after,
        certified_before=cert_before, certified_after=cert_after, bandwidth_before=bw_before,
        bandwidth_after=bw, crossover=(xo_before, xo_after), solver=solver_stats,
        history=history, outer=outers,
        wall_s=time.perf_counter() - clock, feasible=not viol,
        binding=viol[0] if viol else None, working_after=after_set,
    )
    if viol:
        raise Infeasible(viol[0], outcome)
    return outcome


def _inside_windows(res, after) -> bool:
    """Whether every scenario's worst |e1| lies inside one of the NLP's windows."""
    for ev in after:
        t = float(ev.result.t[int(np.argmax(np.abs(ev.result["error"])))])
        if not any(s == ev.scenario and a <= t <= b for s, a, b in res.windows):
            return False
    return True


def _jsonable(d: dict) -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, (np.floating, np.integer)):
            v = v.item()
        if isinstance(v, float) and not np.isfinite(v):
            v = None
        out[k] = v
    return out
