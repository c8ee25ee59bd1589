"""Gain tuning under bounded-error constraints (``ehopt tune``): formulation, NLP and LMI routes,
certified bounds. See docs/tuning.md."""

from .formulation import Decision, NoiseModel, TuningProblem
from .run import Infeasible, TuningOutcome, tune

__all__ = ["Decision", "NoiseModel", "TuningProblem", "Infeasible", "TuningOutcome", "tune"]
