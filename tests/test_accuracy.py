"""Tests that would catch a wrong answer (issue 10, point 9).

* The plant against an independent model over the full 20 s of both scenarios (soft start, load
  step from 5 s, sinusoidal load from 15 s): the PID closed loop simulated by ehopt (compiled RK4,
  dt = 1e-5) against LSODA at rtol 1e-12 on the benchmark's plain-numpy model
  (``benchmarks/bench_simulation.py: numpy_pid_rhs``), with tolerances about 3x the measured
  agreement (6.4e-8 um low speed, 1.7e-6 um high speed). Doubling the viscous damping moves y by
  0.018 / 0.17 um, +50 % bulk modulus by 1 / 6 um, +1 % damping by 2e-4 / 2e-3 um: all fail.
* The corrected RBFSMESO law: along its whole 20-s trajectory of both scenarios, the plant rows
  of ehopt's closed-loop right-hand side against the plant equations written again here in
  vectorised numpy (and the recorded reference and load against their formulas).
* The speed table's (docs/results.md) accuracy column and its model-agreement sentence,
  recomputed, so a stale figure fails (the accuracy figures only; timings vary and are never
  checked).
"""

import importlib.util
import math
import re
from pathlib import Path

import numpy as np
import pytest

from ehopt import PlantParams, Simulator, load_scenario

# the benchmark module imports python-control: looked up, not imported (~3 s at collection,
# paid by every pytest-xdist worker whether it runs this file or not; scipy.integrate likewise
# where it is used)
pytestmark = pytest.mark.skipif(importlib.util.find_spec("control") is None,
                                reason="needs python-control")

ROOT = Path(__file__).resolve().parents[1]
UM = 1e6
# measured 6.4e-8 and 1.73e-6 um (python /tmp-free: this file's _pid_run against _reference)
PID_TOLERANCE_UM = {"low-speed": 2e-7, "high-speed": 5e-6}
# measured <= 4e-13 (different operation order in p1', p2' of ~1e10 Pa/s)
RHS_REL_TOLERANCE = 1e-11


