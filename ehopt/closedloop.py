"""One symbolic closed loop: plant + controller (+ its observer and adaptive states) + scenario.

:func:`build_closed_loop` assembles the truth plant, a registered controller and the scenario's
reference and load into a single right-hand side ``x' = rhs(x, t, p)`` and an output map
``y = outputs(x, t, p)``, frozen as CasADi Functions. Every consumer (simulation, derivation export,
verification, tuning) uses these Functions, so nothing is derived twice.

The parameter vector ``p`` concatenates four blocks, in this order: the true plant
(:class:`~ehopt.params.PlantParams`), the controller's nominal plant (same fields), the controller
gains and the scenario (:class:`~ehopt.scenarios.Scenario`). :meth:`ClosedLoop.pack` builds it.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from .controllers.base import ControlContext, ControlLaw, Controller, get_controller
from .errors import InputError
from .params import PlantParams
from .plant import STATE_NAMES, truth_rhs
from .records import Record
from .scenarios import Scenario, ScenarioSignals

__all__ = ["ClosedLoop", "build_closed_loop", "BASE_OUTPUTS", "check_unique_names"]

BASE_OUTPUTS = ("x1d", "error", "u", "u_command", "load", "load_pressure")
"""Signals every closed loop records: reference [m], error y - x1d [m], applied and commanded valve
input [V], load f_d [N] and load pressure p1 - p2 [Pa]."""


@dataclass(frozen=True)
class ClosedLoop:
    """A closed loop frozen into CasADi Functions.

    Attributes
    ----------
    controller : Controller
        The controller instance it was built with.
    rhs : casadi.Function
        ``rhs(x, t, p) -> x'``.
    outputs : casadi.Function
        ``outputs(x, t, p) -> y`` with :attr:`output_names` rows.
    state_names, output_names : tuple of str
        Names of the rows of x and y.
    law : ControlLaw
        The symbolic law (for derivation export).
    symbols : dict
        The SX symbols ``x``, ``t``, ``p`` and the expressions ``xdot``, ``y`` behind the Functions,
        plus the parameter namespaces ``plant``, ``nominal``, ``gains``, ``scenario``.
    """

    controller: Controller
    rhs: ca.Function
    outputs: ca.Function
    state_names: tuple[str, ...]
    output_names: tuple[str, ...]
    law: ControlLaw
    symbols: dict

    @property
    def n_states(self) -> int:
        return len(self.state_names)

    def pack(
        self,
        plant: PlantParams,
        gains: Record,
        scenario: Scenario,
        nominal: PlantParams | None = None,
    ) -> np.ndarray:
        """Parameter vector ``p`` for ``rhs``/``outputs``; ``nominal`` defaults to ``plant``."""
        return pack_parameters(self.controller, plant, gains, scenario, nominal)

    def initial_state(
        self,
        plant: PlantParams,
        gains: Record,
        scenario: Scenario,
        nominal: PlantParams | None = None,
    ) -> np.ndarray:
        """Plant at rest at y = 0 with both chambers at (p_s + p_r)/2, then the controller's x0."""
        nominal = plant if nominal is None else nominal
        return np.concatenate([rest_state(plant), self.law.x0(nominal, gains, scenario)])

    def index(self, name: str) -> int:
        """Row of a state name in x."""
        return self.state_names.index(name)


def rest_state(plant: PlantParams) -> np.ndarray:
    """Plant states ``[y, v, p1, p2]`` at rest: y = 0, v = 0, both chambers at (p_s + p_r)/2."""
    pm = 0.5 * (plant.supply_pressure + plant.return_pressure)
    return np.array([0.0, 0.0, pm, pm])


def pack_parameters(
    controller: Controller,
    plant: PlantParams,
    gains: Record,
    scenario: Scenario,
    nominal: PlantParams | None = None,
    *extra: Record,
) -> np.ndarray:
    """``[plant, nominal, gains, scenario, *extra]`` as one vector, the gains checked against the
    controller's record type (``nominal`` defaults to ``plant``; the rig's loop appends its
    record as ``extra``)."""
    gains_type = controller.gains_type
    if not isinstance(gains, gains_type):
        raise InputError(
            "gains",
            type(gains).__name__,
            f"{gains_type.__name__} for controller {controller.name!r}",
        )
    nominal = plant if nominal is None else nominal
    return np.concatenate([r.to_vector() for r in (plant, nominal, gains, scenario, *extra)])


def check_unique_names(controller: str, state_names: tuple, output_names: tuple) -> None:
    """States and outputs are the columns of one table (CSV, npz): every name once."""
    names = ("t", *state_names, *output_names)
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ValueError(f"controller {controller!r}: signal names {twice} appear twice among "
                         "t, the states and the outputs")


