"""Backstepping RBF sliding-mode control with ESO (RBFSMESO, eq. 13-39), derived symbolically.

Step 1 (virtual control, eq. 15-19)::

    e1 = x1 - x1d,  x2d = x1d' - k1 e1,  e2 = x2 - x2d = e1' + k1 e1,  s1 = c_e1 e1 + e2
    alpha = -m (c_e1 e1' - f1 - x2d' + d1_hat + mu s1) - (2/pi) eta1 m atan(K1 s1)

so that, with e3 = x3 - alpha, ``s1' = -mu s1 - (2/pi) eta1 atan(K1 s1) + d1_tilde + e3/m``. The
paper's eq. (21) drops the e3/m term.

Step 2 (control law, eq. 26-31)::

    s2 = d_e1 e1 + d_e2 e2 + e3
    u  = [-d_e1 e1' - d_e2 e2' + f2_hat + alpha' - eta2 atan(K2 s2) (- corrections)] / g_hat

``alpha'`` is the exact total derivative of alpha by automatic differentiation through every
dependency: x1 (with x1' = x2), x2 (with x2' = x3/m - f1 + d1_hat), the ESO states (with their own
dynamics) and time (through the reference and its derivatives). The only unknown it needs is d1,
replaced by the ESO's estimate; ``e2'`` likewise. The neglected part is ``(d alpha/d x2) d1_tilde``,
which the closed loop records as the difference between ``alpha_dot_true`` and ``alpha_dot``.

Adaptive laws derived from ``L2 = s2^2/2 + W_f~' W_f~ / (2 gamma_f2) + W_g~' W_g~ / (2 gamma_g)``
with ``W~ = W_hat - W*``: the terms in W~ vanish from L2' only for ::

    W_f2' = -gamma_f2 s2 h,   W_g' = +gamma_g s2 h u

the opposite signs of the paper's eq. (39) (``adaptation="printed"`` keeps the printed ones).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import casadi as ca

from ..observer import build_eso
from ..plant import design_f1, design_f2, design_g
from ..records import Record, quantity
from .base import ControlContext, ControlLaw, Controller, register
from .rbf import RBFBasis, RBFLayout, initial_weights, nominal_g_reference

__all__ = [
    "RBFSMESOGains",
    "CorrectedGains",
    "BacksteppingTerms",
    "derive_backstepping",
    "RBFSMESO",
    "RBFSMESOCorrected",
    "RBFSMESOPrinted",
]


@dataclass(frozen=True)
class RBFSMESOGains(Record):
    """Gains of the paper-faithful RBFSMESO law (SI units; e1 in m, s2 in N)."""

    toml_table = "gains"

    k1: float = quantity(3.0, "1/s", lo=0.0, why="paper, section 3")
    """Gain of x2d = x1d' - k1 e1 [1/s]."""
    k2: float = quantity(2.0, "1/s", lo=0.0, why="paper, section 3; unused (erratum E5)")
    """Listed by the paper for e3 = e2' + k2 e2, which contradicts e3 = x3 - alpha; unused [1/s]."""
    c_e1: float = quantity(5.0, "1/s", lo=0.0, why="paper, section 3")
    """Slope of s1 = c_e1 e1 + e2 [1/s]."""
    d_e1: float = quantity(6.0, "N/m", lo=0.0, why="paper, section 3")
    """Weight of e1 in s2 [N/m]."""
    d_e2: float = quantity(1.0, "N s/m", lo=0.0, why="paper, section 3")
    """Weight of e2 in s2 [N s/m]."""
    gamma_f2: float = quantity(12.0, "1/s^2", lo=0.0, why="paper, section 3")
    """Adaptation gain of the f2 network [1/s^2]."""
    gamma_g: float = quantity(2.5, "1/(s^2 V^2)", lo=0.0, why="paper, section 3")
    """Adaptation gain of the g network [1/(s^2 V^2)]."""
    K1: float = quantity(1000.0, "s/m", lo=0.0, lo_open=True, why="paper, section 3")
    """Slope of the sign approximation (2/pi) atan(K1 s1) [s/m]."""
    K2: float = quantity(1000.0, "1/N", lo=0.0, lo_open=True, why="paper, section 3")
    """Slope of the switching term atan(K2 s2) [1/N]."""
    mu: float = quantity(50.0, "1/s", lo=0.0, why="chosen: linear part of the s1 reaching law")
    """Linear gain of the s1 loop (eq. 18) [1/s]."""
    eta1: float = quantity(
        3.0, "m/s^2", lo=0.0, why="chosen: 20x the ESO error bound (eq. 24); sets the s1 bandwidth"
    )
    """Switching gain of the s1 loop [m/s^2]."""
    eta2: float = quantity(
        3.5e7, "N/s", lo=0.0, why="chosen: eq. (40), eta2 pi/2 >= |eps_f| + |eps_g| u_max + |delta|"
    )
    """Switching gain of the s2 loop [N/s]."""
    omega_e: float = quantity(
        2000.0,
        "rad/s",
        lo=0.0,
        lo_open=True,
        why="chosen: ESO errors below the paper's 50/120/666 N",
    )
    """ESO bandwidth omega_e [rad/s]."""


