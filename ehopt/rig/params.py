"""Rig-like non-idealities as data: servo-valve spool dynamics, sensor noise, sampling, velocity.

The paper's simulation is ideal: the valve spool follows the command instantly, the controller sees
the exact state continuously, and the velocity is measured. :class:`RigParams` (the ``[rig]`` table
of a params TOML file, beside ``[plant]``) describes what a test rig adds. Its defaults are that
ideal case, so every existing result is unchanged; ``--params rig`` selects the bundled preset
(``ehopt/data/rig.toml``) with typical industrial levels. See ``docs/rig.md``.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..errors import InputError
from ..records import Record, quantity

__all__ = ["RigParams", "VELOCITY_SOURCES"]

VELOCITY_SOURCES = ("measured", "eso")
"""Where the control law takes the piston velocity from (see :attr:`RigParams.velocity`)."""


@dataclass(frozen=True)
class RigParams(Record):
    """Servo valve, sensors and controller sampling of a test rig (SI units, Hz for rates).

    ``valve_order``, ``sample_rate`` and ``velocity`` change the structure of the compiled loop;
    every other field is a number fed to it (valve bandwidth and damping, resolutions) or used to
    draw the noise sequences (levels, bandwidth, seed), so they can vary without recompiling.
    """

    toml_table = "rig"

    valve_order: int = quantity(
        0, "-", lo=0, hi=2, integer=True,
        why="0: ideal valve (paper); 1 or 2: first/second-order spool dynamics",
    )
    """Order of the spool dynamics between the command u and the spool position: 0 ideal, 1 first
    order ``tau x' = u - x``, 2 second order ``x'' = w^2 (u - x) - 2 zeta w x'`` [-].
    Typical rig: 2."""

    valve_bandwidth: float = quantity(
        100.0, "Hz", lo=0.0, lo_open=True,
        why="of the order of 100 Hz (-90 deg point at +-40 % input) for industrial two-stage "
        "servo valves (manufacturers' data sheets, e.g. Moog G761/D765)",
    )
    """Spool bandwidth f_v [Hz]: corner frequency ``w = 2 pi f_v`` of the first-order model, natural
    frequency of the second-order one. Typical: 100 Hz (industrial servo valve data sheets)."""

    valve_damping: float = quantity(
        0.7, "-", lo=0.0, lo_open=True,
        why="~0.7: usual second-order fit of servo-valve frequency responses (Merritt; Jelali "
        "and Kroll, Hydraulic Servo-systems, 2003)",
    )
    """Damping ratio zeta of the second-order spool model [-] (unused at order 1).
    Typical: 0.7 (second-order fits of servo-valve data sheets)."""

    noise_position: float = quantity(
        0.0, "m", lo=0.0,
        why="0 ideal; ~1 um RMS for an LVDT/magnetostrictive position sensor with a 16-bit "
        "conversion over a few cm of stroke",
    )
    """RMS of the white noise added to the measured position [m]. Typical: 1e-6 m (1 um)."""

    noise_pressure: float = quantity(
        0.0, "Pa", lo=0.0,
        why="0 ideal; ~0.05 MPa RMS: 0.1 % of a 40-60 MPa full-scale pressure transducer",
    )
    """RMS of the white noise added to each measured chamber pressure [Pa].
    Typical: 5e4 Pa (0.05 MPa)."""

    noise_bandwidth: float = quantity(
        0.0, "Hz", lo=0.0,
        why="0: white up to the Nyquist frequency of the controller's sampling (anti-alias "
        "filter at fs/2)",
    )
    """Band limit of the noise [Hz]: 0 means white at the controller's sample rate (flat up to
    fs/2); a positive value low-passes it (first order) and rescales it to the stated RMS.
    Typical: 0 (sensor faster than the controller)."""

    position_resolution: float = quantity(
        0.0, "m", lo=0.0,
        why="0: no quantisation; e.g. 1 um for a 1 um/count encoder or a 16-bit ADC over 65 mm",
    )
    """Quantisation step of the measured position (rounding to the nearest step) [m]; 0 none.
    Typical: 0 to 1e-6 m."""

    pressure_resolution: float = quantity(
        0.0, "Pa", lo=0.0,
        why="0: no quantisation; e.g. 1 kPa for a 16-bit ADC over 60 MPa",
    )
    """Quantisation step of the measured pressures [Pa]; 0 none. Typical: 0 to 1e3 Pa."""

    sample_rate: float = quantity(
        0.0, "Hz", lo=0.0,
        why="0: continuous controller (paper); 1-10 kHz for digital servo controllers",
    )
    """Rate of the sampled controller with zero-order hold [Hz]; 0 continuous (the paper). When
    any other rig effect is on and this is 0, the controller is sampled at every integration step.
    Typical: 2000 Hz."""

    seed: int = quantity(
        0, "-", lo=0, integer=True, why="any whole number; the same seed gives the same run"
    )
    """Seed of the numpy Generator that draws the noise sequences [-]."""

    velocity: str = "measured"
    """Velocity the control law uses: ``"measured"`` (the true velocity, as the paper assumes) or
    ``"eso"`` (the ESO's estimate x2_hat; see docs/rig.md for what it means for each law).
    Typical rig: ``"eso"`` (no velocity sensor)."""

    def _check(self) -> None:
        if self.velocity not in VELOCITY_SOURCES:
            raise InputError(
                self._label("velocity"), self.velocity, f"one of {', '.join(VELOCITY_SOURCES)}"
            )

    @property
    def is_ideal(self) -> bool:
        """Whether this is the paper's ideal case (continuous law, ideal valve, exact sensors)."""
        return (
            self.valve_order == 0
            and self.noise_position == 0
            and self.noise_pressure == 0
            and self.position_resolution == 0
            and self.pressure_resolution == 0
            and self.sample_rate == 0
            and self.velocity == "measured"
        )

    @property
    def has_noise(self) -> bool:
        return self.noise_position > 0 or self.noise_pressure > 0

    def structure(self) -> tuple:
        """The fields that change the compiled loop: ``(valve_order, sample_rate, velocity)``."""
        return (self.valve_order, self.sample_rate, self.velocity)

    def control_period(self, dt: float) -> float:
        """Sample period of the controller [s]: ``1 / sample_rate``, or ``dt`` if that is 0."""
        return 1.0 / self.sample_rate if self.sample_rate > 0 else dt
