"""ehopt: optimal control and verification workbench for electro-hydraulic actuators."""

from .closedloop import ClosedLoop, build_closed_loop
from .errors import EhoptError, InputError, SimulationError
from .params import PlantParams
from .results import SimulationResult
from .scenarios import Scenario, load_scenario, scenario_names
from .simulate import Simulator, simulate

__version__ = "0.1.0"

__all__ = ["ClosedLoop", "build_closed_loop", "EhoptError", "InputError", "SimulationError",
           "PlantParams", "SimulationResult", "Scenario", "load_scenario", "scenario_names",
           "Simulator", "simulate", "__version__"]
