"""The sampled closed loop of a rig: spool dynamics, noisy quantised sensors, a law held by a ZOH.

:func:`build_sampled_loop` splits the closed loop into the pieces a sampled controller needs,
frozen as CasADi Functions (the simulator, ``ehopt/sim/sampled.py``, nests them in mapaccums):

* ``plant(xp, u, f, p)``: truth plant (eq. 1-6) plus spool states; the flow equations see the spool
  position (clipped to the rated input, the spool's end stops), not the command;
* ``measure(xp, n, p)``: ``[y + n_y, v, p1 + n_1, p2 + n_2]``, each rounded to its resolution;
* ``law(xm, xc, s, p)``: the valve command on the measurement ``xm``, the controller states and
  the time signals ``s`` (reference and its derivatives, rod force, load);
* ``control_dot(xm, xc, s, u, p)``: the controller's state derivatives with the applied input u;
* ``outputs(x, t, p)``: the recorded signals of the simulator's output grid.

The state is ``[y, v, p1, p2, spool states, controller states, held signals]``: the held signals
are the saturated command applied since the last sample (``u_held``), its unsaturated value and the
three measurements taken at that sample, so the recorded ``u`` is exactly what the valve got.
The parameter vector is ``[plant, nominal, gains, scenario, rig]`` (:meth:`SampledLoop.pack`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..closedloop import BASE_OUTPUTS, check_unique_names, pack_parameters, rest_state
from ..controllers.base import ControlContext, ControlLaw, Controller, get_controller
from ..params import PlantParams
from ..plant import STATE_NAMES, truth_rhs
from ..records import Record
from ..scenarios import Scenario, ScenarioSignals
from .params import RigParams

__all__ = ["SampledLoop", "build_sampled_loop", "VALVE_STATES", "HELD_STATES"]

VALVE_STATES = ("spool", "spool_rate")
"""Spool position expressed as the equivalent valve input [V], and its rate [V/s]."""

HELD_STATES = ("u_held", "u_command_held", "y_measured", "p1_measured", "p2_measured")
"""Held between samples: applied and unsaturated command [V], measured y [m], p1 and p2 [Pa]."""


def quantise(value, step):
    """Round ``value`` to the nearest multiple of ``step``; unchanged where ``step`` is 0."""
    safe = ca.if_else(step > 0, step, 1.0)
    return ca.if_else(step > 0, safe * ca.floor(value / safe + 0.5), value)


def valve_rhs(xv, u, order: int, R: dict):
    """Spool dynamics of order 1 (``x' = w (u - x)``) or 2 (``x'' = w^2 (u - x) - 2 zeta w x'``).

    ``w = 2 pi f_v`` with ``f_v = valve_bandwidth``; ``xv`` is in volts of equivalent input.
    """
    w = 2 * math.pi * R["valve_bandwidth"]
    if order == 1:
        return w * (u - xv[0])
    return ca.vertcat(xv[1], w**2 * (u - xv[0]) - 2 * R["valve_damping"] * w * xv[1])


@dataclass(frozen=True)
class SampledLoop:
    """A closed loop split for sampled simulation (see the module docstring).

    Attributes
    ----------
    controller : Controller
    valve_order : int
    velocity : str
    functions : dict of str to casadi.Function
        ``plant``, ``measure``, ``law``, ``control_dot``, ``force``, ``signals``, ``outputs``,
        ``du_dv`` (sensitivity of the law to the measured velocity).
    law : ControlLaw
    state_names, output_names : tuple of str
    n_plant : int
        Plant and spool states (first rows of x).
    n_control : int
        Controller states (the rows after them).
    """

    controller: Controller
    valve_order: int
    velocity: str
    functions: dict
    law: ControlLaw
    state_names: tuple[str, ...]
    output_names: tuple[str, ...]
    n_plant: int
    n_control: int

    @property
    def n_states(self) -> int:
        return len(self.state_names)

    @property
    def outputs(self) -> ca.Function:
        return self.functions["outputs"]

    def pack(
        self,
        plant: PlantParams,
        gains: Record,
        scenario: Scenario,
        rig: RigParams,
        nominal: PlantParams | None = None,
    ) -> np.ndarray:
        """Parameter vector ``[plant, nominal, gains, scenario, rig]``."""
        return pack_parameters(self.controller, plant, gains, scenario, nominal, rig)

    def initial_state(
        self,
        plant: PlantParams,
        gains: Record,
        scenario: Scenario,
        nominal: PlantParams | None = None,
    ) -> np.ndarray:
        """At rest at y = 0, chambers at (p_s + p_r)/2, spool closed, the controller's x0."""
        nominal = plant if nominal is None else nominal
        x_rest = rest_state(plant)
        spool = np.zeros(self.valve_order)
        # HELD_STATES: u_held, u_command_held, then the measured y, p1, p2 of the rest state
        held = np.array([0.0, 0.0, x_rest[0], x_rest[2], x_rest[3]])
        return np.concatenate([x_rest, spool, self.law.x0(nominal, gains, scenario), held])


