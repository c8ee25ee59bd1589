"""The rig's noise, quantiser and sampled controller do what they say (issue 16 points 4, 10).

Each check would fail on a plausible wrong version: p2's noise copied from p1, a quantiser that
truncates, a controller update other than one forward-Euler step per sample
(``python tests/mutants.py p2-noise-is-p1 quantiser-truncates`` shows the first two).
"""

from __future__ import annotations

import numpy as np
import pytest

from ehopt import PlantParams, Simulator, load_scenario
from ehopt.controllers import PIDGains
from ehopt.rig import RigParams
from ehopt.rig import noise as noise_mod


@pytest.mark.parametrize("bandwidth", [0.0])
def test_noise_channels_are_uncorrelated(bandwidth):
    rig = RigParams(noise_position=1e-6, noise_pressure=5e4, sample_rate=2000.0, seed=3,
                    noise_bandwidth=bandwidth)
    n = noise_mod.noise_sequence(rig, 40000, 5e-4)
    c = np.corrcoef(n.T)
    for i, j in ((0, 1), (0, 2), (1, 2)):  # p2's noise is its own: the load pressure sees it
        assert abs(c[i, j]) < 0.02, (i, j, c[i, j])
    load = n[:, 1] - n[:, 2]  # noise on p1 - p2: sqrt(2) x one chamber's
    assert np.std(load) == pytest.approx(np.sqrt(2) * 5e4, rel=0.03)


def test_quantisation_rounds_to_the_nearest_step():
    """Measured = round((true + noise) / step) step: error within half a step, mean about 0."""
    rig = RigParams(sample_rate=1000.0, noise_position=1e-6, noise_pressure=5e4, seed=5,
                    position_resolution=1e-6, pressure_resolution=1e3)
    sim = Simulator("pid", dt=1e-4, rig=rig)
    res = sim.run(PlantParams(), PIDGains(), load_scenario("low-speed"), duration=1.0)
    noise = noise_mod.noise_sequence(rig, 1000, 1e-3)
    for meas, true, col, step in (("y_measured", "y", 0, 1e-6), ("p1_measured", "p1", 1, 1e3),
                                  ("p2_measured", "p2", 2, 1e3)):
        # row j+1 holds the measurement taken at t_j (row j's time)
        q = (res[meas][1:] - (res[true][:-1] + noise[:, col])) / step
        assert np.max(np.abs(q)) <= 0.5 + 1e-6, meas
        assert abs(np.mean(q)) < 0.06, meas  # truncation: -0.5
        assert np.max(q) > 0.4 and np.min(q) < -0.4, meas  # the whole half-step range is met


def test_controller_states_advance_by_one_forward_euler_step_per_sample():
    """xc[k+1] = xc[k] + Ts f(xm[k], xc[k], s(t_k), u[k]) with the measurement and held command
    of sample k (ESO and adaptive weights of the adaptive law, on a noisy 2 kHz rig)."""
    rig = RigParams(valve_order=2, sample_rate=2000.0, velocity="eso", noise_position=1e-6,
                    noise_pressure=5e4, seed=9)
    name = "rbfsmeso-adaptive"
    sim = Simulator(name, dt=1e-4, rig=rig, output_dt=5e-4, backend="vm")
    L = sim.loop
    P, sc = PlantParams(), load_scenario("high-speed")
    G = L.controller.default_gains()
    res = sim.run(P, G, sc, duration=0.03)
    X, t = res.states, res.t
    n_p, n_k = L.n_plant, L.n_control
    names = list(L.state_names)
    held = [names.index(k) for k in ("y_measured", "p1_measured", "p2_measured", "u_held")]
    fn, p = L.functions, L.pack(P, G, sc, rig)
    Ts = 1.0 / rig.sample_rate
    assert np.allclose(np.diff(t), Ts)
    checked = 0
    for k in range(1, len(t) - 1):
        ym, p1m, p2m, u = X[k + 1, held]  # measured at t_k, command applied from t_k
        xm = np.array([ym, X[k, 1], p1m, p2m])
        xc = X[k, n_p:n_p + n_k]
        s = np.asarray(fn["signals"](t[k], p)).ravel()
        f = np.asarray(fn["control_dot"](xm, xc, s, u, p)).ravel()
        want = xc + Ts * f
        got = X[k + 1, n_p:n_p + n_k]
        scale = np.maximum(np.abs(xc), np.abs(Ts * f)) + 1e-300
        assert np.all(np.abs(got - want) <= 1e-9 * scale + 1e-300), k
        # not trivially: the update moves the states by more than round-off
        checked += np.any(np.abs(Ts * f) > 1e-6 * np.abs(xc))
    assert checked >= len(t) - 3
    # the law's command at t_k is the one held from t_k (ZOH, no computation delay)
    k = len(t) // 2
    xm = np.array([X[k + 1, held[0]], X[k, 1], X[k + 1, held[1]], X[k + 1, held[2]]])
    u_law = float(fn["law"](xm, X[k, n_p:n_p + n_k], np.asarray(fn["signals"](t[k], p)), p))
    assert X[k + 1, held[3]] == pytest.approx(np.clip(u_law, -P.input_limit, P.input_limit),
                                              rel=1e-12)
