"""Fast closed-loop simulation: the public front of :mod:`ehopt.sim.single`.

``from ehopt.simulate import Simulator, simulate`` (or ``from ehopt import ...``) is the
documented way in; the engine lives in :mod:`ehopt.sim`.
"""

from .sim.single import BACKENDS, Simulator, simulate

__all__ = ["Simulator", "simulate", "BACKENDS"]
