"""Certified ultimate |e1| bounds for candidate gains: a step-1 claim per scenario, proved soundly.

For each scenario the claim is the one of ``studies/generate_claims.py`` (claim (a')), written for
the candidate gains: ``V1 = s1^2/2`` decreases outside ``{V1 <= level}`` for all
``|d1~| <= D`` and ``|e3| <= E``, on the step-1 error dynamics (the verifier checks that reduction
against the controller's own expressions). Its inputs come from:

* ``D``: the ESO error bound ``(3/omega_e) sup|d1'|`` of the scenario's load (proven,
  :func:`ehopt.observer.error_bound`), plus, when noise is modelled, the ESO's response to bounded
  sensor noise (L1 norms below, exact) -- that part assumes the noise bounded by its peak factor;
* ``E``: 1.5 x the largest |e3| of the fine simulation of the candidate gains -- **from
  simulation**, an assumption the certificate states.

The level is ``(1.1 r)^2 / 2`` with ``mu r + (2/pi) eta1 atan(K1 r) = D + E/m``; the e1 bound is
:func:`ehopt.verify.bounds.e1_bound` of the certified claim, i.e. ``sqrt(2 level)/(c_e1 + k1)``,
plus the position-noise peak when noise is modelled (the law sees the measured error).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from ..observer import error_bound
from ..params import PlantParams
from ..records import Record
from ..scenarios import Scenario
from ..verify.bounds import e1_bound
from ..verify.check import verify_claim
from ..verify.claims import claim_from_dict

__all__ = ["ESO_POSITION_NOISE_L1", "E3_FACTOR", "d1_bound", "s1_radius", "predicted_bound",
           "step1_claim", "CertifiedBound", "certify"]

E3_FACTOR = 1.5
"""The claim's e3 input is this multiple of the fine simulation's max |e3| (an assumption)."""


def _position_noise_l1() -> float:
    """L1 norm of the impulse response of ``s^2/(s+1)^3`` (ESO: position noise -> d1_hat / w^2).

    ``h(tau) = exp(-tau)(1 - 2 tau + tau^2/2)`` has the primitive ``F = exp(-tau)(tau - tau^2/2)``
    and changes sign at ``tau = 2 -+ sqrt 2``.
    """
    F = lambda x: math.exp(-x) * (x - x * x / 2)  # noqa: E731
    a, b = 2 - math.sqrt(2), 2 + math.sqrt(2)
    return abs(F(a)) + abs(F(b) - F(a)) + abs(F(b))


ESO_POSITION_NOISE_L1 = _position_noise_l1()
"""``||h||_1`` with ``d1_hat = w^2 h * n_y`` (about 0.62); pressure noise enters through
``w^3/(s+w)^3``, whose impulse response is positive with L1 norm 1."""


def d1_bound(omega_e: float, scenario: Scenario, plant: PlantParams, noise=None) -> float:
    """Bound on |d1~| [m/s^2]: the load part, plus the noise part if ``noise`` is given."""
    D = error_bound(omega_e, scenario, plant.mass)
    if noise is not None:
        n_y = noise.peak_factor * noise.sigma_y
        n_p = noise.peak_factor * noise.sigma_p
        D += omega_e**2 * ESO_POSITION_NOISE_L1 * n_y + 2 * plant.area * n_p / plant.mass
    return D


def s1_radius(mu: float, eta1: float, K1: float, rhs: float) -> float:
    """r >= 0 with ``mu r + (2/pi) eta1 atan(K1 r) = rhs`` (bisection to the upper side)."""
    f = lambda r: mu * r + (2 / math.pi) * eta1 * math.atan(K1 * r) - rhs  # noqa: E731
    lo, hi = 0.0, max(rhs / max(mu, 1e-300), 1e-12)
    while f(hi) < 0:
        hi *= 2
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if f(mid) < 0 else (lo, mid)
    return hi


def _up(x: float, digits: int = 3) -> float:
    """Round up to ``digits`` significant digits (claim inputs and levels must not shrink)."""
    if x == 0:
        return 0.0
    e = math.floor(math.log10(abs(x))) - digits + 1
    return math.ceil(x / 10**e) * 10**e


def _level(G: Record, D: float, E: float, mass: float, rounded: bool = True) -> float:
    r = s1_radius(G.mu, G.eta1, G.K1, D + E / mass)
    level = 0.5 * (1.1 * r) ** 2
    return _up(level) if rounded else level


def predicted_bound(G: Record, D: float, E: float, mass: float, noise=None,
                    rounded: bool = True) -> float:
    """The e1 bound the claim will give if it is certified [m] (what the solvers constrain).

    ``rounded=False`` skips the claim's upward rounding of D and the level (three significant
    digits, at most 1 %) and of E (two, at most 10 %): a smooth function of the gains for
    finite differences, which the rounded staircase is not (a relative step of 1e-5 in mu or
    omega_e moves the rounded bound by 0 or by a whole rounding step).
    """
    extra = noise.peak_factor * noise.sigma_y if noise is not None else 0.0
    if rounded:
        D, E = _up(D), _up(E, 2)
    return math.sqrt(2 * _level(G, D, E, mass, rounded)) / (G.c_e1 + G.k1) + extra


def step1_claim(controller: str, G: Record, plant: PlantParams, D: float, E: float,
                name: str = "tune-step1") -> dict:
    """The step-1 claim (as TOML tables) for gains ``G`` and input bounds ``D``, ``E``."""
    D, E = _up(D), _up(E, 2)
    return {
        "claim": {
            "name": name,
            "description": "Step 1 with the e3/m coupling for tuned gains: ultimate bound on s1",
            "system": "step1",
            "controller": controller,
            "lyapunov": "0.5*s1^2",
            "condition": "decrease",
            "level": _level(G, D, E, plant.mass),
            "expect": "certified",
        },
        "states": {"s1": [-1.0, 1.0]},
        "inputs": {"d1_tilde": [-D, D], "e3": [-E, E]},
        "gains": G.to_dict(),
        "plant": plant.to_dict(),
        "budget": {"max_seconds": 20.0},
    }


@dataclass
class CertifiedBound:
    """Outcome per scenario: ``bound_m`` is None unless the claim was certified."""

    scenario: str
    status: str
    bound_m: float | None
    d1_tilde_bound: float
    e3_bound: float
    e3_source: str
    wall_s: float
    claim: dict

    def to_dict(self) -> dict:
        return {"scenario": self.scenario, "status": self.status, "bound_m": self.bound_m,
                "d1_tilde_bound": self.d1_tilde_bound, "e3_bound": self.e3_bound,
                "e3_source": self.e3_source, "wall_s": self.wall_s}


def certify(problem, gains: Record, evals, noise=None) -> list[CertifiedBound]:
    """Prove one step-1 claim per scenario with the sound verifier (``evals``: fine-grid runs)."""
    out = []
    for scen, ev in zip(problem.scenarios, evals):
        start = time.perf_counter()
        D = d1_bound(gains.omega_e, scen, problem.plant, noise)
        E = E3_FACTOR * ev.max_abs_e3
        data = step1_claim(problem.controller, gains, problem.plant, D, E,
                           name=f"tune-step1-{scen.name}")
        res = verify_claim(claim_from_dict(data, name=data["claim"]["name"]), "sound")
        b = e1_bound(res) if res.status == "certified" else None
        if b is not None and noise is not None:
            b += noise.peak_factor * noise.sigma_y
        out.append(CertifiedBound(
            scenario=scen.name, status=res.status, bound_m=b, d1_tilde_bound=D,
            e3_bound=E, e3_source="1.5 x max |e3| of the fine simulation (assumption)",
            wall_s=time.perf_counter() - start, claim=data))
    return out


def worst(bounds: list[CertifiedBound]) -> float | None:
    """Largest certified bound over the scenarios, None if any is not certified."""
    vals = [b.bound_m for b in bounds]
    return None if any(v is None for v in vals) else float(np.max(vals))
