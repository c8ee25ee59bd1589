"""Reference trajectories and load disturbances of the paper's two scenarios.

A scenario is data (``ehopt/data/scenarios/*.toml``) plus the fixed formulas below, evaluated
symbolically so that the reference derivatives up to 4th order are exact (CasADi differentiation of
the expression, not finite differences):

``x1d(t) = a sin(2 pi f t) (1 - exp(-c t^3))``

``f_d(t) = F_s (1 - exp(-r (t - t_s)^3)) [t >= t_s] + F_w sin(2 pi f_w t) [t >= t_w]``

**Sign convention.** The force acting on the rod in eq. (1), ``m y'' = p_L A - B y' - A_f S_f + f``,
is ``f = load_sign * f_d`` with ``load_sign = -1`` by default: the load of eq. (42)/(44) pushes the
rod in (against positive y), so holding it takes a positive load pressure p_L = p1 - p2. The
disturbance the design model calls d1 is ``f / m``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import casadi as ca

from .errors import InputError
from .records import Record, quantity

__all__ = ["Scenario", "ScenarioSignals", "scenario_names", "load_scenario", "REFERENCE_ORDER"]

REFERENCE_ORDER = 4
"""Highest derivative of the reference provided to controllers (alpha-dot needs x1d'''')."""


@dataclass(frozen=True)
class Scenario(Record):
    """One tracking scenario: reference, load disturbance and default duration (SI units)."""

    toml_table = "scenario"

    name: str = "custom"
    """Identifier used on the command line."""
    description: str = ""
    """One line shown in reports."""

    amplitude: float = quantity(0.015, "m", lo=0.0, why="eq. 41/43")
    """Reference amplitude a [m]."""
    frequency: float = quantity(0.159, "Hz", lo=0.0, why="eq. 41 (0.159 Hz) / eq. 43 (1 Hz)")
    """Reference frequency f [Hz]."""
    softstart_rate: float = quantity(10.0, "1/s^3", lo=0.0, why="eq. 41/43")
    """Soft-start rate c of the factor 1 - exp(-c t^3) [1/s^3]."""
    load_step: float = quantity(20000.0, "N", why="eq. 42 (20 kN) / eq. 44 (120 kN)")
    """Amplitude F_s of the smooth load step [N]."""
    load_step_start: float = quantity(5.0, "s", lo=0.0, why="eq. 42/44")
    """Start time t_s of the load step [s]."""
    load_step_rate: float = quantity(0.1, "1/s^3", lo=0.0, why="eq. 42/44")
    """Rise rate r of the load step [1/s^3]."""
    load_sine: float = quantity(5000.0, "N", why="eq. 42 (5 kN) / eq. 44 (30 kN)")
    """Amplitude F_w of the sinusoidal load [N]."""
    load_sine_frequency: float = quantity(1.0, "Hz", lo=0.0, why="eq. 42/44: sin(2 pi t)")
    """Frequency f_w of the sinusoidal load [Hz]."""
    load_sine_start: float = quantity(15.0, "s", lo=0.0, why="eq. 42/44")
    """Start time t_w of the sinusoidal load [s]."""
    load_sign: float = quantity(-1.0, "-", lo=-1.0, hi=1.0, why="load pushes the rod in")
    """Direction of the load: f = load_sign * f_d; -1 or +1 [-]."""
    duration: float = quantity(
        20.0, "s", lo=0.0, lo_open=True, why="covers the sine load from 15 s"
    )
    """Default simulated duration [s]."""

    def _check(self) -> None:
        for name in ("name", "description"):
            if not isinstance(getattr(self, name), str):
                raise InputError(self._label(name), getattr(self, name), "a string")
        if self.load_sign not in (-1.0, 1.0):
            raise InputError(self._label("load_sign"), self.load_sign, "-1 or +1")


@dataclass(frozen=True)
class ScenarioSignals:
    """Symbolic scenario: time ``t``, parameter vector ``p`` and the derived signals.

    Attributes
    ----------
    t : casadi.SX
        Time symbol [s].
    p : casadi.SX
        Scenario parameter vector in :meth:`Scenario.names` order.
    reference : list of casadi.SX
        ``[x1d, x1d', x1d'', x1d''', x1d'''']`` in m, m/s, ... (exact derivatives).
    load : casadi.SX
        Load force f_d(t) of eq. (42)/(44) [N].
    rod_force : casadi.SX
        Force on the rod f = load_sign * f_d [N].
    """

    t: ca.SX
    p: ca.SX
    reference: list
    load: ca.SX
    rod_force: ca.SX

    @classmethod
    def build(cls) -> ScenarioSignals:
        t = ca.SX.sym("t")
        p, s = Scenario.symbols("scenario")
        soft = 1 - ca.exp(-s["softstart_rate"] * t**3)
        x1d = s["amplitude"] * ca.sin(2 * math.pi * s["frequency"] * t) * soft
        derivs = [x1d]
        for _ in range(REFERENCE_ORDER):
            derivs.append(ca.jacobian(derivs[-1], t))
        tau = t - s["load_step_start"]
        step = ca.if_else(tau >= 0, s["load_step"] * (1 - ca.exp(-s["load_step_rate"] * tau**3)), 0)
        wave = ca.if_else(
            t >= s["load_sine_start"],
            s["load_sine"] * ca.sin(2 * math.pi * s["load_sine_frequency"] * t),
            0,
        )
        load = step + wave
        return cls(t=t, p=p, reference=derivs, load=load, rod_force=s["load_sign"] * load)

    def functions(self) -> tuple[ca.Function, ca.Function]:
        """``reference(t, p) -> [x1d..x1d'''']`` (5x1) and ``load(t, p) -> f_d`` Functions."""
        ref = ca.Function(
            "reference", [self.t, self.p], [ca.vertcat(*self.reference)], ["t", "p"], ["x1d"]
        )
        load = ca.Function("load", [self.t, self.p], [self.load], ["t", "p"], ["f_d"])
        return ref, load


def _data_dir() -> Path:
    return Path(str(resources.files("ehopt") / "data" / "scenarios"))


def scenario_names() -> list[str]:
    """Names of the scenarios shipped with ehopt (file names without ``.toml``)."""
    return sorted(p.stem for p in _data_dir().glob("*.toml"))


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load a shipped scenario by name (``"low-speed"``) or any scenario TOML file by path.

    Raises
    ------
    InputError
        If the name is unknown (the message lists the valid names) or the file is malformed.
    """
    text = str(name_or_path)
    path = Path(text)
    if not (text.endswith(".toml") or path.exists()):
        path = _data_dir() / f"{text}.toml"
        if not path.exists():
            raise InputError(
                "scenario", text, f"one of {', '.join(scenario_names())} or a .toml file"
            )
    return Scenario.from_toml(path, defaults=Scenario(name=path.stem))
