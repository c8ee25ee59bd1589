"""Robustness at scale: uncertain true plants, batched simulation and Monte Carlo studies.

* :mod:`~ehopt.robust.spreads`: relative spreads of the true plant's parameters (data);
* :mod:`~ehopt.robust.kernel`, :mod:`~ehopt.robust.ccode`: the batched, vectorised C kernel;
* :mod:`~ehopt.robust.batch`: :class:`BatchSimulator`, many plants per compiled call;
* :mod:`~ehopt.robust.montecarlo`: sampling, workers (processes or Dask), quantiles and outputs.
"""

from .batch import METRICS, BatchResult, BatchSimulator
from .spreads import Spread, SpreadSet

__all__ = ["BatchSimulator", "BatchResult", "METRICS", "Spread", "SpreadSet"]
