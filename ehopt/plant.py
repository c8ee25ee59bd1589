"""Symbolic models of the valve-controlled cylinder.

Two models are built from the same parameter symbols:

* the **truth model** (eq. 1-6): states ``y, v = y', p1, p2``; the simulator integrates it;
* the **design model** (eq. 9): states ``x1 = y, x2 = v, x3 = A p_L`` with ``p_L = p1 - p2`` and
  ``x2' = x3/m - f1(x) + d1``, ``x3' = g(u, x) u - f2(x) + d2``; controllers and proofs use it.

Derived rather than copied (see ``docs/errata.md``): multiplying the load-pressure equation (7) by A
gives ``f2 = beta (1/V1 + 1/V2)(A^2 x2 + Ct x3)``; the paper's eq. (8) drops the factor A from the
leakage term. The orifice law uses the signed, regularised root
``sr(dp) = dp / (dp^2 + delta^2)^(1/4)`` (equal to ``sign(dp) sqrt(|dp|)`` for ``|dp| >> delta``):
it admits reverse flow instead of taking the
root of a negative drop, and keeps the right-hand side differentiable.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca

from .params import PlantParams

__all__ = [
    "PlantModel",
    "build_plant",
    "signed_root",
    "valve_factors",
    "truth_rhs",
    "design_f1",
    "design_f2",
    "design_g",
    "paper_printed_f2",
    "STATE_NAMES",
]

STATE_NAMES = ("y", "v", "p1", "p2")
"""Truth-model states: position [m], velocity [m/s], chamber pressures [Pa]."""


def signed_root(dp, delta):
    """Signed, regularised square root ``dp / (dp^2 + delta^2)^(1/4)`` [sqrt(Pa)]."""
    return dp / ca.sqrt(ca.sqrt(dp**2 + delta**2))


def _ku(P: dict) -> ca.SX:
    return (
        math.sqrt(2.0)
        * P["discharge_coefficient"]
        * P["area_gradient"]
        / ca.sqrt(P["density"])
        * P["spool_gain"]
    )


def chamber_volumes(y, P: dict):
    """Chamber volumes ``V1 = V01 + A y`` and ``V2 = V02 - A y`` [m^3]."""
    return P["volume_1"] + P["area"] * y, P["volume_2"] - P["area"] * y


def valve_factors(u, p1, p2, P: dict):
    """Lambda_1, Lambda_2 of the paper: the root pressure drops across the two metering edges.

    For ``u >= 0`` chamber 1 is fed from supply and chamber 2 drains to return; for ``u < 0`` the
    reverse. Flows are ``Q1 = k_u u Lambda_1`` into chamber 1 and ``Q2 = k_u u Lambda_2`` out of 2.
    """
    ps, pr, delta = P["supply_pressure"], P["return_pressure"], P["orifice_transition"]
    # select the pressure drop first, then take one root: half the square roots of selecting
    # between two roots (SX evaluates both branches of an if_else)
    opening = u >= 0
    lam1 = signed_root(ca.if_else(opening, ps - p1, p1 - pr), delta)
    lam2 = signed_root(ca.if_else(opening, p2 - pr, ps - p2), delta)
    return lam1, lam2


def friction_shape(v, P: dict):
    """Smooth Coulomb shape ``S_f(v) = tanh(v / v_f)`` [-]."""
    return ca.tanh(v / P["friction_velocity"])


def truth_rhs(x, u, force, P: dict) -> ca.SX:
    """Right-hand side of the two-chamber model, eq. (1)-(6).

    Parameters
    ----------
    x : casadi.SX
        State ``[y, v, p1, p2]`` in m, m/s, Pa, Pa.
    u : casadi.SX
        Valve input after saturation [V].
    force : casadi.SX
        External force f on the rod, positive along +y [N].
    P : dict
        Plant parameter symbols or numbers by :class:`PlantParams` field name.
    """
    y, v, p1, p2 = x[0], x[1], x[2], x[3]
    A, Ct, beta = P["area"], P["leakage"], P["bulk_modulus"]
    V1, V2 = chamber_volumes(y, P)
    lam1, lam2 = valve_factors(u, p1, p2, P)
    ku = _ku(P)
    q1 = ku * u * lam1
    q2 = ku * u * lam2
    pl = p1 - p2
    acc = A * pl - P["viscous_damping"] * v - P["friction_amplitude"] * friction_shape(v, P) + force
    return ca.vertcat(
        v,
        acc / P["mass"],
        beta / V1 * (-A * v - Ct * pl + q1),
        beta / V2 * (A * v + Ct * pl - q2),
    )


def design_f1(v, P: dict):
    """``f1(x) = (B x2 + A_f S_f(x2)) / m`` [m/s^2]."""
    return (P["viscous_damping"] * v + P["friction_amplitude"] * friction_shape(v, P)) / P["mass"]


def design_f2(y, v, x3, P: dict):
    """``f2(x) = beta (1/V1 + 1/V2)(A^2 x2 + Ct x3)`` [N/s], derived from eq. (2)-(3) times A."""
    V1, V2 = chamber_volumes(y, P)
    return P["bulk_modulus"] * (1 / V1 + 1 / V2) * (P["area"] ** 2 * v + P["leakage"] * x3)


def paper_printed_f2(y, v, x3, P: dict):
    """f2 as printed after eq. (8): its leakage term lacks the factor A (kept for the erratum)."""
    V1, V2 = chamber_volumes(y, P)
    pl = x3 / P["area"]
    k = 1 / V1 + 1 / V2
    return k * P["area"] ** 2 * P["bulk_modulus"] * v + k * P["bulk_modulus"] * P["leakage"] * pl


def design_g(u, y, p1, p2, P: dict):
    """``g(u, x) = A beta k_u (Lambda_1/V1 + Lambda_2/V2)`` [N/(s V)]; needs p1, p2, not just x3."""
    V1, V2 = chamber_volumes(y, P)
    lam1, lam2 = valve_factors(u, p1, p2, P)
    return P["area"] * P["bulk_modulus"] * _ku(P) * (lam1 / V1 + lam2 / V2)


@dataclass(frozen=True)
class PlantModel:
    """The plant's CasADi Functions, built once from symbolic parameters.

    Attributes
    ----------
    truth : casadi.Function
        ``truth(x[4], u, f, p) -> x'[4]``, eq. (1)-(6).
    f1, f2, g : casadi.Function
        Design-model functions ``f1(v, p)``, ``f2(y, v, x3, p)``, ``g(u, y, p1, p2, p)``.
    """

    truth: ca.Function
    f1: ca.Function
    f2: ca.Function
    g: ca.Function
    paper_f2: ca.Function


def build_plant() -> PlantModel:
    """Build the plant Functions (parameters are the last input, a :class:`PlantParams` vector)."""
    p, P = PlantParams.symbols("plant")
    x = ca.SX.sym("x", 4)
    u, f = ca.SX.sym("u"), ca.SX.sym("f")
    y, v, p1, p2, x3 = (
        ca.SX.sym("y"),
        ca.SX.sym("v"),
        ca.SX.sym("p1"),
        ca.SX.sym("p2"),
        ca.SX.sym("x3"),
    )
    return PlantModel(
        truth=ca.Function(
            "truth", [x, u, f, p], [truth_rhs(x, u, f, P)], ["x", "u", "f", "p"], ["xdot"]
        ),
        f1=ca.Function("f1", [v, p], [design_f1(v, P)], ["v", "p"], ["f1"]),
        f2=ca.Function(
            "f2", [y, v, x3, p], [design_f2(y, v, x3, P)], ["y", "v", "x3", "p"], ["f2"]
        ),
        g=ca.Function(
            "g", [u, y, p1, p2, p], [design_g(u, y, p1, p2, P)], ["u", "y", "p1", "p2", "p"], ["g"]
        ),
        paper_f2=ca.Function(
            "paper_f2",
            [y, v, x3, p],
            [paper_printed_f2(y, v, x3, P)],
            ["y", "v", "x3", "p"],
            ["f2"],
        ),
    )
