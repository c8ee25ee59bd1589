"""Robustness at scale: uncertain true plants, batched simulation and Monte Carlo studies.

* :mod:`~ehopt.robust.spreads`: relative spreads of the true plant's parameters (data);
* :mod:`~ehopt.robust.kernel`, :mod:`~ehopt.robust.cemit`: the batched, vectorised C kernel;
* :mod:`~ehopt.robust.batch`: :class:`BatchSimulator`, many plants per compiled call;
* :mod:`~ehopt.robust.montecarlo`: sampling, workers (processes or Dask), quantiles and outputs.

Names are imported on first use (:mod:`ehopt.lazy`).
"""

from ..lazy import exports

__all__ = ["BatchSimulator", "BatchResult", "METRICS", "Spread", "SpreadSet"]

__getattr__, __dir__ = exports(__name__, {
    "BatchSimulator": ".batch", "BatchResult": ".batch", "METRICS": ".batch",
    "Spread": ".spreads", "SpreadSet": ".spreads",
})
