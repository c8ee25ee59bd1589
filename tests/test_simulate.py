"""The compiled simulator: convergence orders, output grid, failures, backends, files."""

import io

import numpy as np
import pytest

from ehopt import InputError, PlantParams, SimulationResult, Simulator, load_scenario
from ehopt.controllers import PIDGains, RBFSMESOGains
from ehopt.progress import Progress


@pytest.fixture(scope="module")
def reference_run(plant, scenarios):
    return Simulator("pid", dt=1e-5).run(plant, PIDGains(), scenarios["high-speed"], duration=2.0)


@pytest.mark.parametrize("method,order,dts", [("rk4", 4, (5e-4, 2.5e-4)),
                                             ("heun", 2, (2e-5, 1e-5)),
                                             ("euler", 1, (2e-5, 1e-5))])
def test_convergence_order(method, order, dts, plant, scenarios, reference_run):
    errors = []
    for dt in dts:
        res = Simulator("pid", dt=dt, method=method).run(plant, PIDGains(), scenarios["high-speed"],
                                                         duration=2.0)
        errors.append(np.max(np.abs(res["y"] - reference_run["y"])))
    observed = np.log2(errors[0] / errors[1])
    assert observed == pytest.approx(order, abs=0.35)


def test_cvodes_agrees_with_rk4(plant, scenarios, reference_run):
    res = Simulator("pid", dt=1e-3, method="cvodes").run(plant, PIDGains(), scenarios["high-speed"],
                                                         duration=2.0)
    assert res.ok and res.info["steps"] > 0
    assert np.max(np.abs(res["y"] - reference_run["y"])) < 1e-7


def test_output_grid_does_not_depend_on_step(plant, scenarios):
    a = Simulator("pid", dt=1e-4).run(plant, PIDGains(), scenarios["low-speed"], duration=1.234)
    b = Simulator("pid", dt=2.5e-5).run(plant, PIDGains(), scenarios["low-speed"], duration=1.234)
    np.testing.assert_allclose(a.t, b.t)
    assert a.t[0] == 0 and a.t[-1] == pytest.approx(1.234) and len(a.t) == 1235
    assert a.info["steps"] == 12340 and b.info["steps"] == 49360


def test_limit_cycling_plant_stops_with_the_time(scenarios):
    """Too little leakage damping for kp = 1500: the oil column oscillates until a pressure leaves
    [p_r, p_s]; the run stops there and says when."""
    bad = PlantParams(leakage=2e-12, area_gradient=0.05, supply_pressure=21e6)
    res = Simulator("pid", dt=1e-4).run(bad, PIDGains(), scenarios["low-speed"])
    assert res.status == "failed"
    assert "pressure" in res.message and "at t = " in res.message
    t_fail = float(res.message.rsplit("at t = ", 1)[1].split()[0])
    assert res.t[-1] < t_fail <= res.t[-1] + 1e-3 + 1e-12
    assert res.states.shape[0] == res.t.shape[0] == res.outputs.shape[0]


def test_non_finite_state_stops_the_run(plant, scenarios):
    sim = Simulator("pid", dt=1e-4)
    x0 = sim.loop.initial_state(plant, PIDGains(), scenarios["low-speed"])
    x0[1] = np.nan
    res = sim.run(plant, PIDGains(), scenarios["low-speed"], x0=x0)
    assert res.status == "failed" and "not finite" in res.message and "t = 0.001" in res.message


def test_vm_backend_matches_native(plant, scenarios):
    a = Simulator("pid", dt=1e-4, backend="native").run(plant, PIDGains(), scenarios["low-speed"],
                                                        duration=0.5)
    b = Simulator("pid", dt=1e-4, backend="vm").run(plant, PIDGains(), scenarios["low-speed"],
                                                    duration=0.5)
    assert a.info["backend"] == "native" and b.info["backend"] == "vm"
    np.testing.assert_allclose(a.states, b.states, rtol=1e-12, atol=1e-12)


