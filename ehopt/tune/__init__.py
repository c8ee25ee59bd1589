"""Gain tuning under bounded-error constraints (``ehopt tune``): formulation, NLP and LMI routes,
certified bounds. See docs/tuning.md. Names are imported on first use (:mod:`ehopt.lazy`)."""

from ..lazy import exports

__all__ = ["Decision", "NoiseModel", "TuningProblem", "Infeasible", "TuningOutcome", "tune"]

__getattr__, __dir__ = exports(__name__, {
    "Decision": ".formulation", "NoiseModel": ".formulation", "TuningProblem": ".formulation",
    "Infeasible": ".run", "TuningOutcome": ".run", "tune": ".run",
})
