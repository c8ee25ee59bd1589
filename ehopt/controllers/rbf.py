"""Gaussian RBF networks for f2(x) and g(u, x) (eq. 10, 29-30) and their initial weights.

The network input is the design state ``x = (x1, x2, x3)`` divided by per-input scales, so that the
operating box maps to ``[-1, 1]^3``; the centres form a grid over that cube and every node has the
width ``b = width * grid spacing`` (eq. 10 with one b for all nodes). Both networks share one
layout, so their basis ``h`` is computed once.

Departures from the paper, each recorded in ``docs/errata.md`` and ``docs/controller.md``:

* ``g_hat = g_floor + sum_j max(W_g,j, 0) h_j`` with ``g_floor`` a fixed fraction of the nominal
  g at mid-stroke: g_hat can never reach zero (the paper divides by it unguarded). The adaptive
  law projects each W_g,j onto W_g,j >= 0.
* Initial weights are the least-squares fit of the nominal f2 and g over the operating box (the
  paper gives none); with the paper's adaptation gains in SI units the weights then move little.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np

from ..params import PlantParams
from ..records import Record, quantity

__all__ = ["RBFLayout", "RBFBasis", "initial_weights", "fit_quality", "nominal_g_reference"]


@dataclass(frozen=True)
class RBFLayout(Record):
    """Structure of the two RBF networks (changing it changes the compiled code)."""

    toml_table = "rbf"

    nodes_position: int = quantity(3, "-", lo=1, hi=9, integer=True, why="3 per input: 27 nodes")
    """Centres along x1 [-]."""
    nodes_velocity: int = quantity(3, "-", lo=1, hi=9, integer=True, why="3 per input: 27 nodes")
    """Centres along x2 [-]."""
    nodes_force: int = quantity(3, "-", lo=1, hi=9, integer=True, why="3 per input: 27 nodes")
    """Centres along x3 [-]."""
    scale_position: float = quantity(
        0.02, "m", lo=0.0, lo_open=True, why="reference amplitude 15 mm plus margin"
    )
    """x1 mapped to 1 [m]."""
    scale_velocity: float = quantity(
        0.15, "m/s", lo=0.0, lo_open=True, why="high-speed peak 0.094 m/s, soft-start overshoot"
    )
    """x2 mapped to 1 [m/s]."""
    scale_force: float = quantity(
        2.0e5, "N", lo=0.0, lo_open=True, why="peak load 150 kN plus inertia and margin"
    )
    """x3 mapped to 1 [N]."""
    width: float = quantity(1.0, "-", lo=0.0, lo_open=True, why="b equal to the grid spacing")
    """Node width b as a multiple of the grid spacing (in scaled units) [-]."""
    g_floor_fraction: float = quantity(
        0.2, "-", lo=0.0, hi=1.0, lo_open=True, why="g_hat >= 20 % of the nominal g at mid-stroke"
    )
    """Lower bound of g_hat as a fraction of the nominal g at y = 0, p1 = p2 [-]."""
    fit_points: int = quantity(
        11, "-", lo=2, hi=41, integer=True, why="11^3 samples for the initial least-squares fit"
    )
    """Samples per input of the initial-weight fit [-]."""

    @property
    def node_counts(self) -> tuple[int, int, int]:
        return (self.nodes_position, self.nodes_velocity, self.nodes_force)

    @property
    def scales(self) -> np.ndarray:
        return np.array([self.scale_position, self.scale_velocity, self.scale_force])

    @property
    def size(self) -> int:
        """Number of nodes N of each network."""
        return int(np.prod(self.node_counts))


def _axis(n: int) -> np.ndarray:
    return np.zeros(1) if n == 1 else np.linspace(-1.0, 1.0, n)


@dataclass(frozen=True)
class RBFBasis:
    """Gaussian basis on a grid of centres in scaled coordinates.

    Attributes
    ----------
    centres : ndarray, shape (N, 3)
        Centres c_j in scaled units.
    widths : ndarray, shape (3,)
        Width b along each scaled input (one value per input, shared by all nodes).
    scales : ndarray, shape (3,)
        Physical value of 1 scaled unit for each input.
    """

    centres: np.ndarray
    widths: np.ndarray
    scales: np.ndarray

    @classmethod
    def from_layout(cls, layout: RBFLayout) -> RBFBasis:
        axes = [_axis(n) for n in layout.node_counts]
        centres = np.array(list(itertools.product(*axes)))
        spacing = np.array([2.0 / (n - 1) if n > 1 else 1.0 for n in layout.node_counts])
        return cls(centres=centres, widths=layout.width * spacing, scales=layout.scales)

    @property
    def size(self) -> int:
        return len(self.centres)

    def symbolic(self, x: ca.SX) -> ca.SX:
        """``h(x)`` (N x 1) for the physical design state ``x = [x1, x2, x3]``."""
        z = [x[i] / self.scales[i] for i in range(3)]
        # one exp per input and centre coordinate, multiplied: exp(-sum) = prod exp(-term)
        factors = []
        for i in range(3):
            uniq = np.unique(self.centres[:, i])
            factors.append(
                {c: ca.exp(-((z[i] - c) ** 2) / (2 * self.widths[i] ** 2)) for c in uniq}
            )
        rows = [factors[0][c[0]] * factors[1][c[1]] * factors[2][c[2]] for c in self.centres]
        return ca.vertcat(*rows)

    def numeric(self, X: np.ndarray) -> np.ndarray:
        """``h`` at physical states ``X`` (M x 3) -> (M x N)."""
        Z = np.asarray(X, dtype=float) / self.scales
        d = (Z[:, None, :] - self.centres[None, :, :]) / self.widths
        return np.exp(-0.5 * np.sum(d**2, axis=2))


def nominal_g_reference(P) -> ca.SX | float:
    """Nominal g at y = 0 and p1 = p2 = (p_s + p_r)/2 [N/(s V)] (works on symbols or numbers)."""
    sqrt = ca.sqrt if isinstance(P["area"], ca.SX) else math.sqrt
    ku = (
        math.sqrt(2.0)
        * P["discharge_coefficient"]
        * P["area_gradient"]
        / sqrt(P["density"])
        * P["spool_gain"]
    )
    lam = sqrt(0.5 * (P["supply_pressure"] - P["return_pressure"]))
    return P["area"] * P["bulk_modulus"] * ku * lam * (1 / P["volume_1"] + 1 / P["volume_2"])


def _fit_states(layout: RBFLayout) -> np.ndarray:
    axis = np.linspace(-1.0, 1.0, layout.fit_points)
    grid = np.array(list(itertools.product(axis, axis, axis)))
    return grid * layout.scales


@lru_cache(maxsize=32)
def _initial_weights_cached(layout: RBFLayout, nominal: PlantParams):
    from ..plant import build_plant

    plant = build_plant()
    basis = RBFBasis.from_layout(layout)
    X = _fit_states(layout)
    p = nominal.to_vector()
    n = len(X)
    y, v, x3 = X[:, 0], X[:, 1], X[:, 2]
    pm = 0.5 * (nominal.supply_pressure + nominal.return_pressure)
    p1 = pm + 0.5 * x3 / nominal.area
    p2 = pm - 0.5 * x3 / nominal.area
    f2 = np.asarray(plant.f2.map(n)(y, v, x3, p)).ravel()
    g_pos = np.asarray(plant.g.map(n)(np.ones(n), y, p1, p2, p)).ravel()
    g_neg = np.asarray(plant.g.map(n)(-np.ones(n), y, p1, p2, p)).ravel()
    g_mean = 0.5 * (g_pos + g_neg)
    g_floor = layout.g_floor_fraction * nominal_g_reference(nominal.to_dict())
    H = basis.numeric(X)
    wf, *_ = np.linalg.lstsq(H, f2, rcond=None)
    from scipy.optimize import nnls  # here: importing scipy.optimize costs 0.3 s per process

    wg, _ = nnls(H, np.maximum(g_mean - g_floor, 0.0))
    rel_f = float(np.max(np.abs(H @ wf - f2)) / np.max(np.abs(f2)))
    rel_g = float(np.max(np.abs(g_floor + H @ wg - g_mean)) / np.max(np.abs(g_mean)))
    return wf, wg, rel_f, rel_g


def initial_weights(layout: RBFLayout, nominal: PlantParams) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares weights of f2 and g (mean of both valve directions) over the operating box.

    The f2 weights are an ordinary least-squares fit; the g weights a non-negative one of
    ``g - g_floor`` (the projection set of the adaptive law). Chamber pressures at the fit points
    follow from x3 with ``p1 + p2 = p_s + p_r``.
    """
    wf, wg, _, _ = _initial_weights_cached(layout, nominal)
    return wf.copy(), wg.copy()


def fit_quality(layout: RBFLayout, nominal: PlantParams) -> dict[str, float]:
    """Largest fit error of f2 and g over the fit grid, relative to the largest |f2| and |g|."""
    _, _, rel_f, rel_g = _initial_weights_cached(layout, nominal)
    return {"f2_max_rel_error": rel_f, "g_max_rel_error": rel_g}
