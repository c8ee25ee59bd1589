"""Controllers, registered by name: see :mod:`ehopt.controllers.base` for the contract."""

from .adaptive import AdaptiveGains, RBFSMESOAdaptive
from .backstepping import (
    RBFSMESO,
    CorrectedGains,
    RBFSMESOCorrected,
    RBFSMESOGains,
    RBFSMESOPrinted,
    derive_backstepping,
)
from .base import ControlContext, ControlLaw, Controller, controller_names, get_controller, register
from .pid import PID, PIDGains
from .rbf import RBFBasis, RBFLayout

__all__ = [
    "ControlContext",
    "ControlLaw",
    "Controller",
    "controller_names",
    "get_controller",
    "register",
    "PID",
    "PIDGains",
    "CorrectedGains",
    "RBFSMESOGains",
    "RBFSMESO",
    "RBFSMESOCorrected",
    "RBFSMESOPrinted",
    "AdaptiveGains",
    "RBFSMESOAdaptive",
    "derive_backstepping",
    "RBFBasis",
    "RBFLayout",
]
