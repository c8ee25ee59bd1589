"""Gain tuning under bounded-error constraints (``ehopt tune``): formulation, NLP and LMI routes,
certified bounds, robust tuning over an uncertainty set, and the scripting API
(:mod:`ehopt.tune.api`: :class:`Problem`, goal objects, :class:`TuneResult`). See
docs/tuning.md. Names are imported on first use (:mod:`ehopt.lazy`)."""

from ..lazy import exports

__all__ = ["Decision", "NoiseModel", "TuningProblem", "Infeasible", "TuningOutcome", "tune",
           "Problem", "TuneResult", "Goal", "Goals", "TrackingError", "CertifiedBound",
           "InputLimit", "LoopBandwidth", "EsoBandwidth", "MinActivity", "MinError", "MinOmega"]

__getattr__, __dir__ = exports(__name__, {
    "Decision": ".formulation", "NoiseModel": ".formulation", "TuningProblem": ".formulation",
    "Infeasible": ".run", "TuningOutcome": ".run", "tune": ".run",
    **{name: ".api" for name in ("Problem", "TuneResult", "Goal", "Goals", "TrackingError",
                                 "CertifiedBound", "InputLimit", "LoopBandwidth", "EsoBandwidth",
                                 "MinActivity", "MinError", "MinOmega")},
})
