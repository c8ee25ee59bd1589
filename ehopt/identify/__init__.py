"""Grey-box identification from rig logs: ``ehopt identify`` (docs/identify.md).

* :func:`load_log` reads and checks a log (CSV or NPZ; what ``ehopt simulate --out`` writes too);
* :func:`identify` fits plant and valve fields to one or more logs by multiple-shooting least
  squares (IPOPT, exact AD) and returns an :class:`IdentifyResult`: estimates with standard
  deviations, covariance and correlations, noise levels, the identified ``params`` and
  ``spread_set`` records;
* :func:`predict` runs a model (e.g. the identified ``params.toml``) on a log it was not fitted
  to;
* :func:`design_input` writes an excitation command checked on the nominal plant.

Heavy imports (scipy, matplotlib) happen inside the functions that need them.
"""

from .fit import IdentifyResult, identify
from .logs import COLUMNS, Log, load_log, log_from_arrays
from .predict import Prediction, predict

__all__ = ["identify", "IdentifyResult", "Prediction", "predict", "load_log", "log_from_arrays",
           "Log",
           "COLUMNS", "design_input"]


def design_input(*args, **kwargs):
    """See :func:`ehopt.identify.excitation.design_input`."""
    from .excitation import design_input as _design

    return _design(*args, **kwargs)
