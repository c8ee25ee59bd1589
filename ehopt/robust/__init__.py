"""Robustness at scale: uncertain true plants, batched simulation and Monte Carlo studies.

* :mod:`~ehopt.robust.spreads`: relative spreads of the true plant's parameters (data);
* :mod:`~ehopt.robust.cemit`: the C of one step emitted for a loop over lanes (the batched
  kernel itself, :class:`BatchSimulator`, lives in :mod:`ehopt.sim`; named here too);
* :mod:`~ehopt.robust.montecarlo`: sampling, workers (processes or Dask), quantiles and outputs.

Names are imported on first use (:mod:`ehopt.lazy`).
"""

from ..lazy import exports

__all__ = ["BatchSimulator", "BatchResult", "METRICS", "Spread", "SpreadSet"]

__getattr__, __dir__ = exports(__name__, {
    "BatchSimulator": "..sim.batch", "BatchResult": "..sim.batch", "METRICS": "..sim.batch",
    "Spread": ".spreads", "SpreadSet": ".spreads",
})
