"""Driver: solve, validate on the fine grid, certify, and re-solve with a tighter bound if needed.

Every returned gain set is re-simulated at the fine step over the whole horizon of every scenario
and its step-1 claims are proved by the sound verifier; a result is accepted only when every
constraint of :func:`ehopt.tune.formulation.violations` holds. Otherwise the solver's own bound
is tightened by the ratio it missed by (both solvers work on approximations: windows for the NLP,
frozen-time linear models for the LMIs) and it runs again from the best gains so far, at most
``outer`` times; then the request is infeasible and the binding constraint is named.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from ..errors import EhoptError
from .certify import E3_FACTOR, certify, d1_bound, predicted_bound, worst
from .formulation import Evaluator, ScenarioEval, TuningProblem, loop_bandwidth, violations
from .linear import build_linear_model, crossover
from .models import ModelSet, operating_points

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
        p = lm.loop.pack(problem.plant, gains, problem.scenarios[k], problem.rig)
        out = max(out, crossover(lm.at(op, p)))
    return out


def _cert_predictor(problem: TuningProblem, evals: list[ScenarioEval]):
    E3 = [E3_FACTOR * ev.max_abs_e3 for ev in evals]
    noise = problem.noise if problem.noisy_plant else None

    def predict(g, rounded: bool = True, e3=None):
        return max(predicted_bound(g, d1_bound(g.omega_e, s, problem.plant, noise), e,
                                   problem.plant.mass, noise, rounded)
                   for s, e in zip(problem.scenarios, E3 if e3 is None else e3))
    return predict


def tune(problem: TuningProblem, method: str = "lmi", *, outer: int = 3, progress=None,
         evaluator: Evaluator | None = None, solver_options: dict | None = None) -> TuningOutcome:
    """Tune ``problem`` with ``method`` (``nlp`` or ``lmi``); raise :class:`Infeasible` if no
    gain set passes the fine-grid validation and the certificate."""
    clock = time.perf_counter()
    ev = evaluator or Evaluator(problem)
    noise = problem.noise if problem.noisy_plant else None
    before = ev(problem.start)
    cert_before = certify(problem, problem.start, before, noise)
    lm = build_linear_model(problem.controller, problem.rig)
    bw_before = loop_bandwidth(problem.start)
    xo_before = crossover_at_command(problem, lm, problem.start, before)
    target = problem.bound
    cert_target = CERT_MARGIN * problem.bound
    current, cur_evals = problem, before
    history, outers, solver_stats = [], [], {"method": method}
    best = None
    opts = dict(solver_options or {})
    for k in range(outer):
        if method == "nlp":
            from .nlp import solve_nlp

            res = solve_nlp(current, ev, cur_evals, target=target, progress=progress, lm=lm,
                            **opts)
        else:
            from .lmi import solve_lmi

            ms = ModelSet(current, cur_evals, lm)
            res = solve_lmi(current, ms, _cert_predictor(current, cur_evals), target=target,
                            calibrate=max(e.max_abs_error_m for e in cur_evals),
                            e3_start=[E3_FACTOR * e.max_abs_e3 for e in cur_evals],
                            cert_target=cert_target, rho0=0.5 if k == 0 else 0.1,
                            progress=progress, **opts)
        gains = current.gains(current.clip(res.values))
        after = ev(gains)
        cert_after = certify(problem, gains, after, noise)
        bw = loop_bandwidth(gains)
        viol = violations(problem, after, {"loop_bandwidth": bw,
                                           "certified_bound": worst(cert_after)})
        history += [{**h, "outer": k} for h in res.history]
        solver_stats.setdefault("runs", []).append(_jsonable(res.stats))
        sim_max = max(a.max_abs_error_m for a in after)
        outers.append({"outer": k, "target_m": target, "simulated_max_abs_error_m": sim_max,
                       "certified_bound_m": worst(cert_after),
                       "violations": [v[0] for v in viol]})
        best = (gains, after, cert_after, bw, viol)
        if not viol:
            break
        cb = worst(cert_after)
        cert_ratio = (cb or 2 * problem.bound) / problem.bound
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
        current = replace(current, start=gains)
        cur_evals = after
    gains, after, cert_after, bw, viol = best
    xo_after = crossover_at_command(problem, lm, gains, after)
    outcome = TuningOutcome(
        problem=problem, gains=gains, before=before, after=after,
        certified_before=cert_before, certified_after=cert_after, bandwidth_before=bw_before,
        bandwidth_after=bw, crossover=(xo_before, xo_after), solver=solver_stats,
        history=history, outer=outers,
        wall_s=time.perf_counter() - clock, feasible=not viol,
        binding=viol[0] if viol else None,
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