@dataclass(frozen=True)
class CorrectedGains(RBFSMESOGains):
    """Gains of the corrected law: rescaled K2, a linear s2 term and stronger step-1 gains."""

    K2: float = quantity(
        0.01, "1/N", lo=0.0, lo_open=True, why="rescaled: boundary layer of 100 N instead of 1 mN"
    )
    """Slope of the switching term (2/pi) atan(K2 s2) [1/N]."""
    eta2: float = quantity(
        2.0e6, "N/s", lo=0.0, why="chosen: 3x the alpha-dot error (d alpha/d x2) d1~ ~ 6e5 N/s"
    )
    """Switching gain of the s2 loop [N/s]."""
    mu2: float = quantity(3000.0, "1/s", lo=0.0, why="chosen: s2 loop faster than the s1 loop")
    """Linear gain of the s2 loop [1/s]."""
    rho_s2: float = quantity(
        1e-13,
        "s^2/kg^2",
        lo=0.0,
        lo_open=True,
        why="makes s2^2 (N^2) commensurate with s1^2 (m^2/s^2) in V",
    )
    """Weight of s2^2/2 in V = s1^2/2 + rho s2^2/2; the coupling term is -s1/(rho m) [s^2/kg^2]."""


@dataclass(frozen=True)
class BacksteppingTerms:
    """Every intermediate term of the derivation (SX), for export and verification."""

    e1: ca.SX
    e1_dot: ca.SX
    x2d: ca.SX
    x2d_dot: ca.SX
    e2: ca.SX
    e2_dot: ca.SX
    s1: ca.SX
    alpha: ca.SX
    alpha_gradient: dict
    alpha_dot: ca.SX
    x3: ca.SX
    e3: ca.SX
    s2: ca.SX
    x2_dot_estimate: ca.SX


def derive_backstepping(
    ctx: ControlContext,
    G: dict,
    eso_state: ca.SX,
    eso_dot: ca.SX,
    d1_hat: ca.SX,
    x2_dot_estimate: ca.SX,
) -> BacksteppingTerms:
    """Derive e1..s2, alpha and alpha-dot (exact, by AD) on the controller's measurements.

    Parameters
    ----------
    ctx : ControlContext
        Time, measured state, nominal model and reference.
    G : dict
        Gain symbols by name.
    eso_state, eso_dot : casadi.SX
        ESO states and their dynamics (alpha depends on d1_hat, one of them).
    d1_hat : casadi.SX
        Disturbance estimate used in alpha.
    x2_dot_estimate : casadi.SX
        ``x3/m - f1 + d1_hat``, the controller's substitute for the unknown x2'.
    """
    t, x, N, r = ctx.t, ctx.x, ctx.nominal, ctx.reference
    x1, x2 = x[0], x[1]
    m = N["mass"]
    e1 = x1 - r[0]
    e1_dot = x2 - r[1]
    x2d = r[1] - G["k1"] * e1
    x2d_dot = r[2] - G["k1"] * e1_dot
    e2 = x2 - x2d
    e2_dot = x2_dot_estimate - x2d_dot
    s1 = G["c_e1"] * e1 + e2
    f1 = design_f1(x2, N)
    alpha = -m * (G["c_e1"] * e1_dot - f1 - x2d_dot + d1_hat + G["mu"] * s1) - (2 / math.pi) * G[
        "eta1"
    ] * m * ca.atan(G["K1"] * s1)
    for i, name in ((2, "p1"), (3, "p2")):
        if ca.depends_on(alpha, x[i]):  # alpha' would need p1', which the controller cannot know
            raise ValueError(f"alpha depends on {name}; alpha-dot would need its derivative")
    deps, rates = _dependencies(ctx, eso_state, eso_dot, x2_dot_estimate)
    alpha_dot = ca.jtimes(alpha, deps, rates)
    gradient = {
        "x1": ca.jacobian(alpha, x1),
        "x2": ca.jacobian(alpha, x2),
        "eso": ca.jacobian(alpha, eso_state),
        "t": ca.jacobian(alpha, t),
    }
    x3 = N["area"] * (x[2] - x[3])
    e3 = x3 - alpha
    s2 = G["d_e1"] * e1 + G["d_e2"] * e2 + e3
    return BacksteppingTerms(
        e1=e1,
        e1_dot=e1_dot,
        x2d=x2d,
        x2d_dot=x2d_dot,
        e2=e2,
        e2_dot=e2_dot,
        s1=s1,
        alpha=alpha,
        alpha_gradient=gradient,
        alpha_dot=alpha_dot,
        x3=x3,
        e3=e3,
        s2=s2,
        x2_dot_estimate=x2_dot_estimate,
    )


