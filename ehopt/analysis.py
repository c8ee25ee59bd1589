"""Linear analysis of a closed loop along a simulated trajectory.

Why this exists: a valve-controlled cylinder is a lightly damped oscillator (oil column and mass,
omega_h of a few hundred rad/s); a proportional position loop with a large velocity gain
``Kv = kp k_u sqrt(dp) / A`` makes it limit-cycle unless the damping ``2 zeta omega_h`` exceeds
Kv. :func:`frozen_spectrum` linearises the closed loop (Jacobian by automatic differentiation) at
every recorded sample and returns the eigenvalues of the hydraulic mode, so a calibration can be
shown not to rely on an unstable loop.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from .closedloop import ClosedLoop
from .results import SimulationResult

__all__ = ["FrozenSpectrum", "frozen_spectrum", "jacobian_function"]


def jacobian_function(loop: ClosedLoop) -> ca.Function:
    """``J(x, t, p) = d rhs / d x`` of the closed loop."""
    s = loop.symbols
    return ca.Function(
        "jac_rhs",
        [s["x"], s["t"], s["p"]],
        [ca.jacobian(s["xdot"], s["x"])],
        ["x", "t", "p"],
        ["J"],
    )


@dataclass(frozen=True)
class FrozenSpectrum:
    """Frozen-time eigenvalues of the hydraulic mode along a trajectory.

    Attributes
    ----------
    t : ndarray
        Sample times [s].
    hydraulic : ndarray of complex
        At each sample, the eigenvalue with the largest imaginary part (the oil-column mode).
    abscissa : ndarray
        Largest real part among all eigenvalues with ``|lambda| > 1 rad/s`` [1/s]. Near-zero
        eigenvalues (the PID integrator, the mean-pressure mode at a closed valve) are left out.
    """

    t: np.ndarray
    hydraulic: np.ndarray
    abscissa: np.ndarray

    @property
    def worst(self) -> float:
        """Largest real part of the hydraulic mode over the trajectory [1/s]."""
        return float(np.max(self.hydraulic.real))

    @property
    def unstable_fraction(self) -> float:
        """Fraction of samples where the hydraulic mode has a positive real part."""
        return float(np.mean(self.hydraulic.real > 0))


def frozen_spectrum(
    loop: ClosedLoop, result: SimulationResult, p: np.ndarray, every: int = 1
) -> FrozenSpectrum:
    """Eigenvalues of the closed-loop Jacobian at the recorded samples of ``result``.

    Parameters
    ----------
    loop : ClosedLoop
        The loop that produced ``result``.
    result : SimulationResult
        A simulation of that loop.
    p : ndarray
        The parameter vector of the run (``loop.pack(...)``).
    every : int
        Use every ``every``-th sample.
    """
    n = loop.n_states
    X = result.states[::every]
    T = result.t[::every]
    J = jacobian_function(loop).map(len(T))
    jac = np.asarray(J(X.T, T[None, :], p)).reshape(n, n, len(T), order="F")
    eig = np.linalg.eigvals(np.moveaxis(jac, 2, 0))
    hyd = eig[np.arange(len(T)), np.argmax(eig.imag, axis=1)]
    big = np.where(np.abs(eig) > 1.0, eig.real, -np.inf)
    return FrozenSpectrum(t=T, hydraulic=hyd, abscissa=big.max(axis=1))
