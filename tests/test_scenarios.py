"""Scenarios: data files, exact reference derivatives, load formulas and sign convention."""

import math

import numpy as np
import pytest

from ehopt import InputError, load_scenario, scenario_names
from ehopt.closedloop import build_closed_loop
from ehopt.scenarios import REFERENCE_ORDER, ScenarioSignals


def test_shipped_scenarios():
    assert {"low-speed", "high-speed"} <= set(scenario_names())
    lo, hi = load_scenario("low-speed"), load_scenario("high-speed")
    assert (lo.frequency, hi.frequency) == (0.159, 1.0)
    assert (lo.load_step, hi.load_step, lo.load_sine, hi.load_sine) == (2e4, 1.2e5, 5e3, 3e4)
    assert lo.duration == hi.duration == 20.0  # covers the sinusoidal load from 15 s
    assert lo.name == "low-speed"


def test_unknown_scenario_lists_choices():
    with pytest.raises(InputError, match="one of high-speed, low-speed"):
        load_scenario("medium")


def test_custom_scenario_file(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text('[scenario]\namplitude = 0.01\nfrequency = 2.0\n')
    sc = load_scenario(path)
    assert sc.name == "mine" and sc.amplitude == 0.01 and sc.load_step == 20000.0
    path.write_text('[scenario]\nload_sign = 0.5\n')
    with pytest.raises(InputError, match="load_sign"):
        load_scenario(path)


def _closed_form(t, a, f, c):
    w = 2 * math.pi * f
    s, co = np.sin(w * t), np.cos(w * t)
    e = np.exp(-c * t**3)
    soft = 1 - e
    d_soft = 3 * c * t**2 * e
    return a * s * soft, a * (w * co * soft + s * d_soft)


@pytest.mark.parametrize("name", ["low-speed", "high-speed"])
def test_reference_and_derivatives_are_exact(name):
    sc = load_scenario(name)
    ref, _ = ScenarioSignals.build().functions()
    t = np.linspace(0.0, 3.0, 301)
    R = np.asarray(ref.map(len(t))(t[None, :], sc.to_vector()))
    assert R.shape == (REFERENCE_ORDER + 1, len(t))
    x, dx = _closed_form(t, sc.amplitude, sc.frequency, sc.softstart_rate)
    np.testing.assert_allclose(R[0], x, atol=1e-15)
    np.testing.assert_allclose(R[1], dx, rtol=1e-12, atol=1e-14)
    # each derivative is the derivative of the previous one (central differences, h = 1e-5)
    h = 1e-5
    for k in range(1, REFERENCE_ORDER + 1):
        plus = np.asarray(ref.map(len(t))(t[None, :] + h, sc.to_vector()))[k - 1]
        minus = np.asarray(ref.map(len(t))(t[None, :] - h, sc.to_vector()))[k - 1]
        fd = (plus - minus) / (2 * h)
        np.testing.assert_allclose(R[k], fd, rtol=1e-5, atol=1e-6 * np.max(np.abs(R[k])))


def test_load_follows_eq_42_and_44():
    _, load = ScenarioSignals.build().functions()
    for name, (step, sine) in {"low-speed": (2e4, 5e3), "high-speed": (1.2e5, 3e4)}.items():
        p = load_scenario(name).to_vector()
        assert float(load(4.99, p)) == 0.0
        t = 8.0
        assert float(load(t, p)) == pytest.approx(step * (1 - math.exp(-0.1 * (t - 5) ** 3)))
        t = 17.3
        assert float(load(t, p)) == pytest.approx(
            step * (1 - math.exp(-0.1 * (t - 5) ** 3)) + sine * math.sin(2 * math.pi * t))


def test_load_pushes_the_rod_in(plant):
    """With load_sign = -1 a positive load demands a positive load pressure to hold position."""
    loop = build_closed_loop("pid")
    sc = load_scenario("high-speed")
    from ehopt.controllers import PIDGains

    p = loop.pack(plant, PIDGains(), sc)
    x = loop.initial_state(plant, PIDGains(), sc)
    xdot = np.asarray(loop.rhs(x, 10.0, p)).ravel()
    assert xdot[1] < 0  # the load accelerates the rod towards negative y
