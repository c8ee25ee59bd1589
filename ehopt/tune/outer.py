"""The robust outer loop: tune on the working set, analyse, add the violators, repeat; validate.

:func:`robust_tune` is what ``ehopt tune --spread ...`` runs (docs/tuning.md, "Robust tuning").
Each round is recorded (working-set size, worst plant found, its figures, the time of each
phase); an infeasible request raises :class:`RobustInfeasible` with the binding constraint and
the plant it binds on, which the command writes as a params file. For a law with adaptation
gains (``rbfsmeso-adaptive``), a round whose tune is infeasible on a simulated constraint first
tries the largest common factor of those gains that meets every constraint on the working set
(:func:`ehopt.tune.adaptation.scale_adaptation`: the LMI models freeze the RBF weights, so no
LMI step moves them) and tunes again from there (``robust.adaptation`` in ``tuning.json``).
"""

from __future__ import annotations

import math
import re
import time
from dataclasses import dataclass, field, replace

from ..robust.spreads import changed_fields
from .adaptation import adaptation_names, removable, scale_adaptation
from .certify import worst as worst_bound
from .formulation import Evaluator, TuningProblem
from .robust import Plant, PlantRunner, Uncertainty, analyse
from .run import Infeasible, TuningOutcome, certify_set, tune
from .start import _with_start, set_start
from .validation import Validation, validate

__all__ = ["RobustOutcome", "RobustInfeasible", "robust_tune", "robust_problem", "cert_noise"]


@dataclass
class RobustOutcome:
    """The last round's :class:`TuningOutcome`, the rounds, the working set and the validation."""

    outcome: TuningOutcome
    uncertainty: Uncertainty
    rounds: list
    working: list
    validation: Validation | None = None
    phases: dict = field(default_factory=dict)
    start: dict | None = None
    wall_s: float = 0.0
    adaptation: list = field(default_factory=list)

    @property
    def gains(self):
        return self.outcome.gains

    @property
    def feasible(self) -> bool:
        return self.outcome.feasible


class RobustInfeasible(Infeasible):
    """No gain set met every constraint on the working set, or violators remained when the
    rounds ran out; ``plant`` is ``(true plant, rig)`` where the binding constraint binds."""

    def __init__(self, binding: tuple, outcome: TuningOutcome, robust: RobustOutcome, plant):
        super().__init__(binding, outcome)
        self.robust = robust
        self.plant = plant


def robust_problem(problem: TuningProblem, unc: Uncertainty) -> TuningProblem:
    """The request with the loop-bandwidth limit set for the slowest valve of the set (when the
    limit is the rig's valve; idempotent: a limit already moved, or given by
    ``--valve-bandwidth``, stays)."""
    lo = {s.parameter: s.extremes()[0] for s in unc.spreads.rig_spreads}
    wv = problem.valve_bandwidth
    if wv is not None and "valve_bandwidth" in lo and problem.rig.valve_order > 0 and math.isclose(
            wv, 2 * math.pi * problem.rig.valve_bandwidth, rel_tol=1e-12):
        problem = replace(problem, valve_bandwidth=wv * lo["valve_bandwidth"])
    return problem


def cert_noise(problem: TuningProblem, unc: Uncertainty):
    """The noise model at the top of the noise spreads (the certificate bounds every plant's
    noise by it)."""
    hi = {s.parameter: s.extremes()[1] for s in unc.spreads.rig_spreads}
    n = problem.noise
    return replace(n, sigma_y=n.sigma_y * hi.get("noise_position", 1.0),
                   sigma_p=n.sigma_p * hi.get("noise_pressure", 1.0))


def _plant_of_binding(name: str, working: list, evals_set=None):
    """The plant a binding constraint binds on: the one its name gives, for the certified
    bound the one with the largest simulated |e3| (the certificate's input), else the nominal."""
    m = re.search(r"plant (\d+)\)", name)
    k = int(m.group(1)) if m else 0
    if not m and name.startswith("certified") and evals_set:
        k = max(range(len(evals_set)), key=lambda i: max(e.max_abs_e3 for e in evals_set[i]))
    return working[k].plant, working[k].rig


SEPARATION = 0.6
"""Violators added in one round differ by more than the pattern-search step in some standard
draw (the search finds near-copies of one plant; adding them all teaches the solver nothing)."""


def _diverse(an, viol: list[int], labels: list, count: int) -> list[int]:
    """Up to ``count`` violators, worst first, apart from each other and from the set."""
    import numpy as np

    taken = [np.array(p.z) for p in labels if p is not None]
    out = []
    for i in viol:
        z = np.array(an.plants[i].z)
        if all(np.abs(z - t).max() >= SEPARATION for t in taken):
            out.append(i)
            taken.append(z)
        if len(out) == count:
            break
    return out or viol[:1]