def test_the_one_lane_kernel_computes_what_the_casadi_chunk_computes(plant, scenarios):
    """A single run through the C kernel (a batch of one) and through CasADi's compiled chunk:
    the same statements, times and signals, no fused multiply-adds (measured: equal to the bit
    on x86-64; 1e-13 leaves room for a compiler that contracts CasADi's own code)."""
    runs = [Simulator("pid", dt=1e-4, backend=b).run(plant, PIDGains(), scenarios["high-speed"],
                                                     duration=2.5) for b in ("native", "casadi")]
    assert [r.info["backend"] for r in runs] == ["native", "casadi"]
    assert runs[0].states.shape == runs[1].states.shape == (2501, 5)
    np.testing.assert_allclose(runs[0].states, runs[1].states, rtol=1e-13, atol=0)
    np.testing.assert_allclose(runs[0].outputs, runs[1].outputs, rtol=1e-13, atol=1e-300)


def test_result_files_round_trip(tmp_path, plant, scenarios):
    res = Simulator("pid", dt=1e-4).run(plant, PIDGains(), scenarios["low-speed"], duration=0.3)
    npz = res.save_npz(tmp_path / "r.npz")
    back = SimulationResult.load_npz(npz)
    np.testing.assert_array_equal(back.states, res.states)
    assert back.metrics == res.metrics and back.info == res.info
    assert back.state_names == res.state_names
    csv = res.save_csv(tmp_path / "r.csv")
    header = csv.read_text().splitlines()[0].split(",")
    assert header[:3] == ["t", "y", "v"] and "error" in header
    data = np.loadtxt(csv, delimiter=",", skiprows=1)
    np.testing.assert_allclose(data[:, 1], res["y"], rtol=1e-9, atol=1e-15)
    assert not list(tmp_path.glob(".*tmp"))  # no temporary files left behind


def test_metrics(plant, scenarios):
    res = Simulator("pid", dt=1e-4).run(plant, PIDGains(), scenarios["low-speed"], duration=2.0)
    e = res["error"]
    assert res.metrics["max_abs_error_m"] == pytest.approx(np.max(np.abs(e)))
    assert res.metrics["rms_error_m"] == pytest.approx(np.sqrt(np.mean(e**2)))
    assert res.metrics["max_abs_u"] == pytest.approx(np.max(np.abs(res["u"])))
    with pytest.raises(KeyError, match="not a signal"):
        res["nonsense"]


def test_bad_arguments(plant, scenarios):
    with pytest.raises(InputError, match="dt: got 0"):
        Simulator("pid", dt=0)
    with pytest.raises(InputError, match="method"):
        Simulator("pid", method="rk45")
    sim = Simulator("pid", dt=1e-4)
    with pytest.raises(InputError, match="duration"):
        sim.run(plant, PIDGains(), scenarios["low-speed"], duration=-1)
    with pytest.raises(InputError, match="PIDGains"):
        sim.run(plant, RBFSMESOGains(), scenarios["low-speed"])


def test_compile_cache_is_reused(plant):
    import os

    from ehopt.jit import cache_dir

    # the session's own cache, never the user's (tests/conftest.py copies complete libraries)
    assert os.path.basename(cache_dir()).startswith("ehopt-test-cache-")
    a = Simulator("pid", dt=1e-4)
    b = Simulator("pid", dt=1e-4)
    assert b.compile_s == 0.0 and b.backend == "native" and "cached" in b.backend_detail
    assert a.backend == "native"


def test_progress_bar_only_on_terminals_and_long_runs():
    class Tty(io.StringIO):
        def isatty(self):
            return True

    out = Tty()
    bar = Progress(10, "x", stream=out, min_seconds=0.0)
    for k in range(1, 11):
        bar.update(k)
    bar.close()
    assert "100.0%" in out.getvalue()
    quiet = io.StringIO()
    bar = Progress(10, "x", stream=quiet, min_seconds=0.0)
    bar.update(5)
    assert quiet.getvalue() == ""
    fast = Tty()
    bar = Progress(10, "x", stream=fast, min_seconds=100.0)
    bar.update(5)
    assert fast.getvalue() == ""


def test_load_scenario_round_trip(tmp_path):
    sc = load_scenario("high-speed")
    sc.to_toml(tmp_path / "s.toml")
    assert load_scenario(tmp_path / "s.toml").replace(name="high-speed") == sc