def _bench():
    spec = importlib.util.spec_from_file_location(
        "bench_simulation", ROOT / "benchmarks" / "bench_simulation.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def bench():
    return _bench()


@pytest.fixture(scope="module")
def reference(bench):
    """LSODA at rtol 1e-12 on the independent numpy model, PID, both scenarios, 20 s at 1 kHz
    (exactly as the benchmark builds its reference)."""
    from scipy.integrate import solve_ivp

    plant, gains = PlantParams(), bench.PID_GAINS
    out = {}
    sim = Simulator("pid", dt=1e-4)
    for name in ("low-speed", "high-speed"):
        sc = load_scenario(name)
        t = np.linspace(0.0, sc.duration, round(sc.duration / 1e-3) + 1)
        x0 = sim.loop.initial_state(plant, gains, sc)
        sol = solve_ivp(bench.numpy_pid_rhs(plant, gains, sc), (0.0, t[-1]), x0, method="LSODA",
                        t_eval=t, rtol=bench.REFERENCE_RTOL,
                        atol=bench.PID_ATOL * bench.REFERENCE_ATOL_FACTOR)
        assert sol.status == 0
        out[name] = (t, sol.y[0])
    return out


@pytest.fixture(scope="module")
def pid_runs(bench):
    """ehopt's PID runs of the benchmark (high speed) and at dt = 1e-5 (both scenarios)."""
    plant, gains = PlantParams(), bench.PID_GAINS
    runs = {}
    for dt in (1e-3, 1e-4, 1e-5):
        sim = Simulator("pid", dt=dt)
        for name in ("low-speed", "high-speed") if dt == 1e-5 else ("high-speed",):
            res = sim.run(plant, gains, load_scenario(name))
            assert res.ok and res.t[-1] == pytest.approx(20.0)
            runs[(name, dt)] = res
    return runs


@pytest.mark.parametrize("scenario", ["low-speed", "high-speed"])
def test_pid_plant_matches_the_independent_model_over_20_s(reference, pid_runs, scenario):
    t, y_ref = reference[scenario]
    res = pid_runs[(scenario, 1e-5)]
    assert np.array_equal(res.t.shape, t.shape) and np.max(np.abs(res.t - t)) < 1e-9
    dy = np.abs(res["y"] - y_ref) * UM
    assert dy.max() <= PID_TOLERANCE_UM[scenario], dy.max()
    # the loads are inside the compared window, and they move the actuator
    assert t[-1] >= 20.0 - 1e-9 and np.ptp(res["load"][t > 15]) > 0


def _numpy_plant_dot(plant: PlantParams, y, v, p1, p2, u, force):
    """The two-chamber plant, eq. (1)-(6), vectorised, written from the equations."""
    A, m, B = plant.area, plant.mass, plant.viscous_damping
    beta, Ct = plant.bulk_modulus, plant.leakage
    ku = (math.sqrt(2.0) * plant.discharge_coefficient * plant.area_gradient
          / math.sqrt(plant.density) * plant.spool_gain)
    ps, pr, d2 = plant.supply_pressure, plant.return_pressure, plant.orifice_transition**2

    def sr(dp):
        return dp / (dp * dp + d2) ** 0.25

    forward = u >= 0
    lam1 = np.where(forward, sr(ps - p1), sr(p1 - pr))
    lam2 = np.where(forward, sr(p2 - pr), sr(ps - p2))
    pl = p1 - p2
    return np.vstack([
        v,
        (A * pl - B * v - plant.friction_amplitude * np.tanh(v / plant.friction_velocity)
         + force) / m,
        beta / (plant.volume_1 + A * y) * (-A * v - Ct * pl + ku * u * lam1),
        beta / (plant.volume_2 - A * y) * (A * v + Ct * pl - ku * u * lam2),
    ])


@pytest.mark.parametrize("scenario", ["low-speed", "high-speed"])
def test_corrected_law_plant_rows_match_the_independent_model_over_20_s(scenario):
    plant, sc = PlantParams(), load_scenario(scenario)
    sim = Simulator("rbfsmeso-corrected", dt=1e-4)
    gains = sim.loop.controller.default_gains()
    res = sim.run(plant, gains, sc)
    assert res.ok and res.t[-1] == pytest.approx(20.0)
    t = res.t
    # reference and load from the scenario's formulas (eq. 41-44), not from ehopt's expressions
    soft = 1 - np.exp(-sc.softstart_rate * t**3)
    x1d = sc.amplitude * np.sin(2 * np.pi * sc.frequency * t) * soft
    tau = t - sc.load_step_start
    f_d = np.where(tau >= 0, sc.load_step * (1 - np.exp(-sc.load_step_rate * np.maximum(tau, 0)
                                                        ** 3)), 0.0)
    f_d = f_d + np.where(t >= sc.load_sine_start,
                         sc.load_sine * np.sin(2 * np.pi * sc.load_sine_frequency * t), 0.0)
    assert np.max(np.abs(res["x1d"] - x1d)) <= 1e-12 * sc.amplitude
    assert np.max(np.abs(res["load"] - f_d)) <= 1e-9 * max(abs(sc.load_step), 1.0)
    X = res.states.T
    ehopt_dot = np.asarray(sim.loop.rhs.map(X.shape[1])(X, t[None, :], sim.loop.pack(plant, gains,
                                                                                        sc)))
    u = res["u"]
    assert np.all(np.abs(u) <= plant.input_limit)
    ours = _numpy_plant_dot(plant, *X[:4], u, sc.load_sign * f_d)
    scale = np.max(np.abs(ours), axis=1)
    rel = np.max(np.abs(ehopt_dot[:4] - ours), axis=1) / scale
    assert np.all(rel <= RHS_REL_TOLERANCE), dict(zip(("y", "v", "p1", "p2"), rel))
    # the comparison covers both loads with the actuator moving and the valve reversing
    assert np.ptp(f_d[t > 15]) > 0 and (u > 0).any() and (u < 0).any()


def _readme() -> str:
    """The speed table and the model-agreement sentence live in docs/results.md."""
    return (ROOT / "docs" / "results.md").read_text()


def _same_at_printed_precision(printed: str, value: float) -> bool:
    """True if ``value`` rounds to ``printed`` at the digits printed (0.011, 1.2e-4, 0.4434)."""
    mantissa = printed.lower().split("e")[0].replace("-", "").lstrip("0.")
    digits = max(1, len(mantissa.replace(".", "")))
    return float(f"{value:.{digits}g}") == pytest.approx(float(printed), rel=1e-12)


def test_readme_speed_table_accuracy_is_current(reference, pid_runs, bench):
    """The 'max abs dy [um]' column of the speed table (docs/results.md) and the model agreement."""
    text = _readme()
    t, y_ref = reference["high-speed"]
    rows = dict(re.findall(r"\| ehopt RK4, compiled \| dt = (1e-\d) \|[^|]*\| ([0-9.e-]+) \|",
                           text))
    assert set(rows) == {"1e-3", "1e-4", "1e-5"}, rows
    for label, printed in rows.items():
        got = np.max(np.abs(pid_runs[("high-speed", float(label))]["y"] - y_ref)) * UM
        assert _same_at_printed_precision(printed, got), (label, printed, got)
    agree = re.search(r"agrees with ehopt's CasADi model to\s+([0-9.e-]+) um", text)
    got = np.max(np.abs(pid_runs[("high-speed", 1e-5)]["y"] - y_ref)) * UM
    assert agree and _same_at_printed_precision(agree.group(1), got), (agree, got)
    # the numpy right-hand side under LSODA at rtol 1e-8 (the row the 30x ratio compares with)
    printed = re.search(r"\| scipy solve_ivp LSODA, numpy right-hand side \| rtol = 1e-8 \|"
                        r"[^|]*\| ([0-9.e-]+) \|", text).group(1)
    from scipy.integrate import solve_ivp

    sim = Simulator("pid", dt=1e-4)
    sc, plant = load_scenario("high-speed"), PlantParams()
    sol = solve_ivp(bench.numpy_pid_rhs(plant, bench.PID_GAINS, sc), (0.0, t[-1]),
                    sim.loop.initial_state(plant, bench.PID_GAINS, sc), method="LSODA",
                    t_eval=t, rtol=bench.RTOL, atol=bench.PID_ATOL)
    got = np.max(np.abs(sol.y[0] - y_ref)) * UM
    # LSODA's error at rtol 1e-8 depends on the machine's floating-point libraries (same numpy,
    # scipy and casadi: 2.6e-3 um on 2026-12-16's host, 2.0e-3 on 2026-12-21's), unlike the
    # compiled RK4 rows above; what the table claims from it is its size and the ratio to RK4.
    assert 0.5 <= got / float(printed) <= 2.0, (printed, got)
    rk4 = np.max(np.abs(pid_runs[("high-speed", 1e-4)]["y"] - y_ref)) * UM
    assert got / rk4 >= 10.0, (got, rk4)
