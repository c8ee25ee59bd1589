"""Rig-like plant: ideal case unchanged, valve dynamics, noise, ZOH, ESO velocity, preset, CLI."""

import json
import math
import subprocess
import sys
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ehopt import InputError, PlantParams, Simulator, load_scenario
from ehopt.cli import main
from ehopt.controllers import PIDGains
from ehopt.rig import RigParams, load_params, noise_sequence, resolve_params
from ehopt.rig.loop import build_sampled_loop

# Produced by the code before the rig existed (main at ff13b55), high-speed scenario, 6 s,
# RK4 at dt = 1e-4: (max |e|, rms e, max |u|, y(6 s), p1(6 s)).
IDEAL = {
    "pid": (0.0017770708538274566, 0.001135603507572114, 2.6655861990822114,
            -0.0017770708538274787, 14754061.984461607),
    "rbfsmeso-corrected": (1.2936232364994032e-06, 2.3022288525920766e-07, 2.7033051983464453,
                           -1.2936232365214468e-06, 14746978.494874822),
}


@pytest.mark.parametrize("name", sorted(IDEAL))
def test_ideal_case_is_unchanged(name, plant, scenarios):
    """The default rig, and any ideal one, reproduce the pre-rig numbers exactly."""
    for rig in (None, RigParams(seed=7, valve_bandwidth=50.0, noise_bandwidth=10.0)):
        sim = Simulator(name, dt=1e-4, rig=rig)
        res = sim.run(plant, sim.loop.controller.default_gains(), scenarios["high-speed"],
                      duration=6.0)
        m = res.metrics
        got = (m["max_abs_error_m"], m["rms_error_m"], m["max_abs_u"], res["y"][-1],
               res["p1"][-1])
        np.testing.assert_allclose(got, IDEAL[name], rtol=1e-12, atol=0)
        assert res.info["rig"] == (rig or RigParams()).to_dict()


def _step_run(order, scenarios, plant, duration=0.05):
    """PID with kp = kd = 0 and an integrator preloaded so that u = 2 V from t = 0: a step."""
    rig = RigParams(valve_order=order, sample_rate=1000.0, valve_bandwidth=100.0,
                    valve_damping=0.7)
    sim = Simulator("pid", dt=1e-4, rig=rig)
    gains = PIDGains(kp=0.0, ki=1e-9, kd=0.0)
    x0 = sim.loop.initial_state(plant, gains, scenarios["low-speed"])
    x0[sim.loop.state_names.index("integral_error")] = 2.0e9
    return sim.run(plant, gains, scenarios["low-speed"], duration=duration, x0=x0)


@pytest.mark.parametrize("order", [1, 2])
def test_valve_step_response_is_the_analytic_one(order, plant, scenarios):
    res = _step_run(order, scenarios, plant)
    t, spool = res.t, res["spool"]
    assert np.allclose(res["u"][1:], 2.0, rtol=1e-9)
    w, z = 2 * math.pi * 100.0, 0.7
    if order == 1:
        expected = 2.0 * (1 - np.exp(-w * t))
    else:
        wd = w * math.sqrt(1 - z * z)
        expected = 2.0 * (1 - np.exp(-z * w * t) * (np.cos(wd * t)
                                                     + z / math.sqrt(1 - z * z) * np.sin(wd * t)))
    np.testing.assert_allclose(spool, expected, atol=2e-7)
    assert "spool_rate" in res.state_names if order == 2 else "spool_rate" not in res.state_names


def test_noise_has_its_rms_and_is_reproducible():
    rig = RigParams(noise_position=1e-6, noise_pressure=5e4, sample_rate=2000.0, seed=3)
    n = noise_sequence(rig, 40000, 5e-4)
    np.testing.assert_allclose(np.sqrt(np.mean(n**2, axis=0)), [1e-6, 5e4, 5e4], rtol=0.02)
    assert abs(np.corrcoef(n[1:, 0], n[:-1, 0])[0, 1]) < 0.02  # white at the sample rate
    np.testing.assert_array_equal(n, noise_sequence(rig, 40000, 5e-4))
    np.testing.assert_array_equal(n[:1000], noise_sequence(rig, 1000, 5e-4))  # a prefix
    other = noise_sequence(rig.replace(seed=4), 40000, 5e-4)
    assert np.max(np.abs(other - n)[:, 0]) > 1e-6
    # band-limited: first-order low-pass at 200 Hz keeps the RMS, correlates neighbours
    lp = noise_sequence(rig.replace(noise_bandwidth=200.0), 40000, 5e-4)
    np.testing.assert_allclose(np.sqrt(np.mean(lp**2, axis=0)), [1e-6, 5e4, 5e4], rtol=0.05)
    a = math.exp(-2 * math.pi * 200.0 * 5e-4)
    assert np.corrcoef(lp[1:, 1], lp[:-1, 1])[0, 1] == pytest.approx(a, abs=0.03)
    assert not noise_sequence(RigParams(sample_rate=2000.0), 10, 5e-4).any()


