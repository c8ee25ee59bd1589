"""PID baseline of the paper (section 3): ``u = kp e + ki int(e) + kd e'`` with ``e = x1d - y``."""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from ..records import Record, quantity
from .base import ControlContext, ControlLaw, Controller, register

__all__ = ["PIDGains", "PID"]


@dataclass(frozen=True)
class PIDGains(Record):
    """PID gains; the valve input is in V and the error in m."""

    toml_table = "gains"

    kp: float = quantity(1500.0, "V/m", lo=0.0, why="paper, section 3")
    """Proportional gain [V/m]."""
    ki: float = quantity(10.0, "V/(m s)", lo=0.0, why="paper, section 3")
    """Integral gain [V/(m s)]."""
    kd: float = quantity(0.0, "V s/m", lo=0.0, why="paper, section 3")
    """Derivative gain on the measured velocity error [V s/m]."""


@register
class PID(Controller):
    """Position PID on the tracking error; derivative from the measured velocity (no filter)."""

    name = "pid"
    gains_type = PIDGains
    summary = "PID baseline (kp = 1500, ki = 10, kd = 0)"

    def build(self, ctx: ControlContext, gains: dict) -> ControlLaw:
        y, v = ctx.x[0], ctx.x[1]
        e = ctx.reference[0] - y
        de = ctx.reference[1] - v
        z = ca.SX.sym("integral_error")
        u = gains["kp"] * e + gains["ki"] * z + gains["kd"] * de
        return ControlLaw(u=u, state=z, state_names=("integral_error",), state_dot=e)