def _dependencies(ctx: ControlContext, eso_state, eso_dot, x2_dot, x1_rate=None):
    """Everything alpha may depend on, with its rate of change.

    The reference enters either as expressions of t (simulation) or, in the export of
    ``ehopt derive``, as free symbols x1d, x1d', ...; then ``d x1d^(k) / dt = x1d^(k+1)``.
    When the law's velocity ``ctx.x[1]`` is the ESO's x2_hat (rig option ``velocity = "eso"``) it
    is one of the ESO states and moves along the ESO's own dynamics, so it is not listed twice.
    ``x1_rate`` is the rate of x1 (the law's velocity by default; the true one for diagnostics).
    """
    x1_rate = ctx.x[1] if x1_rate is None else x1_rate
    if ca.depends_on(eso_state, ctx.x[1]):
        deps = [ctx.x[0], eso_state, ctx.t]
        rates = [x1_rate, eso_dot, ca.SX(1)]
    else:
        deps = [ctx.x[0], ctx.x[1], eso_state, ctx.t]
        rates = [x1_rate, x2_dot, eso_dot, ca.SX(1)]
    r = ctx.reference
    for k in range(len(r) - 1):
        if r[k].is_symbolic():
            deps.append(r[k])
            rates.append(r[k + 1])
    return ca.vertcat(*deps), ca.vertcat(*rates)


def alpha_dot_along(alpha, ctx: ControlContext, eso_state, eso_dot, x2_dot, x1_rate=None):
    """Total derivative of ``alpha`` given a value of x2' (estimated or true)."""
    deps, rates = _dependencies(ctx, eso_state, eso_dot, x2_dot, x1_rate)
    return ca.jtimes(alpha, deps, rates)