def test_noise_enters_the_measurement_at_each_sample(plant, scenarios):
    rig = RigParams(valve_order=1, sample_rate=1000.0, noise_position=1e-6, noise_pressure=5e4,
                    seed=11)
    sim = Simulator("pid", dt=1e-4, rig=rig)
    res = sim.run(plant, PIDGains(), scenarios["low-speed"], duration=0.5)
    noise = noise_sequence(rig, 500, 1e-3)
    # row j+1 holds the measurement taken at t_j = row j's time
    np.testing.assert_allclose(res["y_measured"][1:] - res["y"][:-1], noise[:, 0], atol=1e-15)
    np.testing.assert_allclose(res["p1_measured"][1:] - res["p1"][:-1], noise[:, 1], atol=1e-6)
    np.testing.assert_allclose(res["p2_measured"][1:] - res["p2"][:-1], noise[:, 2], atol=1e-6)
    again = sim.run(plant, PIDGains(), scenarios["low-speed"], duration=0.5)
    np.testing.assert_array_equal(again.states, res.states)
    other = sim.run(plant, PIDGains(), scenarios["low-speed"], duration=0.5,
                    rig=rig.replace(seed=12))
    assert np.max(np.abs(other["u"] - res["u"])) > 1e-4
    q = sim.run(plant, PIDGains(), scenarios["low-speed"], duration=0.5,
                rig=rig.replace(position_resolution=1e-6, pressure_resolution=1e3))
    steps = q["y_measured"][1:] / 1e-6
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-6)
    np.testing.assert_allclose(q["p1_measured"][1:] / 1e3, np.round(q["p1_measured"][1:] / 1e3),
                               atol=1e-9)


def test_zoh_holds_u_between_samples(plant, scenarios):
    """At 100 Hz with outputs every 1 ms, u changes only at the sample instants, to the law's
    value on the state sampled there: u_k = kp (x1d - y)(t_k) + ki z_k."""
    sim = Simulator("pid", dt=1e-4, rig=RigParams(sample_rate=100.0))
    gains = PIDGains()
    res = sim.run(plant, gains, scenarios["high-speed"], duration=0.5)
    u = res["u"][1:].reshape(-1, 10)  # rows: the 10 outputs of one 10 ms sample
    assert np.all(u == u[:, :1])
    assert np.all(np.abs(np.diff(u[:, 0])) > 0)
    k = np.arange(0, 500, 10)  # output rows at the sample instants t_k
    law = -gains.kp * res["error"][k] + gains.ki * res["integral_error"][k]
    np.testing.assert_allclose(u[:, 0], law, rtol=1e-12, atol=1e-15)


def test_eso_velocity_replaces_the_measured_one_in_the_law():
    measured = build_sampled_loop("rbfsmeso-corrected")
    estimated = build_sampled_loop("rbfsmeso-corrected", velocity="eso")
    for loop, uses_v in ((measured, True), (estimated, False)):
        v = loop.functions["law"].sx_in(0)[1]  # the measured velocity of the law's input
        assert ca.depends_on(loop.law.u, v) == uses_v
    # the law's e1' is x2_hat - x1d' (x2_hat: the ESO's second state)
    e1_dot, x2_hat = estimated.law.terms["e1_dot"], estimated.law.state[1]
    ref1 = [s for s in ca.symvar(e1_dot) if s.name() == "x1d_1"][0]
    assert ca.is_equal(ca.simplify(e1_dot - (x2_hat - ref1)), ca.SX(0))
    assert estimated.law.state_names[1] == "x2_hat"


def test_pid_has_no_eso_so_its_velocity_term_is_refused(plant, scenarios):
    rig = RigParams(sample_rate=2000.0, velocity="eso")
    sim = Simulator("pid", dt=1e-4, rig=rig)
    with pytest.raises(InputError, match="rig.velocity.*kd = 0"):
        sim.run(plant, PIDGains(kd=1.0), scenarios["low-speed"], duration=0.01)
    ok = sim.run(plant, PIDGains(), scenarios["low-speed"], duration=0.2)
    ref = Simulator("pid", dt=1e-4, rig=rig.replace(velocity="measured")).run(
        plant, PIDGains(), scenarios["low-speed"], duration=0.2)
    np.testing.assert_array_equal(ok.outputs, ref.outputs)  # kd = 0: v is not in the law