def build_sampled_loop(
    controller: str | Controller, *, valve_order: int = 0, velocity: str = "measured"
) -> SampledLoop:
    """Assemble the sampled closed loop of a controller with the rig's structure.

    Parameters
    ----------
    controller : str or Controller
        Registered name or instance.
    valve_order : {0, 1, 2}
        Spool dynamics (0: the spool follows the held command).
    velocity : {"measured", "eso"}
        The law's velocity (see :class:`~ehopt.rig.params.RigParams`).
    """
    RigParams(valve_order=valve_order, velocity=velocity)  # validates both
    ctrl = get_controller(controller) if isinstance(controller, str) else controller
    sig = ScenarioSignals.build()
    p_plant, P = PlantParams.symbols("plant")
    p_nom, nominal = PlantParams.symbols("nominal")
    p_gain, gains = ctrl.gains_type.symbols("gains")
    p_rig, R = RigParams.symbols("rig")
    p = ca.vertcat(p_plant, p_nom, p_gain, sig.p, p_rig)

    xm = ca.vertcat(*[ca.SX.sym(f"{n}_m") for n in STATE_NAMES])  # what the law measures
    ref = [ca.SX.sym("x1d" if k == 0 else f"x1d_{k}") for k in range(len(sig.reference))]
    force, load = ca.SX.sym("rod_force"), ca.SX.sym("load")
    s = ca.vertcat(*ref, force, load)
    s_expr = ca.vertcat(*sig.reference, sig.rod_force, sig.load)
    u_applied, x_dot = ca.SX.sym("u_applied"), ca.SX.sym("x_dot_true", 4)
    ctx = ControlContext(t=sig.t, x=xm, nominal=nominal, reference=ref, u_applied=u_applied,
                         x_dot=x_dot, velocity=velocity)
    law = ctrl.build(ctx, gains)
    for what, expr in (("u", law.u), ("state_dot", law.state_dot)):
        if ca.depends_on(expr, x_dot):
            raise ValueError(f"controller {ctrl.name!r}: {what} uses the true plant derivative")

    # plant with spool: the flow sees the spool position, clipped at the rated input (end stops)
    xp = ca.vertcat(*[ca.SX.sym(n) for n in STATE_NAMES + VALVE_STATES[:valve_order]])
    u = ca.SX.sym("u")
    u_max = P["input_limit"]
    spool = ca.fmin(ca.fmax(xp[4], -u_max), u_max) if valve_order else u
    plant_dot = truth_rhs(xp[:4], spool, force, P)
    if valve_order:
        plant_dot = ca.vertcat(plant_dot, valve_rhs(xp[4:], u, valve_order, R))

    noise = ca.SX.sym("noise", 3)
    measured = ca.vertcat(
        quantise(xp[0] + noise[0], R["position_resolution"]),
        xp[1],
        quantise(xp[2] + noise[1], R["pressure_resolution"]),
        quantise(xp[3] + noise[2], R["pressure_resolution"]),
    )
    xc = law.state
    control_dot = law.state_dot  # depends on u_applied: the held, saturated command

    # recorded signals: held command and measurements from the state; the law's diagnostics on the
    # true state (the measurement is only defined at samples)
    n_ctrl = xc.numel()
    held = ca.vertcat(*[ca.SX.sym(n) for n in HELD_STATES])
    x_all = ca.vertcat(xp, xc, held)
    true_dot = truth_rhs(xp[:4], spool, force, P)
    named = {
        "x1d": ref[0],
        "error": xp[0] - ref[0],
        "u": held[0],
        "u_command": held[1],
        "load": load,
        "load_pressure": xp[2] - xp[3],
    }
    assert tuple(named) == BASE_OUTPUTS
    for key, expr in law.outputs.items():
        if key in named:
            raise ValueError(f"controller output {key!r} clashes with a base output")
        expr = ca.substitute(expr, ca.vertcat(u_applied, x_dot), ca.vertcat(held[0], true_dot))
        named[key] = ca.substitute(expr, xm, xp[:4])
    if not valve_order:  # the spool follows the held command; otherwise it is a state
        named["spool"] = held[0]
    state_names = (STATE_NAMES + VALVE_STATES[:valve_order] + tuple(law.state_names)
                   + HELD_STATES)
    check_unique_names(ctrl.name, state_names, tuple(named))
    y = ca.substitute(ca.vertcat(*named.values()), s, s_expr)

    def fn(name, ins, outs, in_names, out_names):
        f = ca.Function(name, ins, outs, in_names, out_names)
        if f.has_free():
            raise ValueError(f"controller {ctrl.name!r}: {name} uses symbols outside its context")
        return f

    functions = {
        "plant": fn("plant", [xp, u, force, p], [plant_dot], ["x", "u", "f", "p"], ["xdot"]),
        "measure": fn("measure", [xp, noise, p], [measured], ["x", "noise", "p"], ["xm"]),
        "law": fn("law", [xm, xc, s, p], [law.u], ["xm", "xc", "s", "p"], ["u"]),
        "control_dot": fn("control_dot", [xm, xc, s, u_applied, p], [control_dot],
                          ["xm", "xc", "s", "u", "p"], ["xc_dot"]),
        "du_dv": fn("du_dv", [xm, xc, s, p], [ca.jacobian(law.u, xm[1])],
                    ["xm", "xc", "s", "p"], ["du_dv"]),
        "force": fn("force", [sig.t, p], [sig.rod_force], ["t", "p"], ["f"]),
        "signals": fn("signals", [sig.t, p], [s_expr], ["t", "p"], ["s"]),
        "outputs": fn("outputs", [x_all, sig.t, p], [y], ["x", "t", "p"], ["y"]),
    }
    return SampledLoop(
        controller=ctrl,
        valve_order=valve_order,
        velocity=velocity,
        functions=functions,
        law=law,
        state_names=state_names,
        output_names=tuple(named),
        n_plant=4 + valve_order,
        n_control=n_ctrl,
    )
