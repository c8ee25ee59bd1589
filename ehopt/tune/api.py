"""``ehopt.tune`` for scripts: the request of ``ehopt tune`` as objects, the result as one.

Requirements are small goal objects in the manner of MATLAB's ``TuningGoal`` family, composed
with ``&`` (or given as a list); the objective is one more object; a :class:`Problem` holds the
controller, scenarios, plant (and rig), spreads, goals, objective and method, and
:meth:`Problem.solve` returns a :class:`TuneResult`::

    from ehopt.robust import SpreadSet
    from ehopt.tune import (CertifiedBound, InputLimit, LoopBandwidth, MinError, Problem,
                            TrackingError)

    spreads = SpreadSet.uniform(0.2).merged(SpreadSet.from_dict(
        {"valve_bandwidth": 0.2, "noise_position": 0.5, "noise_pressure": 0.5}))
    problem = Problem("rbfsmeso-corrected", params="rig", spreads=spreads,
                      goals=TrackingError(2e-3) & CertifiedBound(5e-3) & InputLimit(0.95)
                      & LoopBandwidth(0.25),  # 0.25 x the slowest valve (80 Hz): 40 Hz
                      start="studies/robust_start_gains.toml", objective=MinError(),
                      samples=64, rounds=5, validate=1000)
    result = problem.solve()
    result.gains, result.per_scenario, result.validation, result.certificate

Without ``spreads`` the request is the nominal one (``ehopt tune`` without ``--spread``). Every
constraint is the command's (docs/tuning.md): pressures in range and completed runs are always
required; a goal sets its limit.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from os import PathLike

from ..errors import InputError

__all__ = ["Goal", "Goals", "TrackingError", "CertifiedBound", "InputLimit", "LoopBandwidth",
           "EsoBandwidth", "MinActivity", "MinError", "MinOmega", "Problem", "TuneResult"]


class Goal:
    """A requirement; ``a & b`` composes requirements into :class:`Goals`."""

    def settings(self) -> dict:  # the TuningProblem fields this goal sets
        raise NotImplementedError

    def __and__(self, other) -> Goals:
        return Goals((self,)) & other

    def describe(self) -> str:
        return repr(self)


@dataclass(frozen=True)
class Goals(Goal):
    """Several goals (each field set by one goal at most)."""

    items: tuple = ()

    def __and__(self, other) -> Goals:
        more = other.items if isinstance(other, Goals) else (other,)
        if not all(isinstance(g, Goal) for g in more):
            raise InputError("goals", other, "Goal objects (TrackingError, InputLimit, ...)")
        return Goals(self.items + tuple(more))

    def settings(self) -> dict:
        out = {}
        for g in self.items:
            for k, v in g.settings().items():
                if k in out:
                    raise InputError("goals", g.describe(), f"one goal setting {k}")
                out[k] = v
        return out


@dataclass(frozen=True)
class TrackingError(Goal):
    """Simulated max |e1| <= ``bound`` [m] on every scenario (and every plant of the set)."""

    bound: float

    def settings(self) -> dict:
        return {"bound": self.bound}


@dataclass(frozen=True)
class CertifiedBound(Goal):
    """The certified ultimate |e1| bound (step-1 claims, sound verifier) <= ``limit`` [m]."""

    limit: float

    def settings(self) -> dict:
        return {"certified_max": self.limit}


@dataclass(frozen=True)
class InputLimit(Goal):
    """max |u| <= ``fraction`` u_max on every run [-] (default of the command: 0.8)."""

    fraction: float = 0.8

    def settings(self) -> dict:
        if not 0 < self.fraction <= 1:
            raise InputError("InputLimit.fraction", self.fraction, "a fraction in (0, 1]")
        return {"u_margin": float(self.fraction)}


@dataclass(frozen=True)
class LoopBandwidth(Goal):
    """Fastest designed loop rate <= ``fraction`` x the valve bandwidth [-] (its slowest valve
    on a robust request)."""

    fraction: float = 0.5

    def settings(self) -> dict:
        if not 0 < self.fraction <= 1:
            raise InputError("LoopBandwidth.fraction", self.fraction, "a fraction in (0, 1]")
        return {"bandwidth_fraction": float(self.fraction)}


@dataclass(frozen=True)
class EsoBandwidth(Goal):
    """omega_e <= ``omega_max`` [rad/s] (on a sampled controller also <= 1.5 f_s)."""

    omega_max: float

    def settings(self) -> dict:
        return {"omega_max": float(self.omega_max)}


@dataclass(frozen=True)
class MinActivity:
    """Objective: RMS du/dt [V/s] (worst case over the working set)."""

    name: str = "activity"


@dataclass(frozen=True)
class MinError:
    """Objective: max |e1| [m] (worst case over the working set)."""

    name: str = "error"


@dataclass(frozen=True)
class MinOmega:
    """Objective: the ESO bandwidth omega_e [rad/s]."""

    name: str = "omega"


@dataclass
class TuneResult:
    """What a solve returns.

    Attributes
    ----------
    feasible : bool
    gains : Record
        The tuned gains (the last tried ones when infeasible).
    per_scenario : dict
        Per scenario, the nominal plant's figures before and after, and the certificate.
    certificate : dict
        ``certified_bound_m`` and the per-scenario claims' outcomes.
    validation : dict or None
        Quantiles, failures, violations and the scenario-approach epsilon on unseen plants
        (robust requests only).
    rounds : list
        The robust outer rounds (working-set size, worst plant found, times).
    binding : str or None
        The binding constraint of an infeasible request.
    data : dict
        Everything ``tuning.json`` holds.
    outcome : object
        The underlying :class:`~ehopt.tune.run.TuningOutcome` or
        :class:`~ehopt.tune.outer.RobustOutcome`.
    """

    feasible: bool
    gains: object
    per_scenario: dict
    certificate: dict
    validation: dict | None
    rounds: list
    binding: str | None
    data: dict
    outcome: object = field(repr=False, default=None)


@dataclass
class Problem:
    """A tuning request (see the module docstring); ``params``: a params TOML path, ``"rig"``,
    or a :class:`ehopt.rig.LoadedParams`-like object with ``plant`` and ``rig``; ``start``: the
    start gains (a gains record, or a gains TOML path as ``--gains`` takes; None: defaults)."""

    controller: str = "rbfsmeso-corrected"
    scenarios: tuple = ("low-speed", "high-speed")
    params: object = None
    spreads: object = None
    goals: object = None
    objective: object = None
    method: str = "lmi"
    start: object = None
    vary: str | None = None
    duration: float | None = None
    samples: int = 128
    seed: int = 0
    rounds: int = 6
    validate: int = 1000
    workers: int | None = None
    auto_start: bool = True
    certificate_optional: bool = False
    """Without a :class:`CertifiedBound` goal, the certified bound is still required at the
    tracking bound (the command's default) unless this is True (``--no-certificate``)."""
    max_iter: int | None = None

    def tuning_problem(self):
        """The validated :class:`~ehopt.tune.formulation.TuningProblem` (and the start report)."""
        from ..rig import load_params
        from .formulation import TuningProblem

        if isinstance(self.goals, Goals):
            goals = self.goals
        elif isinstance(self.goals, Goal):
            goals = Goals((self.goals,))
        else:
            goals = Goals(tuple(self.goals or ()))
        settings = goals.settings()
        if "bound" not in settings:
            raise InputError("goals", goals, "a TrackingError(bound) goal")
        params = self.params if hasattr(self.params, "plant") else load_params(self.params)
        objective = self.objective.name if hasattr(self.objective, "name") else (
            self.objective or "activity")
        bound = settings.pop("bound")
        start = self.start
        if isinstance(start, (str, PathLike)):
            from ..controllers.gainsfile import controller_and_gains

            start = controller_and_gains(self.controller, str(start))[1]
        settings.setdefault("require_certificate", "certified_max" in settings
                            or not self.certificate_optional)
        return TuningProblem.create(self.controller, scenarios=tuple(self.scenarios),
                                    bound=bound, objective=objective, vary=self.vary,
                                    start=start, plant=params.plant, rig=params.rig,
                                    duration=self.duration, **settings)

    def uncertainty(self):
        from .robust import Uncertainty

        if self.spreads is None:
            return None
        return Uncertainty(self.spreads, samples=self.samples, seed=self.seed,
                           rounds=self.rounds, validate=self.validate, workers=self.workers)

    def solve(self, report=None) -> TuneResult:
        """Tune; ``report(phase, message)`` receives the robust loop's phases."""
        from .outer import RobustInfeasible, robust_tune
        from .robust_output import robust_json
        from .run import Infeasible, tune
        from .start import stabilising_start

        problem = self.tuning_problem()
        unc = self.uncertainty()
        if unc is not None:
            from .outer import robust_problem

            unc.spreads.check(problem.model, problem.rig)
            problem = robust_problem(problem, unc)
        start = None
        if self.auto_start:
            problem, start = stabilising_start(problem)
        opts = {} if self.max_iter is None else {"max_iter": self.max_iter}
        if unc is None:
            try:
                out, binding = tune(problem, self.method, solver_options=opts), None
            except Infeasible as exc:
                out, binding = exc.outcome, exc.binding[0]
            data = out.to_json()
            if start is not None:
                data["start"] = start.to_dict()
            return _result(data, out, binding, None, [])
        try:
            robust, binding = robust_tune(problem, unc, self.method, report=report,
                                          solver_options=opts), None
        except RobustInfeasible as exc:
            robust, binding = exc.robust, exc.binding[0]
        data = robust_json(robust, start)
        data["feasible"] = binding is None
        return _result(data, robust, binding, data.get("validation"), robust.rounds)


def _result(data, outcome, binding, validation, rounds) -> TuneResult:
    gains = outcome.gains
    return TuneResult(
        feasible=binding is None, gains=gains, per_scenario=data["scenarios"],
        certificate={"certified_bound_m": data["certified_bound_m"],
                     "scenarios": {k: v["certificate"] for k, v in data["scenarios"].items()}},
        validation=validation, rounds=rounds, binding=binding, data=data, outcome=outcome)