def build_closed_loop(controller: str | Controller) -> ClosedLoop:
    """Assemble the closed loop of the truth plant with a controller.

    Parameters
    ----------
    controller : str or Controller
        A registered controller name (see :func:`ehopt.controllers.controller_names`) or an
        instance (for controllers with structural options).
    """
    ctrl = get_controller(controller) if isinstance(controller, str) else controller
    sig = ScenarioSignals.build()
    t = sig.t
    p_plant, plant = PlantParams.symbols("plant")
    p_nom, nominal = PlantParams.symbols("nominal")
    p_gain, gains = ctrl.gains_type.symbols("gains")
    x_plant = ca.vertcat(*[ca.SX.sym(n) for n in STATE_NAMES])
    u_applied = ca.SX.sym("u_applied")
    x_dot_true = ca.SX.sym("x_dot_true", 4)
    # The law is built on free symbols for the time signals (reference and its derivatives, rod
    # force, load), which are substituted by their expressions of t afterwards. The simulator
    # keeps the split form, so an RK4 step evaluates the signals at 3 distinct times, not 4.
    ref_sym = [ca.SX.sym("x1d" if k == 0 else f"x1d_{k}") for k in range(len(sig.reference))]
    force_sym, load_sym = ca.SX.sym("rod_force"), ca.SX.sym("load")
    ctx = ControlContext(
        t=t,
        x=x_plant,
        nominal=nominal,
        reference=ref_sym,
        u_applied=u_applied,
        x_dot=x_dot_true,
    )
    law = ctrl.build(ctx, gains)
    for what, expr in (("u", law.u), ("state_dot", law.state_dot)):
        if ca.depends_on(expr, x_dot_true):
            raise ValueError(f"controller {ctrl.name!r}: {what} uses the true plant derivative")

    u_max = plant["input_limit"]
    u_sat = ca.fmin(ca.fmax(law.u, -u_max), u_max)
    xc_dot = ca.substitute(law.state_dot, u_applied, u_sat)
    plant_dot = truth_rhs(x_plant, u_sat, force_sym, plant)
    x = ca.vertcat(x_plant, law.state)
    xdot_split = ca.vertcat(plant_dot, xc_dot)
    p = ca.vertcat(p_plant, p_nom, p_gain, sig.p)
    s_sym = ca.vertcat(*ref_sym, force_sym, load_sym)
    s_expr = ca.vertcat(*sig.reference, sig.rod_force, sig.load)

    named = {
        "x1d": ref_sym[0],
        "error": x_plant[0] - ref_sym[0],
        "u": u_sat,
        "u_command": law.u,
        "load": load_sym,
        "load_pressure": x_plant[2] - x_plant[3],
    }
    for key, expr in law.outputs.items():
        if key in named:
            raise ValueError(f"controller output {key!r} clashes with a base output")
        named[key] = ca.substitute(ca.substitute(expr, u_applied, u_sat), x_dot_true, plant_dot)
    state_names = STATE_NAMES + tuple(law.state_names)
    check_unique_names(ctrl.name, state_names, tuple(named))
    y_split = ca.vertcat(*named.values())
    xdot = ca.substitute(xdot_split, s_sym, s_expr)
    y = ca.substitute(y_split, s_sym, s_expr)
    rhs = ca.Function("rhs", [x, t, p], [xdot], ["x", "t", "p"], ["xdot"])
    outputs = ca.Function("outputs", [x, t, p], [y], ["x", "t", "p"], ["y"])
    # only the signals the dynamics use (the PID needs x1d and its first derivative only)
    used = [i for i in range(s_sym.numel()) if ca.depends_on(xdot_split, s_sym[i])]
    s_used = ca.vertcat(*[s_sym[i] for i in used])
    rhs_split = ca.Function("rhs_split", [x, s_used, p], [xdot_split], ["x", "s", "p"], ["xdot"])
    signals = ca.Function("signals", [t, p], [ca.vertcat(*[s_expr[i] for i in used])],
                          ["t", "p"], ["s"])
    # the outputs in split form too (batched simulation evaluates the signals once for all samples)
    outputs_split = ca.Function("outputs_split", [x, s_sym, p], [y_split], ["x", "s", "p"], ["y"])
    signals_all = ca.Function("signals_all", [t, p], [s_expr], ["t", "p"], ["s"])
    if rhs.has_free() or outputs.has_free() or rhs_split.has_free():
        raise ValueError(f"controller {ctrl.name!r} uses symbols outside its context")
    symbols = {
        "x": x,
        "t": t,
        "p": p,
        "xdot": xdot,
        "y": y,
        "plant": plant,
        "nominal": nominal,
        "gains": gains,
        "scenario": sig,
        "u": u_sat,
        "rhs_split": rhs_split,
        "signals": signals,
        "outputs_split": outputs_split,
        "signals_all": signals_all,
        "x_plant": x_plant,
        "reference": ref_sym,
        "u_applied": u_applied,
        "p_nominal": p_nom,
        "p_gains": p_gain,
    }
    return ClosedLoop(
        controller=ctrl,
        rhs=rhs,
        outputs=outputs,
        state_names=state_names,
        output_names=tuple(named),
        law=law,
        symbols=symbols,
    )
