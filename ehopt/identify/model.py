"""The model that is fitted: ehopt's own truth plant and servo valve, driven by the logged command.

One log row (``t[k]`` to ``t[k+1]``) is one CasADi Function, :func:`row_step`: the truth model of
:mod:`ehopt.plant` (``truth_rhs``, eq. 1-6) with the spool of :mod:`ehopt.rig.loop`
(``valve_rhs``, clipped at the rated input as the rig's loop clips it) between the held command
and the flow equations, integrated by RK4 (:mod:`ehopt.integrators`) over the ``m`` held parts
of the row, the load interpolated linearly between the rows. Nothing is re-derived here.

The fitted fields enter as ``value = start * exp(theta)``: the estimator works in log
parameters (relative changes, scale-free), the other fields keep the values of the start
parameters (an input of the compiled code, so one library serves every start).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca

from ..errors import InputError
from ..integrators import get_method
from ..params import PlantParams
from ..plant import STATE_NAMES, truth_rhs
from ..rig.loop import VALVE_STATES, valve_rhs
from ..rig.params import RigParams
from ..robust.spreads import ALIASES, DEFAULT_PARAMETERS

__all__ = ["ModelSpec", "row_step", "RIG_FIELDS", "default_fields", "resolve_fields",
           "STATE_SCALE", "CHANNELS", "field_unit"]

RIG_FIELDS = ("valve_bandwidth", "valve_damping")
"""Rig fields the estimator can fit (the valve's; noise levels come from the residuals)."""

STATE_SCALE = {"y": 0.01, "v": 0.1, "p1": 1e7, "p2": 1e7, "spool": 1.0, "spool_rate": 300.0}
"""Typical magnitude of each state: the decision variables are the states divided by it."""

CHANNELS = ("y", "v", "p1", "p2")
"""Measured channels, in the order of the residual blocks; each is one state of the model."""


def default_fields(valve_order: int) -> tuple[str, ...]:
    """The seven default spread parameters, plus the valve's bandwidth and damping if any."""
    rig = RIG_FIELDS[:valve_order] if valve_order else ()
    return DEFAULT_PARAMETERS + rig


def resolve_fields(text: str | None, valve_order: int) -> tuple[str, ...]:
    """Fields of ``--fit`` (comma separated; aliases of the spread file allowed)."""
    if text is None:
        return default_fields(valve_order)
    names = [n.strip() for n in str(text).split(",") if n.strip()]
    if not names:
        raise InputError("--fit", text, "a comma-separated list of plant or valve fields")
    valid = [n for n in PlantParams.names() if n not in ("input_limit",)] + list(RIG_FIELDS)
    out = []
    for name in names:
        field = ALIASES.get(name, name)
        if field not in valid:
            raise InputError("--fit", name, f"a plant or valve field: one of {', '.join(valid)} "
                             f"(aliases {', '.join(ALIASES)})")
        if field in RIG_FIELDS and valve_order == 0:
            raise InputError("--fit", name, "a plant field (the start parameters have an ideal "
                             "valve; give --params with a [rig] valve_order >= 1)")
        if field == "valve_damping" and valve_order == 1:
            raise InputError("--fit", name, "valve_bandwidth only (a first-order valve has no "
                             "damping)")
        if field in out:
            raise InputError("--fit", name, "each field once")
        out.append(field)
    return tuple(out)


def field_unit(name: str) -> str:
    record = RigParams if name in RIG_FIELDS else PlantParams
    return next(f.metadata["unit"] for f in record.quantity_fields() if f.name == name)


@dataclass(frozen=True)
class ModelSpec:
    """Structure of the fitted model (what is compiled in).

    Attributes
    ----------
    fit : tuple of str
        Fitted fields (:class:`PlantParams` names and :data:`RIG_FIELDS`).
    valve_order : int
        0 (the spool follows the command), 1 or 2 (``RigParams.valve_order``).
    parts : int
        Held command values per log row.
    steps : int
        RK4 steps per part.
    """

    fit: tuple[str, ...]
    valve_order: int
    parts: int = 1
    steps: int = 1

    @property
    def state_names(self) -> tuple[str, ...]:
        return STATE_NAMES + VALVE_STATES[:self.valve_order]

    @property
    def nx(self) -> int:
        return 4 + self.valve_order

    @property
    def n_base(self) -> int:
        return len(PlantParams.names()) + len(RigParams.names())

    def base_vector(self, plant: PlantParams, rig: RigParams):
        """The start values of every plant and rig field, as fed to :func:`row_step`."""
        import numpy as np

        return np.concatenate([plant.to_vector(), rig.to_vector()])

    def scale(self):
        import numpy as np

        return np.array([STATE_SCALE[n] for n in self.state_names])


def _parameters(spec: ModelSpec, theta, base) -> tuple[dict, dict]:
    names_p, names_r = PlantParams.names(), RigParams.names()
    values = {}
    for k, n in enumerate(names_p + names_r):
        values[n] = base[k]
    for j, n in enumerate(spec.fit):
        values[n] = values[n] * ca.exp(theta[j])
    return ({n: values[n] for n in names_p}, {n: values[n] for n in names_r})


def row_step(spec: ModelSpec) -> ca.Function:
    """``row(x, theta, base, u[parts], f0, f1, h) -> x_next``: one log row of the model.

    ``x`` are the plant states ``y, v, p1, p2`` (m, m/s, Pa, Pa) and the spool states (V, V/s),
    ``theta`` the log factors of the fitted fields, ``base`` the start values
    (:meth:`ModelSpec.base_vector`), ``u`` the held commands [V], ``f0, f1`` the external force
    [N] at the row's two ends and ``h`` the row's length [s].
    """
    if spec.valve_order not in (0, 1, 2):
        raise InputError("rig.valve_order", spec.valve_order, "0, 1 or 2")
    nx, m, n = spec.nx, spec.parts, spec.steps
    x = ca.SX.sym("x", nx)
    theta = ca.SX.sym("theta", len(spec.fit))
    base = ca.SX.sym("base", spec.n_base)
    u = ca.SX.sym("u", m)
    f0, f1, h = ca.SX.sym("f0"), ca.SX.sym("f1"), ca.SX.sym("h")
    P, R = _parameters(spec, theta, base)
    u_max = P["input_limit"]
    rk4 = get_method("rk4")
    hs = h / (m * n)
    xk = x
    for part in range(m):
        uk = u[part]
        for s in range(n):
            start = (part * n + s) / (m * n)

            def f(xs, c, uk=uk, start=start):
                force = f0 + (f1 - f0) * (start + c / (m * n))
                if spec.valve_order:
                    spool = ca.fmin(ca.fmax(xs[4], -u_max), u_max)
                    return ca.vertcat(truth_rhs(xs[:4], spool, force, P),
                                      valve_rhs(xs[4:], uk, spec.valve_order, R))
                return truth_rhs(xs[:4], ca.fmin(ca.fmax(uk, -u_max), u_max), force, P)

            xk = rk4.step(f, xk, hs)
    return ca.Function("row", [x, theta, base, u, f0, f1, h], [xk],
                       ["x", "theta", "base", "u", "f0", "f1", "h"], ["x_next"])


def oil_column_hz(plant: PlantParams) -> float:
    return plant.hydraulic_frequency / (2 * math.pi)
