"""ehopt: optimal control and verification workbench for electro-hydraulic actuators.

The names below are imported on first use (:mod:`ehopt.lazy`), so that ``ehopt --version`` and
a command's argument checks do not wait for CasADi.
"""

from .lazy import exports

__version__ = "0.1.0"

__all__ = ["ClosedLoop", "build_closed_loop", "EhoptError", "InputError", "SimulationError",
           "PlantParams", "SimulationResult", "Scenario", "load_scenario", "scenario_names",
           "Simulator", "simulate", "__version__"]

__getattr__, __dir__ = exports(__name__, {
    "ClosedLoop": ".closedloop", "build_closed_loop": ".closedloop",
    "EhoptError": ".errors", "InputError": ".errors", "SimulationError": ".errors",
    "PlantParams": ".params", "SimulationResult": ".results",
    "Scenario": ".scenarios", "load_scenario": ".scenarios", "scenario_names": ".scenarios",
    "Simulator": ".simulate", "simulate": ".simulate",
})
