"""Controllers, registered by name: see :mod:`ehopt.controllers.base` for the contract."""

from .base import ControlContext, ControlLaw, Controller, controller_names, get_controller, register
from .backstepping import (CorrectedGains, RBFSMESOGains, RBFSMESO, RBFSMESOCorrected,
                           RBFSMESOPrinted, derive_backstepping)
from .pid import PID, PIDGains
from .rbf import RBFBasis, RBFLayout

__all__ = ["ControlContext", "ControlLaw", "Controller", "controller_names", "get_controller",
           "register", "PID", "PIDGains", "CorrectedGains", "RBFSMESOGains", "RBFSMESO",
           "RBFSMESOCorrected", "RBFSMESOPrinted", "derive_backstepping", "RBFBasis", "RBFLayout"]
