"""Grey-box identification from rig logs: ``ehopt identify`` (docs/identify.md).

* :func:`load_log` reads and checks a log (CSV or NPZ; what ``ehopt simulate --out`` writes too);
* :func:`identify` fits plant and valve fields to one or more logs by multiple-shooting least
  squares (IPOPT, exact AD) and returns an :class:`IdentifyResult`: estimates with standard
  deviations, covariance and correlations, noise levels, the identified ``params`` and
  ``spread_set`` records;
* :func:`predict` runs a model (e.g. the identified ``params.toml``) on a log it was not fitted
  to;
* :func:`design_input` writes an excitation command checked on the nominal plant.

Names are imported on first use (:mod:`ehopt.lazy`), so building the command line imports
neither CasADi nor numpy; heavy imports (scipy, matplotlib) happen inside the functions.
"""

from ..lazy import exports

__all__ = ["identify", "IdentifyResult", "Prediction", "predict", "load_log", "log_from_arrays",
           "Log", "COLUMNS", "design_input"]

__getattr__, __dir__ = exports(__name__, {
    "identify": ".fit", "IdentifyResult": ".fit", "Prediction": ".predict",
    "predict": ".predict", "load_log": ".logs", "log_from_arrays": ".logs", "Log": ".logs",
    "COLUMNS": ".logs", "design_input": ".excitation",
})
