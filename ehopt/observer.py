"""Extended state observer of eq. (13) for the lumped disturbance d1.

With the measured position x1, the measured load force x3 = A p_L and the nominal friction f1,
the observer ::

    x1_hat' = x2_hat + 3 w (x1 - x1_hat)
    x2_hat' = x3/m - f1(x2) + xe_hat + 3 w^2 (x1 - x1_hat)
    xe_hat' = w^3 (x1 - x1_hat)

has all three error poles at -w (the bandwidth omega_e) and xe_hat estimates d1 = f/m plus any
model error in the velocity equation. Its error transfer function from d1 is
``-(s^3 + 3 w s^2 + 3 w^2 s) / (s + w)^3``; :func:`error_gain` evaluates its magnitude.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .plant import design_f1

__all__ = ["ESO", "build_eso", "error_gain", "error_bound", "load_rate_bound"]


@dataclass(frozen=True)
class ESO:
    """Symbolic ESO: states, their derivatives and the disturbance estimate.

    Attributes
    ----------
    state : casadi.SX
        ``[x1_hat, x2_hat, xe_hat]`` in m, m/s, m/s^2.
    state_dot : casadi.SX
        Their time derivatives.
    d1_hat : casadi.SX
        The disturbance estimate xe_hat [m/s^2].
    velocity_model : casadi.SX
        ``x3/m - f1(x2) + d1_hat``: the controller's best estimate of x2' [m/s^2].
    """

    state: ca.SX
    state_dot: ca.SX
    d1_hat: ca.SX
    velocity_model: ca.SX

    names = ("x1_hat", "x2_hat", "d1_hat")


def build_eso(x_plant: ca.SX, nominal: dict, omega, *, estimated_velocity: bool = False) -> ESO:
    """Build the ESO on the measured plant state ``[y, v, p1, p2]`` with the nominal model.

    With ``estimated_velocity`` (no velocity sensor, rig option ``velocity = "eso"``) the friction
    model f1 takes the ESO's own estimate x2_hat instead of the measured v, which is then unused.
    """
    z = ca.vertcat(*[ca.SX.sym(n) for n in ESO.names])
    x1 = x_plant[0]
    x2 = z[1] if estimated_velocity else x_plant[1]
    x3 = nominal["area"] * (x_plant[2] - x_plant[3])
    innovation = x1 - z[0]
    accel_model = x3 / nominal["mass"] - design_f1(x2, nominal)
    zdot = ca.vertcat(
        z[1] + 3 * omega * innovation,
        accel_model + z[2] + 3 * omega**2 * innovation,
        omega**3 * innovation,
    )
    return ESO(state=z, state_dot=zdot, d1_hat=z[2], velocity_model=accel_model + z[2])


def error_gain(omega: float, frequency_rad_s: float) -> float:
    """|d1_hat - d1| / |d1| for a sinusoidal disturbance at ``frequency_rad_s`` (steady state)."""
    s = 1j * frequency_rad_s
    return float(np.abs((s**3 + 3 * omega * s**2 + 3 * omega**2 * s) / (s + omega) ** 3))


def load_rate_bound(scenario, mass: float) -> float:
    """Upper bound of |d1'| = |f'| / m for a scenario's load [m/s^3].

    The smooth step ``F_s (1 - exp(-r tau^3))`` rises fastest at ``tau^3 = 2 / (3 r)``, with rate
    ``3 r tau^2 exp(-r tau^3) F_s``; the sine adds at most ``2 pi f_w F_w``.
    """
    r = scenario.load_step_rate
    step = 0.0
    if r > 0:
        tau = (2.0 / (3.0 * r)) ** (1.0 / 3.0)
        step = abs(scenario.load_step) * 3 * r * tau**2 * math.exp(-r * tau**3)
    wave = abs(scenario.load_sine) * 2 * math.pi * scenario.load_sine_frequency
    return (step + wave) / mass


def error_bound(omega: float, scenario, mass: float) -> float:
    """Bound on |d1_hat - d1| [m/s^2] for a scenario, with an exact model and zero initial error.

    The error obeys ``d1~ = H(s) d1'`` with ``H(s) = (s^2 + 3 w s + 3 w^2) / (s + w)^3``, whose
    impulse response ``exp(-w t) (1 + w t + w^2 t^2 / 2)`` is positive, so its L1 norm is
    ``H(0) = 3 / w`` and ``|d1~| <= (3 / w) sup |d1'|``.
    """
    return 3.0 / omega * load_rate_bound(scenario, mass)
