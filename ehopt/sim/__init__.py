"""The simulation engine: every run of a closed loop, single or batched, ideal or on a rig.

* :mod:`~ehopt.sim.kernel`, :mod:`~ehopt.sim.rigkernel`: the C engine, many runs per call
  vectorised across lanes (the step emitted from the loop's SX Functions by
  :mod:`ehopt.sim.cemit`); a single run is its one-lane build;
* :mod:`~ehopt.sim.single`: :class:`Simulator` and :func:`simulate`, one run with every state and
  output (``ehopt.simulate`` is its public front);
* :mod:`~ehopt.sim.batch`: :class:`BatchSimulator`, many true plants per call, figures per run;
* :mod:`~ehopt.sim.chunks`, :mod:`~ehopt.sim.sampled`: the same runs as CasADi Functions over a
  chunk of output samples (differentiable: ``ehopt tune``'s NLP; and the fallback without a C
  compiler), CVODES;
* :mod:`~ehopt.sim.checks`: the checks every run shares (inputs, non-finite states, pressures).

Names are imported on first use (:mod:`ehopt.lazy`).
"""

from ..lazy import exports

__all__ = ["Simulator", "simulate", "BACKENDS", "BatchSimulator", "BatchResult", "METRICS",
           "SampledChunks", "ideal_chunk_function", "cvodes_chunk", "build_kernel",
           "build_rig_kernel"]

__getattr__, __dir__ = exports(__name__, {
    "Simulator": ".single", "simulate": ".single", "BACKENDS": ".single",
    "BatchSimulator": ".batch", "BatchResult": ".batch", "METRICS": ".batch",
    "SampledChunks": ".sampled", "ideal_chunk_function": ".chunks", "cvodes_chunk": ".chunks",
    "build_kernel": ".kernel", "build_rig_kernel": ".rigkernel",
})
