"""Seeded, reproducible sensor-noise sequences, one row per controller sample.

The noise is drawn once per run with ``numpy.random.default_rng(seed)`` (vectorised, no loop per
sample) and fed to the compiled simulation as an input, so the same seed gives the same run and
a longer run starts with the same noise as a shorter one (the Generator draws rows in order).

Each column is Gaussian white noise at the controller's sample rate, hence band-limited to the
Nyquist frequency fs/2. With ``noise_bandwidth = f_c > 0`` it is passed through the first-order
low-pass ``n[k] = a n[k-1] + b w[k]``, ``a = exp(-2 pi f_c Ts)``, started in its stationary
distribution and scaled (``b = sqrt(1 - a^2)``) so that its stationary RMS is still the stated one.
"""

from __future__ import annotations

import math

import numpy as np

from .params import RigParams

__all__ = ["noise_sequence", "NOISE_CHANNELS"]

NOISE_CHANNELS = ("position", "pressure_1", "pressure_2")
"""Columns of :func:`noise_sequence`: added to y [m], p1 [Pa] and p2 [Pa]."""


def noise_sequence(rig: RigParams, n_samples: int, period: float) -> np.ndarray:
    """Noise added to the measurements at each controller sample.

    Parameters
    ----------
    rig : RigParams
        Noise levels (RMS), band limit and seed.
    n_samples : int
        Number of controller samples.
    period : float
        Controller sample period Ts [s].

    Returns
    -------
    ndarray, shape (n_samples, 3)
        Columns as in :data:`NOISE_CHANNELS`; zeros where the level is 0.
    """
    levels = np.array([rig.noise_position, rig.noise_pressure, rig.noise_pressure])
    if not rig.has_noise or n_samples == 0:
        return np.zeros((n_samples, 3))
    w = np.random.default_rng(int(rig.seed)).standard_normal((n_samples, 3))
    if rig.noise_bandwidth > 0:
        a = math.exp(-2.0 * math.pi * rig.noise_bandwidth * period)
        b = math.sqrt(1.0 - a * a)
        # first row drawn from the stationary law (unit variance), the filter continues from it
        zi = a * w[:1]
        from scipy.signal import lfilter  # only here: importing scipy.signal costs 0.3-0.8 s

        w = np.vstack([w[:1], lfilter([b], [1.0, -a], w[1:], axis=0, zi=zi)[0]])
    return w * levels
