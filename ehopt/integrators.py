"""Integration methods, registered by name.

Contract: a fixed-step method is an object with ``name``, ``order``, ``summary`` and
``step(f, x, h)`` returning the symbolic state after one step of size ``h``, where ``f(x, c)``
is the right-hand side at the stage time ``t + c h`` (``c`` a Python float). The simulator
evaluates the time signals (reference, load) once per distinct ``c`` and reuses those of ``c = 1``
as ``c = 0`` of the next step, unrolls steps with ``mapaccum`` and compiles the result, so no
Python code runs per step.

``cvodes`` is the adaptive, stiff alternative (SUNDIALS BDF through ``casadi.integrator``); it is
listed here so the command line can name it, and :mod:`ehopt.simulate` drives it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import casadi as ca

from .errors import InputError

__all__ = ["FixedStep", "method_names", "get_method", "ADAPTIVE_METHODS"]

Stage = Callable[[ca.MX, float], ca.MX]


class FixedStep(Protocol):
    name: str
    order: int
    summary: str

    def step(self, f: Stage, x: ca.MX, h: ca.MX) -> ca.MX: ...


@dataclass(frozen=True)
class Euler:
    name: str = "euler"
    order: int = 1
    summary: str = "explicit Euler (for tests and step-size studies)"

    def step(self, f, x, h):
        return x + h * f(x, 0.0)


@dataclass(frozen=True)
class Heun:
    name: str = "heun"
    order: int = 2
    summary: str = "Heun's explicit trapezoidal method"

    def step(self, f, x, h):
        k1 = f(x, 0.0)
        k2 = f(x + h * k1, 1.0)
        return x + h / 2 * (k1 + k2)


@dataclass(frozen=True)
class RK4:
    name: str = "rk4"
    order: int = 4
    summary: str = "classical 4th-order Runge-Kutta (default)"

    def step(self, f, x, h):
        k1 = f(x, 0.0)
        k2 = f(x + h / 2 * k1, 0.5)
        k3 = f(x + h / 2 * k2, 0.5)
        k4 = f(x + h * k3, 1.0)
        return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


_FIXED: dict[str, FixedStep] = {m.name: m for m in (Euler(), Heun(), RK4())}

ADAPTIVE_METHODS = {"cvodes": "SUNDIALS CVODES, BDF with Newton iterations (stiff; adaptive step)"}
"""Adaptive methods by name; ``dt`` is then the largest step, not a fixed one."""


def method_names() -> list[str]:
    """All method names accepted by the simulator."""
    return sorted([*_FIXED, *ADAPTIVE_METHODS])


def get_method(name: str) -> FixedStep | None:
    """The fixed-step method named ``name``, or None for an adaptive method.

    Raises
    ------
    InputError
        For an unknown name; the message lists the valid ones.
    """
    if name in _FIXED:
        return _FIXED[name]
    if name in ADAPTIVE_METHODS:
        return None
    raise InputError("method", name, f"one of {', '.join(method_names())}")
