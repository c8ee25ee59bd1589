"""Parameter covariance from the Gauss-Newton (Fisher) information at the optimum.

The information is the Gauss-Newton matrix ``J'J`` of the residuals weighted by the noise levels
estimated from them (:class:`~ehopt.identify.problem.Problem` assembles it from the segments'
blocks), constrained by the continuity of the shooting nodes: ``Cov(theta)`` is the parameters'
block of the inverse of the KKT matrix ``[[J'J, G'], [G, 0]]`` (``G`` the constraints'
Jacobian), i.e. the covariance with every node state treated as a nuisance parameter tied by the
constraints, solved sparsely for the few parameter columns. It is in log parameters (relative),
converted to each field's unit by ``std(value) = value std(theta)`` (delta method).

Identifiability: the eigen-decomposition of the parameters' information with the initial
states eliminated (``Cov(theta)^-1``). A direction whose relative standard deviation exceeds
:data:`UNIDENTIFIABLE_STD` (or whose eigenvalue is below 1e-12 of the largest: a near-zero
singular value of the scaled Jacobian) is not identifiable from the logs; the parameter with the
largest share of that direction is named, with the excitation that would identify it
(:data:`EXCITATION`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["Covariance", "covariance", "EXCITATION", "UNIDENTIFIABLE_STD", "LOCAL_RATIO"]

LOCAL_RATIO = 0.1
"""If the cost at the start rose above the optimum's by less than this fraction of the rise
the covariance predicts (``0.5 d' Cov^-1 d``, ``d`` the step from the start), the cost is far
from the covariance's quadratic: the standard deviations are not to be trusted."""
LOCAL_MIN_SIGMA = 3.0
"""...and only when the start is beyond this many (joint) standard deviations of the optimum,
and the warning names the fields whose start is beyond it on their own."""

UNIDENTIFIABLE_STD = 0.5
"""Relative standard deviation (along an eigen-direction of the information) above which a
parameter is reported as not identifiable from the logs."""

EXCITATION = {
    "bulk_modulus": "fast pressure transients: command steps or a multisine with content near "
    "the oil-column frequency (~50 Hz), chamber pressures logged",
    "leakage": "a sustained load pressure: hold a large load, or move slowly against it",
    "mass": "accelerations: a multisine or chirp of the command with content at 2-30 Hz",
    "viscous_damping": "high velocities held for a while: large, slow strokes (a few Hz or "
    "less, at the speed limit)",
    "friction_amplitude": "velocity reversals at low speed: a slow triangle or sine of small "
    "amplitude",
    "spool_gain": "commands that move the rod at speed: larger command amplitudes",
    "supply_pressure": "large valve openings at different load pressures (fast strokes under "
    "high and low loads)",
    "valve_bandwidth": "command content up to and beyond the valve bandwidth (a PRBS or "
    "multisine up to a few hundred Hz)",
    "valve_damping": "command content around the valve bandwidth (a PRBS or multisine up to a "
    "few hundred Hz)",
}
"""What excitation identifies each parameter (the warning's suggestion)."""

_GENERIC = "a richer command: ehopt identify --design-input writes one"


@dataclass
class Covariance:
    """Covariance of the fitted log parameters and what it says about identifiability.

    Attributes
    ----------
    theta : ndarray (p, p)
        Covariance of the log factors (relative units).
    full : ndarray
        Covariance of ``[theta, initial states of each log (scaled)]``.
    eigenvalues : ndarray (p,)
        Of ``Cov(theta)^-1``, ascending.
    eigenvectors : ndarray (p, p)
        Columns matching ``eigenvalues``.
    warnings : list of str
        One line per non-identifiable direction.
    weak : list of str
        The parameters those warnings name.
    """

    theta: np.ndarray
    full: np.ndarray
    eigenvalues: np.ndarray
    eigenvectors: np.ndarray
    warnings: list
    weak: list
    start_check: dict = field(default_factory=dict)

    def check_start(self, theta: np.ndarray, rise: float, fields: tuple[str, ...]) -> None:
        """Compare ``rise``, the cost at the start (log parameters 0, node states fitted) minus
        the cost at the optimum ``theta``, with the rise the covariance predicts; warn (and
        record in :attr:`start_check`) when the actual rise is below :data:`LOCAL_RATIO` of it.

        Under the covariance's own assumptions (a quadratic cost around the optimum, white
        noise of the estimated levels) the two agree; a far smaller actual rise means the
        cost is flat along the way back to the start (a ridge or another basin), so the
        data do not pin the estimate as tightly as its standard deviation says.
        """
        theta = np.asarray(theta, dtype=float)
        predicted = 0.5 * float(theta @ np.linalg.solve(self.theta, theta))
        # |start - value| / std in the field's unit (value = start e^theta, std = value
        # std(theta)): the distance the printed estimate and standard deviation show
        sigmas = np.abs(1.0 - np.exp(-theta)) / np.sqrt(np.clip(np.diag(self.theta), 1e-300,
                                                                 None))
        far = [fields[j] for j in np.argsort(-sigmas) if sigmas[j] > LOCAL_MIN_SIGMA]
        trusted = not (predicted > 0.5 * LOCAL_MIN_SIGMA**2 and rise < LOCAL_RATIO * predicted)
        self.start_check = {"rise": float(rise), "predicted_rise": predicted,
                            "trusted": bool(trusted),
                            "start_sigmas": {n: float(s) for n, s in zip(fields, sigmas)}}
        if trusted:
            return
        names = ", ".join(f"{n} ({sigmas[fields.index(n)]:.3g} std)" for n in far) or \
            "the fitted fields jointly"
        remedy = ("a longer log or a richer excitation (ehopt identify --design-input) "
                  "pins them")
        if rise < 0:
            self.warnings.append(
                f"the fit ended in a worse minimum than the start: the cost at the start is "
                f"{-rise:.3g} below the optimum's (chi^2 / 2); the estimates of {names} and "
                f"their standard deviations are not to be trusted; {remedy}")
            return
        self.warnings.append(
            f"the standard deviations are not to be trusted: the cost at the start is only "
            f"{rise:.3g} above the optimum's (chi^2 / 2), where the covariance predicts "
            f"{predicted:.3g}; the cost is flat along the way back to the start for {names} "
            f"(a ridge or another minimum); {remedy}")

    def correlation(self) -> np.ndarray:
        d = np.sqrt(np.clip(np.diag(self.theta), 1e-300, None))
        return self.theta / np.outer(d, d)


def theta_covariance(problem, w) -> np.ndarray:
    """Covariance of theta: the parameters' block of the inverse of the KKT matrix
    ``[[J'J, G'], [G, 0]]`` (Gauss-Newton information constrained by the continuity)."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    nth = problem.nth
    H = problem.gauss_newton(w)
    G = problem.jacobian_g(w)
    d = np.sqrt(np.clip(H.diagonal(), 1e-300, None))
    Ds = sp.diags(1.0 / d)
    Hs = (Ds @ H @ Ds).tocsc()
    eps = 1e-12
    Hs = Hs + eps * sp.identity(Hs.shape[0], format="csc")
    Gs = (G @ Ds).tocsc()
    K = sp.bmat([[Hs, Gs.T], [Gs, None]], format="csc")
    rhs = np.zeros((K.shape[0], nth))
    rhs[:nth, :nth] = np.eye(nth)
    sol = spla.splu(K).solve(rhs)
    cov = sol[:nth, :nth] / np.outer(d[:nth], d[:nth])
    return 0.5 * (cov + cov.T)


def covariance(problem, w, fields: tuple[str, ...]) -> Covariance:
    """The covariance at ``w`` (noise weights as last set on ``problem``)."""
    cov_theta = theta_covariance(problem, w)
    full = cov_theta
    red = np.linalg.pinv(cov_theta, rcond=1e-14, hermitian=True)
    vals, vecs = np.linalg.eigh(0.5 * (red + red.T))
    warnings, weak = [], []
    top = max(float(vals[-1]), 1e-300)
    for k, lam in enumerate(vals):
        std = 1.0 / np.sqrt(lam) if lam > 0 else np.inf
        if not (std > UNIDENTIFIABLE_STD or lam < 1e-12 * top):
            continue
        vec = vecs[:, k]
        j = int(np.argmax(np.abs(vec)))
        name = fields[j]
        share = [f"{fields[i]} {vec[i]:+.2f}" for i in np.argsort(-np.abs(vec))[:3]
                 if abs(vec[i]) > 0.2]
        if name not in weak:
            weak.append(name)
        warnings.append(
            f"{name} is not identifiable from these logs (singular value {lam:.3g} of the "
            f"scaled information: relative std {std:.3g} along {', '.join(share)}); to "
            f"identify it, log {EXCITATION.get(name, _GENERIC)}")
    return Covariance(cov_theta, full, vals, vecs, warnings, weak)