def test_rig_params_validation_and_files(tmp_path):
    with pytest.raises(InputError, match="rig.velocity"):
        RigParams(velocity="tacho")
    with pytest.raises(InputError, match="rig.valve_order"):
        RigParams(valve_order=3)
    with pytest.raises(InputError, match="rig.noise_position"):
        RigParams(noise_position=-1e-6)
    preset = load_params("rig")
    assert preset.plant == PlantParams() and preset.source == "rig"
    assert preset.rig.structure() == (2, 2000.0, "eso")
    assert (preset.rig.valve_bandwidth, preset.rig.valve_damping) == (100.0, 0.7)
    assert (preset.rig.noise_position, preset.rig.noise_pressure) == (1e-6, 5e4)
    assert resolve_params("rig").name == "rig.toml"
    path = tmp_path / "p.toml"
    path.write_text(PlantParams(mass=1500.0).to_toml() + "\n" + preset.rig.to_toml())
    back = load_params(path)
    assert back.rig == preset.rig and back.plant.mass == 1500.0
    path.write_text("mass = 1500.0\n")  # a bare plant table, as before
    assert load_params(path).plant.mass == 1500.0 and load_params(path).rig.is_ideal
    path.write_text("[plant]\n[rigg]\n")
    with pytest.raises(InputError, match="rigg"):
        load_params(path)
    with pytest.raises(InputError, match="preset name"):
        load_params("no-such-preset")
    sim = Simulator("pid", dt=1e-4, rig=RigParams(sample_rate=1000.0))
    with pytest.raises(InputError, match="structure"):
        sim.run(PlantParams(), PIDGains(), load_scenario("low-speed"),
                rig=RigParams(sample_rate=500.0))
    with pytest.raises(InputError, match="whole number of integration steps"):
        Simulator("pid", dt=3e-4, rig=RigParams(sample_rate=2000.0))
    with pytest.raises(InputError, match="fixed-step"):
        Simulator("pid", dt=1e-4, method="cvodes", rig=RigParams(sample_rate=1000.0))


_FIELDS = {
    "valve_order": st.one_of(st.integers(-2, 4), st.floats(allow_nan=True)),
    "valve_bandwidth": st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.text()),
    "noise_pressure": st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.booleans()),
    "sample_rate": st.floats(allow_nan=True, allow_infinity=True),
    "velocity": st.one_of(st.text(max_size=6), st.sampled_from(["eso", "measured"]),
                          st.integers()),
}


@settings(max_examples=60, deadline=None)
@given(st.fixed_dictionaries({}, optional=_FIELDS))
def test_rig_table_is_valid_or_a_one_line_error(data):
    try:
        rig = RigParams.from_dict(data)
    except InputError as exc:
        text = str(exc)
        assert text.startswith("rig.") and "\n" not in text
        assert any(text.startswith(f"rig.{k}:") for k in data)
    else:
        assert rig.velocity in ("eso", "measured") and 0 <= rig.valve_order <= 2


def test_cli_rig_preset_is_worse_than_ideal(capsys):
    args = ["simulate", "--controller", "rbfsmeso-corrected", "--scenario", "high-speed",
            "--duration", "2", "--json"]
    assert main([*args, "--params", "rig"]) == 0
    rig = json.loads(capsys.readouterr().out)
    assert main(args) == 0
    ideal = json.loads(capsys.readouterr().out)
    assert rig["rig"]["sample_rate"] == 2000.0 and rig["params"] == "rig"
    assert ideal["rig"] == RigParams().to_dict()
    assert rig["max_abs_error_m"] > 10 * ideal["max_abs_error_m"]
    assert rig["rms_du_dt"] > ideal["rms_du_dt"]
    assert main(["simulate", "--params", "rigg"]) == 2
    assert "params: got 'rigg'" in capsys.readouterr().err


def test_rig_benchmark_short_mode(tmp_path):
    """The rig table of docs/results.md comes from benchmarks/bench_rig.py; its short mode runs
    (PID)."""
    script = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_rig.py"
    proc = subprocess.run([sys.executable, str(script), "--short", "--out", str(tmp_path)],
                          check=True, timeout=300, capture_output=True, text=True)
    data = json.loads((tmp_path / "rig_benchmark.json").read_text())
    assert data["mode"] == "short" and len(data["runs"]) == 8
    rig = [r for r in data["runs"] if r["case"] == "rig"]
    assert all(r["status"] == "ok" and r["rig"]["sample_rate"] == 2000.0 for r in rig)
    assert "| pid | high-speed |" in proc.stdout and "ZOH 2 kHz" in proc.stdout
