"""Validation of tuned gains on plants the tuning never saw (``ehopt tune --validate N``).

A batched Monte Carlo of ``N`` fresh plants per scenario (seed :func:`ehopt.tune.robust.
validation_seed`, never one of the tuning rounds'), through the same kernel as the analysis:
quantiles, failures, violations of the request's constraints and the three worst plants.

**What it supports** (the scenario approach in its simplest form): the plants are drawn i.i.d.
from the spreads independently of the gains, so if none of N violates, the probability that a
plant of the distribution violates is at most ``epsilon = ln(1/beta)/N`` with confidence
``1 - beta`` (``(1 - epsilon)^N <= exp(-epsilon N) = beta``). For beta = 1e-3 and N = 1000,
epsilon = 0.69 %. With violations, no such statement is made; they are counted and reported.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from .robust import FAILED_SCORE, PlantRunner, Uncertainty, score_rows, validation_seed

__all__ = ["BETA", "Validation", "validate", "epsilon"]

BETA = 1e-3


def epsilon(n: int, beta: float = BETA) -> float:
    """Violation probability bound ``ln(1/beta)/n`` supported by zero violations in ``n``."""
    return math.log(1.0 / beta) / n


@dataclass
class Validation:
    """Figures of the validation (``tuning.json`` ``validation``)."""

    n: int
    seed: int
    per_scenario: dict
    violations: int
    failures: int
    worst: list
    wall_s: float
    results: list = field(default_factory=list, repr=False)

    @property
    def epsilon(self) -> float | None:
        """The scenario-approach bound, only when no plant violated."""
        return epsilon(self.n) if self.violations == 0 else None

    def statement(self) -> str:
        if self.violations == 0:
            return (f"validation: 0 of {self.n} fresh plants violate any constraint: the "
                    f"violation probability is at most ln(1/beta)/N = {100 * epsilon(self.n):.3g} "
                    f"% with confidence 1 - beta, beta = {BETA:g}")
        return (f"validation: {self.violations} of {self.n} fresh plants VIOLATE a constraint "
                f"({self.failures} failed runs): no probabilistic guarantee is supported")

    def to_dict(self) -> dict:
        return {"n": self.n, "seed": self.seed, "scenarios": self.per_scenario,
                "violations": self.violations, "failures": self.failures,
                "beta": BETA, "epsilon": self.epsilon,
                "epsilon_if_no_violation": epsilon(self.n), "statement": self.statement(),
                "worst": self.worst, "wall_s": self.wall_s}


def validate(problem, unc: Uncertainty, gains, runner: PlantRunner | None = None,
             progress: bool = False, n: int | None = None) -> Validation:
    """Run ``n`` (default ``unc.validate``) fresh plants per scenario with ``gains``."""
    runner = runner or PlantRunner(problem, unc)
    n = unc.validate if n is None else n
    seed = validation_seed(unc.seed)
    t0 = time.perf_counter()
    results = runner.montecarlo(gains, n, seed, progress=progress)
    per, rows = {}, [[] for _ in range(n)]
    ulim = problem.u_margin * problem.plant.input_limit
    for res in results:
        name = res.spec.scenario.name
        q = res.quantiles()
        e = np.asarray(res.metrics["max_abs_error_m"])
        ok = res.ok
        per[name] = {
            "quantiles": q,
            "failed": int((~ok).sum()),
            "above_bound": int((ok & (e > problem.bound)).sum()),
            "above_u_limit": int((ok & (np.asarray(res.metrics["max_abs_u"]) > ulim)).sum()),
            "nominal": res.nominal,
            "wall_s": res.info["wall_s"],
        }
        for i in range(n):
            rows[i].append({"max_abs_error_m": float(e[i]),
                            "max_abs_u": float(res.metrics["max_abs_u"][i]),
                            "status": res.status[i], "scenario": name})
    scores = score_rows(problem, rows)
    order = np.argsort(-scores, kind="stable")
    worst = []
    for i in order[:3]:
        i = int(i)
        sc = max(range(len(results)), key=lambda k: (rows[i][k]["status"] != "ok",
                                                     rows[i][k]["max_abs_error_m"]))
        worst.append({"index": i, "scenario": rows[i][sc]["scenario"],
                      "score": float(scores[i]), "rows": rows[i],
                      "plant": results[sc].spec.plant(i), "rig": results[sc].spec.rig_of(i)})
    return Validation(n=n, seed=seed, per_scenario=per,
                      violations=int((scores > 1.0).sum()),
                      failures=int((scores >= FAILED_SCORE).sum()), worst=worst,
                      wall_s=time.perf_counter() - t0, results=results)