def _counts(items) -> dict:
    from collections import Counter

    return dict(Counter(items))


def _row_summary(rows) -> dict:
    return {r["scenario"]: {"max_abs_error_m": r["max_abs_error_m"], "max_abs_u": r["max_abs_u"],
                            "status": r["status"]} for r in rows}


def robust_tune(problem: TuningProblem, unc: Uncertainty, method: str = "lmi", *,
                report=None, progress=None, solver_options: dict | None = None,
                evaluator: Evaluator | None = None, certify_box: bool = True) -> RobustOutcome:
    """Tune ``problem`` for every plant of ``unc`` (see the module docstring).

    ``report(phase, message)`` is called at the start and end of each phase (the command prints
    it); ``progress`` is the solver's per-iteration callback.
    """
    clock = time.perf_counter()
    say = report or (lambda phase, msg: None)
    problem = robust_problem(problem, unc)
    ev = evaluator or Evaluator(problem)
    runner = PlantRunner(problem, unc)
    noise = cert_noise(problem, unc) if problem.noisy_plant else None
    copts = (_certify_options(problem, unc)
             if certify_box and problem.require_certificate else {})
    working = [problem]
    labels = [None]
    rounds, phases = [], {"tune_s": 0.0, "analysis_s": 0.0, "validation_s": 0.0}
    current = problem
    robust = RobustOutcome(None, unc, rounds, working, phases=phases)
    for r in range(unc.rounds):
        t0 = time.perf_counter()
        say("tune", f"round {r + 1}/{unc.rounds}: tuning on {len(working)} plant(s)")
        start_certs = None if robust.outcome is None else robust.outcome.certified_after
        round_start = None
        if r > 0:
            # the LMI route cannot step from gains whose runs fail on a plant just added
            g, rep = set_start(working, current.start, ev)
            round_start = rep.message
            if rep.changed:
                say("tune", rep.message)
                current, start_certs = _with_start(current, g), None
        failure, adapted = None, None
        while True:
            try:
                out = tune(current, method, working=[replace(pb, start=current.start)
                                                     for pb in working],
                           progress=progress, solver_options=solver_options, evaluator=ev,
                           cert_noise=noise, certify_options=copts,
                           start_certificates=start_certs)
                failure = None
                break
            except Infeasible as exc:
                failure = exc
                prev = robust.outcome.gains if robust.outcome is not None else None
                if (adapted is not None or prev is None or not removable(exc.binding[0])
                        or not adaptation_names(problem, prev)):
                    break
                # the LMI step cannot remove a violation the learning causes: scale the
                # adaptation gains (no LMI decisions) and tune again from there
                adapted = scale_adaptation(working, prev, ev)
                say("tune", adapted.message)
                robust.adaptation.append({"round": r, "binding_constraint": exc.binding[0],
                                          **adapted.to_dict()})
                if adapted.scale is None or adapted.scale == 1.0:
                    break
                current, start_certs = _with_start(current, adapted.gains), None
        if failure is not None:
            exc = failure
            phases["tune_s"] += time.perf_counter() - t0
            rounds.append({"round": r, "working_set_size": len(working), "feasible": False,
                           "binding_constraint": exc.binding[0], "round_start": round_start,
                           "adaptation": None if adapted is None else adapted.to_dict(),
                           "tune_s": time.perf_counter() - t0})
            robust.outcome, robust.wall_s = exc.outcome, time.perf_counter() - clock
            raise RobustInfeasible(exc.binding, exc.outcome, robust,
                                   _plant_of_binding(exc.binding[0], working,
                                                     exc.outcome.working_after))
        t_tune = time.perf_counter() - t0
        phases["tune_s"] += t_tune
        robust.outcome = out
        say("analysis", f"round {r + 1}: tuned in {t_tune:.1f} s; analysing {unc.samples} "
                        f"plants x {len(problem.scenarios)} scenarios")
        t1 = time.perf_counter()
        an = analyse(problem, unc, out.gains, r, runner, progress=progress)
        t_an = time.perf_counter() - t1
        phases["analysis_s"] += t_an
        viol = an.violators()
        w = an.worst
        worst = {"source": an.plants[w].source, "score": float(an.scores[w]),
                 "values": an.plants[w].values(unc.spreads, problem.model, problem.rig),
                 "scenarios": _row_summary(an.rows[w])}
        added = _diverse(an, viol, labels, unc.add)
        rounds.append({
            "round": r, "working_set_size": len(working), "feasible": True,
            "round_start": round_start,
            "adaptation": None if adapted is None else adapted.to_dict(),
            "simulated_max_abs_error_m": max(e.max_abs_error_m for evs in out.working_after
                                             for e in evs),
            "certified_bound_m": out.certified_bound_m,
            "candidates": len(an.plants), "violators": len(viol), "added": len(added),
            "candidates_by_source": _counts(p.source for p in an.plants),
            "violators_by_constraint": _counts(an.binding(i) for i in viol),
            "worst": {**worst, "binding": an.binding(w)},
            "sensitivity": dict(zip(unc.spreads.parameters, an.sensitivity)),
            "sensitivity_by_constraint": an.sensitivity_by_constraint,
            "gains": out.gains.to_dict(), "tune_s": t_tune, "analysis_s": t_an,
            "analysis_phases_s": an.wall_s,
        })
        e_w = max(v["max_abs_error_m"] for v in worst["scenarios"].values())
        say("analysis", f"round {r + 1}: {len(viol)} violator(s) in {len(an.plants)} plants "
                        f"({t_an:.1f} s); worst normalised violation {worst['score']:.3g} "
                        f"(max |e1| {1e3 * e_w:.4g} mm, {worst['source']}, worst in "
                        f"{an.binding(w)})")
        if not viol:
            break
        for i in added:
            p: Plant = an.plants[i]
            plant, rig = p.params(unc.spreads, problem.model, problem.rig)
            working.append(problem.at(plant, rig))
            labels.append(p)
        current = replace(current, start=out.gains)
    else:
        robust.wall_s = time.perf_counter() - clock
        i = viol[0]
        row = max(an.rows[i], key=lambda x: (x["status"] != "ok", x["max_abs_error_m"]))
        plant = an.plants[i].params(unc.spreads, problem.model, problem.rig)
        name = an.binding(i)  # "max |e1| (high-speed)" or "max |u| (...)"
        if row["status"] != "ok":
            binding = (f"simulation ({row['scenario']}, plant found by the analysis)",
                       row["message"], "completes", "")
        elif name.startswith("max |u|"):
            scen = name[name.index("(") + 1:-1]
            u = next(x["max_abs_u"] for x in an.rows[i] if x["scenario"] == scen)
            binding = (f"max |u| ({scen}, plant found by the analysis)", u,
                       problem.u_margin * problem.plant.input_limit, "V")
        else:
            scen = name[name.index("(") + 1:-1] if name else row["scenario"]
            e = next(x["max_abs_error_m"] for x in an.rows[i] if x["scenario"] == scen)
            binding = (f"simulated max |e1| ({scen}, plant found by the analysis)",
                       e, problem.bound, "m")
        raise RobustInfeasible(binding, robust.outcome, robust, plant)
    if copts:
        t3 = time.perf_counter()
        say("certificate", "proving the step-1 claims over the box (its extreme plants "
                           "simulated too)")
        out = robust.outcome
        final = certify_set(problem, out.gains, out.working_after, working, noise,
                            {**copts, "extremes": True})
        out.certified_after = final
        phases["certificate_s"] = time.perf_counter() - t3
        cb = worst_bound(final)
        if cb is None or cb > problem.certified_limit:
            out.feasible = False
            out.binding = ("certified |e1| bound (box, with its extreme plants)", cb,
                           problem.certified_limit, "m")
            robust.wall_s = time.perf_counter() - clock
            raise RobustInfeasible(out.binding, out, robust,
                                   _plant_of_binding("certified", working, out.working_after))
    say("validation", f"validating on {unc.validate} fresh plants x {len(problem.scenarios)} "
                      f"scenarios")
    t2 = time.perf_counter()
    robust.validation = validate(problem, unc, robust.gains, runner,
                                 progress=progress is not None)
    phases["validation_s"] = time.perf_counter() - t2
    robust.wall_s = time.perf_counter() - clock
    phases["total_s"] = robust.wall_s
    return robust


def _certify_options(problem: TuningProblem, unc: Uncertainty) -> dict:
    """The box of the spread plant fields for :func:`ehopt.tune.certify.certify` (the claim then
    quantifies them); inside the rounds without simulating the box's extreme plants (the working
    set's runs enter instead), which the final certificate adds."""
    from .certify import box_from_spread

    box = box_from_spread(unc.spreads, problem.model)
    return {"box": box, "extremes": False} if box else {}


def plant_summary(plant, rig, nominal) -> dict:
    """The fields of a plant (and rig) that differ from the nominal ones."""
    out = dict(changed_fields(plant, nominal))
    if rig is not None and not rig.is_ideal:
        out["rig"] = rig.to_dict()
    return {k: (v if not isinstance(v, float) or math.isfinite(v) else None)
            for k, v in out.items()}
