"""Physical parameters of the valve-controlled cylinder.

Table 1 of the paper gives only A, V0, m, B and rho; every other quantity the models need is an
assumption, justified field by field here and in ``docs/parameters.md``. The values marked
*calibrated* were chosen by ``studies/calibrate_pid.py`` so that the paper's PID reaches the paper's
maximum tracking errors (0.42 mm and 2.8 mm); that study shows how and how close.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .errors import InputError
from .records import Record, quantity

__all__ = ["PlantParams"]


@dataclass(frozen=True)
class PlantParams(Record):
    """Parameters of the two-chamber electro-hydraulic actuator, in SI units.

    Each field carries its unit, admissible range and justification in its metadata
    (``dataclasses.fields(PlantParams)[i].metadata``); the attribute docstrings repeat the unit.
    """

    toml_table = "plant"

    area: float = quantity(0.01, "m^2", lo=0.0, lo_open=True, why="Table 1 (A)")
    """Piston area A acted on by the load pressure [m^2]."""

    volume_1: float = quantity(0.00124, "m^3", lo=0.0, lo_open=True, why="Table 1 (V0)")
    """Volume V01 of chamber 1 at y = 0, including line volume [m^3]."""

    volume_2: float = quantity(
        0.00124, "m^3", lo=0.0, lo_open=True, why="Table 1 (V0); symmetric cylinder assumed"
    )
    """Volume V02 of chamber 2 at y = 0 [m^3]."""

    mass: float = quantity(2000.0, "kg", lo=0.0, lo_open=True, why="Table 1 (m)")
    """Equivalent moving mass m on the rod [kg]."""

    viscous_damping: float = quantity(95.0, "N s/m", lo=0.0, why="Table 1 (B)")
    """Viscous damping coefficient B [N s/m]."""

    density: float = quantity(850.0, "kg/m^3", lo=0.0, lo_open=True, why="Table 1 (rho)")
    """Oil density rho, enters the valve flow gain kq = Cd w / sqrt(rho) [kg/m^3]."""

    bulk_modulus: float = quantity(
        1.4e9,
        "Pa",
        lo=1e8,
        hi=2.5e9,
        why="mineral oil with little entrained air: 1.4 GPa (typ. 1.0-1.8 GPa)",
    )
    """Effective bulk modulus beta of oil, hoses and chamber walls [Pa]."""

    leakage: float = quantity(
        3.9e-11,
        "m^3/(s Pa)",
        lo=0.0,
        hi=1e-9,
        why="calibrated (studies/calibrate_pid.py): least leakage that damps the PID loop",
    )
    """Internal cross-port leakage coefficient Ct [m^3/(s Pa)]."""

    discharge_coefficient: float = quantity(
        0.61, "-", lo=0.0, hi=1.0, lo_open=True, why="sharp-edged orifice, turbulent flow"
    )
    """Valve orifice discharge coefficient Cd [-]."""

    area_gradient: float = quantity(
        0.034, "m", lo=0.0, lo_open=True, why="calibrated; full-periphery port of an 11 mm spool"
    )
    """Orifice area gradient w of the servo-valve spool (port width) [m]."""

    spool_gain: float = quantity(
        1e-4, "m/V", lo=0.0, lo_open=True, why="1 mm spool stroke at the 10 V rated input"
    )
    """Spool opening per unit valve input, x_v = k_i u [m/V]."""

    supply_pressure: float = quantity(
        28e6,
        "Pa",
        lo=0.0,
        lo_open=True,
        why="28 MPa (4000 psi): aerospace/launcher actuator supply",
    )
    """Supply pressure p_s [Pa]."""

    return_pressure: float = quantity(0.3e6, "Pa", lo=0.0, why="0.3 MPa tank-line back pressure")
    """Return (tank) pressure p_r [Pa]."""

    friction_amplitude: float = quantity(
        500.0, "N", lo=0.0, why="seal friction about 0.25 % of p_s A"
    )
    """Coulomb friction amplitude A_f [N]."""

    friction_velocity: float = quantity(
        1e-3,
        "m/s",
        lo=0.0,
        lo_open=True,
        why="1 mm/s transition of S_f(v) = tanh(v / v_f): close to a sign, still smooth",
    )
    """Velocity scale v_f of the smooth Coulomb shape S_f(v) = tanh(v / v_f) [m/s]."""

    input_limit: float = quantity(10.0, "V", lo=0.0, lo_open=True, why="rated servo-valve input")
    """Saturation |u| <= u_max of the valve input [V]."""

    orifice_transition: float = quantity(
        1e4,
        "Pa",
        lo=0.0,
        lo_open=True,
        why="0.1 bar laminar-turbulent transition; keeps sqrt(dp) differentiable at 0",
    )
    """Pressure drop delta below which the orifice law sqrt(dp) is regularised [Pa]."""

    def _check(self) -> None:
        if self.supply_pressure <= self.return_pressure:
            raise InputError(
                self._label("supply_pressure"),
                self.supply_pressure,
                f"a pressure above return_pressure = {self.return_pressure:g} Pa",
            )

    # -- derived quantities ----------------------------------------------------------------------
    @property
    def kq(self) -> float:
        """Valve flow gain kq = Cd w / sqrt(rho): Q = sqrt(2) kq x_v sqrt(dp) [m^2/(s sqrt(Pa))]."""
        return self.discharge_coefficient * self.area_gradient / math.sqrt(self.density)

    @property
    def ku(self) -> float:
        """Combined valve gain k_u = sqrt(2) kq k_i of the paper [m^3/(s V sqrt(Pa))]."""
        return math.sqrt(2.0) * self.kq * self.spool_gain

    @property
    def max_stroke(self) -> float:
        """Largest |y| at which both chamber volumes stay positive [m]."""
        return min(self.volume_1, self.volume_2) / self.area

    @property
    def hydraulic_frequency(self) -> float:
        """Natural frequency omega_h of oil column and mass at y = 0 [rad/s]."""
        stiffness = self.bulk_modulus * self.area**2 * (1 / self.volume_1 + 1 / self.volume_2)
        return math.sqrt(stiffness / self.mass)
