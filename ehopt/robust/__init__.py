"""Robustness at scale: uncertain true plants, batched simulation and Monte Carlo studies.

* :mod:`~ehopt.robust.spreads`: relative spreads of the true plant's parameters (data);
* :class:`BatchSimulator` (the batched kernel and its C emitter live in :mod:`ehopt.sim`; the
  name is re-exported here);
* :mod:`~ehopt.robust.montecarlo`: sampling, workers (processes or Dask), quantiles and outputs.

Names are imported on first use (:mod:`ehopt.lazy`).
"""

from ..lazy import exports

__all__ = ["BatchSimulator", "BatchResult", "METRICS", "Spread", "SpreadSet"]

__getattr__, __dir__ = exports(__name__, {
    "BatchSimulator": "..sim.batch", "BatchResult": "..sim.batch", "METRICS": "..sim.batch",
    "Spread": ".spreads", "SpreadSet": ".spreads",
})
