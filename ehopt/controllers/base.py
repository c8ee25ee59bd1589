"""The controller contract and the registry of controllers by name.

A controller is a small class with a ``name``, a gains record type and a :meth:`Controller.build`
method that returns a :class:`ControlLaw`: symbolic expressions for the valve command ``u``, the
controller's own states and their derivatives, and any signals worth recording. The closed loop
(:mod:`ehopt.closedloop`) saturates ``u``, connects it to the plant and freezes everything into
CasADi Functions; controllers never see numbers, only symbols.

To add a controller: subclass :class:`Controller`, set ``name``, ``gains_type`` and ``summary``,
implement ``build`` and decorate the class with :func:`register`.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import ClassVar

import casadi as ca
import numpy as np

from ..errors import InputError
from ..params import PlantParams
from ..records import Record
from ..scenarios import Scenario

__all__ = [
    "ControlContext",
    "ControlLaw",
    "Controller",
    "register",
    "get_controller",
    "controller_names",
]


@dataclass(frozen=True)
class ControlContext:
    """What a control law may use, all symbolic.

    Attributes
    ----------
    t : casadi.SX
        Time [s].
    x : casadi.SX
        Measured plant state ``[y, v, p1, p2]`` (m, m/s, Pa, Pa).
    nominal : dict
        The controller's nominal plant parameters by :class:`PlantParams` field name. They are
        distinct symbols from the true plant's, so studies can give the controller a wrong model.
    reference : list of casadi.SX
        ``[x1d, x1d', ..., x1d'''']`` (exact derivatives of the scenario's reference).
    u_applied : casadi.SX
        Placeholder for the saturated valve input actually applied; adaptive laws that need the
        input use it, and the closed loop substitutes the saturated command.
    x_dot : casadi.SX
        Placeholder for the true plant derivative ``[y', v', p1', p2']``, for *diagnostic outputs
        only* (e.g. the true alpha-dot); the closed loop refuses a law whose ``u`` or
        ``state_dot`` depends on it.
    velocity : str
        ``"measured"`` (default, the paper): the law may use ``x[1]``. ``"eso"`` (rig option, see
        ``docs/rig.md``): a law with an ESO replaces the measured velocity by its estimate
        x2_hat everywhere; a law without one keeps ``x[1]``, and the rig simulator refuses gains
        through which it would still act (e.g. a PID with kd != 0).
    """

    t: ca.SX
    x: ca.SX
    nominal: dict
    reference: list
    u_applied: ca.SX
    x_dot: ca.SX
    velocity: str = "measured"


@dataclass(frozen=True)
class ControlLaw:
    """Symbolic control law returned by :meth:`Controller.build`.

    Attributes
    ----------
    u : casadi.SX
        Valve command before saturation [V].
    state : casadi.SX
        Controller states (column, possibly empty).
    state_names : tuple of str
        One name per controller state.
    state_dot : casadi.SX
        Time derivative of ``state``; may depend on ``ControlContext.u_applied``.
    outputs : dict of str to casadi.SX
        Named signals recorded by the simulator (units in the name's documentation).
    initial_state : callable
        ``initial_state(nominal: PlantParams, gains: Record, scenario: Scenario) -> ndarray``.
    terms : dict of str to casadi.SX
        Intermediate terms of the derivation (errors, sliding surfaces, alpha, ...), not recorded
        but available to the export (``ehopt derive``) and to the verification claims.
    """

    u: ca.SX
    state: ca.SX
    state_names: tuple[str, ...]
    state_dot: ca.SX
    outputs: dict = field(default_factory=dict)
    initial_state: Callable[[PlantParams, Record, Scenario], np.ndarray] | None = None
    terms: dict = field(default_factory=dict)

    def x0(self, nominal: PlantParams, gains: Record, scenario: Scenario) -> np.ndarray:
        """Initial controller state (zeros unless the law says otherwise)."""
        if self.initial_state is None:
            return np.zeros(self.state.numel())
        return np.asarray(self.initial_state(nominal, gains, scenario), dtype=float).ravel()


class Controller(ABC):
    """Base class of controllers. Subclasses are registered by name with :func:`register`."""

    name: ClassVar[str] = ""
    gains_type: ClassVar[type[Record]]
    summary: ClassVar[str] = ""
    recommended_dt: ClassVar[float] = 1e-4
    """Fixed RK4 step [s] at which halving the step changes the maximum error by < 1 %."""

    def default_gains(self) -> Record:
        """The gains used when none are given."""
        return self.gains_type()

    @abstractmethod
    def build(self, ctx: ControlContext, gains: dict) -> ControlLaw:
        """Build the symbolic law from the context and the gain symbols (by field name)."""


_REGISTRY: dict[str, type[Controller]] = {}


def register(cls: type[Controller]) -> type[Controller]:
    """Class decorator adding a controller to the registry under ``cls.name``."""
    if not cls.name or cls.name in _REGISTRY:
        raise ValueError(f"controller name {cls.name!r} empty or already registered")
    _REGISTRY[cls.name] = cls
    return cls


def controller_names() -> list[str]:
    """Registered controller names."""
    return sorted(_REGISTRY)


def get_controller(name: str) -> Controller:
    """Instantiate the controller registered as ``name``.

    Raises
    ------
    InputError
        If no controller has that name; the message lists the valid names.
    """
    try:
        return _REGISTRY[name]()
    except (KeyError, TypeError):  # TypeError: not even a string (from a data file)
        raise InputError("controller", name, f"one of {', '.join(controller_names())}") from None
