"""RBFSMESO with networks that learn: rescaled adaptation gains, sigma-modification, projection.

The corrected law (:class:`~ehopt.controllers.backstepping.RBFSMESOCorrected`) keeps the nominal
model and lets two RBF networks learn the residuals ``f2 - f2_model`` and ``g - g_model``. With the
paper's adaptation gains (gamma_f2 = 12, gamma_g = 2.5, chosen for a plant in other units) the
weights move by ~1e-5 of what they should learn in 20 s, so the networks do nothing. This law keeps
the corrected structure and its derivation and changes only the adaptation:

* gains rescaled for SI units: s2 is in N and the residuals are ~1e6 N/s (f2) and ~1e9 N/(s V)
  (g), so gamma_f2 ~ 1e4 and gamma_g ~ 1e6 learn a 20 % valve-gain or leakage error within a
  fraction of a second (``studies/rbf_adaptation.py`` sweeps them);
* sigma-modification ``W' = (derived law) - sigma W``: without persistent excitation the weights
  drift with noise and the boundary-layer error; the leak bounds them (L' <= -mu2 s2^2 - sigma
  |W~|^2 / (2 gamma) + sigma |W*|^2 / (2 gamma) + ...: uniformly ultimately bounded);
* projection of every weight onto a box (|W_f,j| <= w_f2_max, |W_g,j| <= the nominal g at mid
  stroke, as in the corrected law), so g_hat stays positive and bounded whatever happens.

The laws come from ``L2 = s2^2 / 2 + W_f~' W_f~ / (2 gamma_f2) + W_g~' W_g~ / (2 gamma_g)`` with
``W~ = W_hat - W*`` exactly as for the corrected law (``W_f' = -gamma_f2 s2 h``,
``W_g' = +gamma_g s2 h u``); ``tests/test_adaptive.py`` checks by automatic differentiation of the
controller's own s2 along the design model that the weight errors cancel from L2'.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import casadi as ca

from ..records import quantity
from .backstepping import CorrectedGains, RBFSMESOCorrected
from .base import ControlContext, ControlLaw, register
from .rbf import nominal_g_reference

__all__ = ["AdaptiveGains", "RBFSMESOAdaptive"]


@dataclass(frozen=True)
class AdaptiveGains(CorrectedGains):
    """Gains of the adaptive law: the corrected law's, with adaptation that learns."""

    gamma_f2: float = quantity(
        1e4, "1/s^2", lo=0.0, why="studies/rbf_adaptation.py: learns a 2e6 N/s residual in ~1 s"
    )
    """Adaptation gain of the f2 residual network [1/s^2]."""
    gamma_g: float = quantity(
        3e5, "1/(s^2 V^2)", lo=0.0, why="studies/rbf_adaptation.py: 10x below where it oscillates"
    )
    """Adaptation gain of the g residual network [1/(s^2 V^2)]."""
    sigma_f2: float = quantity(0.1, "1/s", lo=0.0, why="10 s memory: bounded, little bias")
    """Sigma-modification (leak towards the nominal model) of the f2 weights [1/s]."""
    sigma_g: float = quantity(0.1, "1/s", lo=0.0, why="10 s memory: bounded, little bias")
    """Sigma-modification of the g weights [1/s]."""
    w_f2_max: float = quantity(
        1e7, "N/s", lo=0.0, lo_open=True, why="about 30 % of the largest nominal f2 (3.4e7 N/s)"
    )
    """Projection bound |W_f,j| <= w_f2_max of each f2 weight [N/s]."""


def _project(w, rate, bound):
    """Stop a weight at the box |w| <= bound when its rate points outwards."""
    return ca.if_else(ca.logic_or(ca.fabs(w) < bound, w * rate < 0), rate, 0)


@register
class RBFSMESOAdaptive(RBFSMESOCorrected):
    """Corrected RBFSMESO whose networks learn (rescaled gamma, sigma-modification, projection)."""

    name = "rbfsmeso-adaptive"
    gains_type = AdaptiveGains
    summary = "corrected RBFSMESO with learning networks: SI-scaled gamma, sigma-mod, projection"

    def build(self, ctx: ControlContext, G: dict) -> ControlLaw:
        law = super().build(ctx, G)
        T = law.terms
        wf, wg, h = T["w_f2"], T["w_g"], T["h"]
        n = h.numel()
        rate_f = T["w_f2_dot"] - G["sigma_f2"] * wf
        rate_g = T["w_g_dot_raw"] - G["sigma_g"] * wg
        wf_dot = _project(wf, rate_f, G["w_f2_max"])
        wg_dot = _project(wg, rate_g, nominal_g_reference(ctx.nominal))
        eso_dot = law.state_dot[: law.state.numel() - 2 * n]
        outputs = {
            **law.outputs,
            "f2_network": ca.dot(wf, h),  # the networks' share of f2_hat and g_hat [N/s], [N/(s V)]
            "g_network": ca.dot(wg, h),
        }
        terms = {**T, "w_f2_dot_derived": T["w_f2_dot"], "w_f2_dot": wf_dot, "w_g_dot": wg_dot}
        return dataclasses.replace(
            law, state_dot=ca.vertcat(eso_dot, wf_dot, wg_dot), outputs=outputs, terms=terms
        )