class _RBFSMESOBase(Controller):
    """Shared construction; subclasses choose the variant and the adaptive-law signs."""

    gains_type = RBFSMESOGains
    recommended_dt = 5e-6
    corrected = False
    adaptation = "derived"

    def __init__(self, layout: RBFLayout | None = None):
        self.layout = layout or RBFLayout()
        self.basis = RBFBasis.from_layout(self.layout)

    def build(self, ctx: ControlContext, G: dict) -> ControlLaw:
        N = ctx.nominal
        estimated = ctx.velocity == "eso"
        eso = build_eso(ctx.x, N, G["omega_e"], estimated_velocity=estimated)
        meas = ctx  # what the law sees: with velocity = "eso", x2_hat in place of v everywhere
        if estimated:
            meas = replace(ctx, x=ca.vertcat(ctx.x[0], eso.state[1], ctx.x[2], ctx.x[3]))
        bs = derive_backstepping(meas, G, eso.state, eso.state_dot, eso.d1_hat, eso.velocity_model)
        h = self.basis.symbolic(ca.vertcat(meas.x[0], meas.x[1], bs.x3))
        n = self.basis.size
        wf = ca.vertcat(*[ca.SX.sym(f"w_f2_{j}") for j in range(n)])
        wg = ca.vertcat(*[ca.SX.sym(f"w_g_{j}") for j in range(n)])
        g_floor = self.layout.g_floor_fraction * nominal_g_reference(N)
        s1, s2 = bs.s1, bs.s2
        sign = -1.0 if self.adaptation == "derived" else 1.0
        wf_dot = sign * G["gamma_f2"] * s2 * h
        raw_g = -sign * G["gamma_g"] * s2 * h * ctx.u_applied
        if self.corrected:
            # known model structure first, the networks learn what it misses
            f2_hat = design_f2(meas.x[0], meas.x[1], bs.x3, N) + ca.dot(wf, h)
            bracket = (
                -G["d_e1"] * bs.e1_dot
                - G["d_e2"] * bs.e2_dot
                + f2_hat
                + bs.alpha_dot
                - G["mu2"] * s2
                - (2 / math.pi) * G["eta2"] * ca.atan(G["K2"] * s2)
                - s1 / (G["rho_s2"] * N["mass"])
            )
            # g_hat > 0, so sign(u) = sign(bracket): the valve direction is known before dividing
            g_model = design_g(bracket, ctx.x[0], ctx.x[2], ctx.x[3], N)
            g_hat = ca.fmax(g_model + ca.dot(wg, h), g_floor)
            limit = nominal_g_reference(N)  # box projection |W_g,j| <= g_ref keeps g_hat sane
            wg_dot = ca.if_else(ca.logic_or(ca.fabs(wg) < limit, wg * raw_g < 0), raw_g, 0)
        else:
            f2_hat = ca.dot(wf, h)
            g_hat = g_floor + ca.dot(ca.fmax(wg, 0), h)
            bracket = (
                -G["d_e1"] * bs.e1_dot
                - G["d_e2"] * bs.e2_dot
                + f2_hat
                + bs.alpha_dot
                - G["eta2"] * ca.atan(G["K2"] * s2)
            )
            wg_dot = ca.if_else(ca.logic_or(wg > 0, raw_g > 0), raw_g, 0)  # projection W_g >= 0
        u = bracket / g_hat

        names = (
            tuple(eso.names)
            + tuple(f"w_f2_{j}" for j in range(n))
            + tuple(f"w_g_{j}" for j in range(n))
        )
        layout, corrected = self.layout, self.corrected

        def initial_state(nominal, gains, scenario):
            if corrected:  # the networks start from the nominal model: zero residual
                return [0.0] * (3 + 2 * n)
            w_f, w_g = initial_weights(layout, nominal)
            return [0.0, 0.0, 0.0, *w_f, *w_g]

        x2_dot_true, x3_true = ctx.x_dot[1], bs.x3
        d1_true = x2_dot_true - x3_true / N["mass"] + design_f1(ctx.x[1], N)
        outputs = {
            "s1": s1,
            "s2": s2,
            "e3": bs.e3,
            "alpha": bs.alpha,
            "alpha_dot": bs.alpha_dot,
            "alpha_dot_true": alpha_dot_along(
                bs.alpha, meas, eso.state, eso.state_dot, x2_dot_true, x1_rate=ctx.x[1]
            ),
            "dalpha_dx2": bs.alpha_gradient["x2"],
            # d1_hat is not an output: it is the ESO state d1_hat, recorded as a state
            "d1": d1_true,
            "eso_error_N": N["mass"] * (eso.d1_hat - d1_true),
            "disturbance_N": N["mass"] * d1_true,
            "disturbance_estimate_N": N["mass"] * eso.d1_hat,
            "f2_hat": f2_hat,
            "f2": design_f2(ctx.x[0], ctx.x[1], x3_true, N),
            "g_hat": g_hat,
        }
        terms = {
            "e1": bs.e1,
            "e1_dot": bs.e1_dot,
            "x2d": bs.x2d,
            "x2d_dot": bs.x2d_dot,
            "e2": bs.e2,
            "e2_dot": bs.e2_dot,
            "s1": s1,
            "alpha": bs.alpha,
            "alpha_dot": bs.alpha_dot,
            "x3": bs.x3,
            "e3": bs.e3,
            "s2": s2,
            "x2_dot_estimate": bs.x2_dot_estimate,
            "d1_hat": eso.d1_hat,
            "eso_state": eso.state,
            "eso_dot": eso.state_dot,
            "h": h,
            "w_f2": wf,
            "w_g": wg,
            "f2_hat": f2_hat,
            "g_hat": g_hat,
            "bracket": bracket,
            "u": u,
            "w_f2_dot": wf_dot,
            "w_g_dot_raw": raw_g,
            "w_g_dot": wg_dot,
            "alpha_gradient_x2": bs.alpha_gradient["x2"],
        }
        return ControlLaw(
            u=u,
            state=ca.vertcat(eso.state, wf, wg),
            state_names=names,
            state_dot=ca.vertcat(eso.state_dot, wf_dot, wg_dot),
            outputs=outputs,
            initial_state=initial_state,
            terms=terms,
        )


@register
class RBFSMESO(_RBFSMESOBase):
    """The paper's law (eq. 19, 31) with adaptive laws derived from its L2 (eq. 37)."""

    name = "rbfsmeso"
    summary = "paper-faithful RBFSMESO: eq. (19), (31), derived adaptive signs"


@register
class RBFSMESOCorrected(_RBFSMESOBase):
    """Corrected law: linear -mu2 s2 term, rescaled K2 and the s1/(rho m) coupling term."""

    name = "rbfsmeso-corrected"
    gains_type = CorrectedGains
    summary = "RBFSMESO with linear s2 term, rescaled K2 and the e3/m coupling cancelled"
    corrected = True
    recommended_dt = 1e-4


@register
class RBFSMESOPrinted(_RBFSMESOBase):
    """The paper's law with the adaptive-law signs exactly as printed in eq. (39) (unstable)."""

    name = "rbfsmeso-printed"
    summary = "RBFSMESO with the paper's printed adaptive-law signs (for comparison)"
    adaptation = "printed"
