"""ehopt identify (issue 15): log loading and checks, the estimator, covariance, outputs, CLI.

The default tests fit short synthetic logs made by the model itself with a small set of fields
(fast compile, a few seconds each); the rig-sized fit of the study and the benchmark are marked
slow.
"""

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ehopt import PlantParams
from ehopt.cli import main
from ehopt.errors import InputError
from ehopt.identify import identify, load_log, log_from_arrays
from ehopt.identify.logs import MIN_DURATION, MIN_SAMPLES
from ehopt.rig import RigParams, load_params
from ehopt.rig.files import ParamSet

ROOT = Path(__file__).resolve().parents[1]
FIELDS = "spool_gain,leakage,bulk_modulus,mass,viscous_damping"
"""One set of fields for every fit here: one compiled library for the module."""
TRUTH = PlantParams().replace(spool_gain=1.1e-4, leakage=3.2e-11, bulk_modulus=1.25e9,
                              mass=2150.0)
NOISE = {"y": 1e-6, "p1": 5e4, "p2": 5e4}


def _write_csv(path, cols: dict):
    names = list(cols)
    data = np.column_stack([cols[n] for n in names])
    np.savetxt(path, data, delimiter=",", header=",".join(names), comments="", fmt="%.12g")
    return path


def _columns(n=400, rate=1000.0, seed=0):
    """A plausible log (not from the model): for the loader tests."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / rate
    return {"t": t, "u": 0.5 * np.sin(2 * np.pi * 3 * t), "y": 0.01 * np.sin(2 * np.pi * t),
            "p1": 14e6 + 1e6 * rng.standard_normal(n), "p2": 14e6 + 1e6 * rng.standard_normal(n)}


@pytest.fixture(scope="module")
def synthetic():
    """Two logs of the truth plant (ideal valve) under multisine commands, with noise."""
    from ehopt.identify.excitation import _multisine, _simulator

    params = ParamSet(TRUTH, RigParams())
    sim = _simulator(params, 1000.0)
    logs = []
    for seed, duration in ((1, 1.5), (2, 1.0)):
        n = int(duration * 1000) + 1
        shape, _ = _multisine(n, 1000.0, duration, 200.0, seed)
        u = 3.0 * shape
        X = sim(u)
        rng = np.random.default_rng(seed)
        cols = {"t": np.arange(n) / 1000.0, "u": u,
                "y": X[0] + NOISE["y"] * rng.standard_normal(n),
                "p1": X[2] + NOISE["p1"] * rng.standard_normal(n),
                "p2": X[3] + NOISE["p2"] * rng.standard_normal(n)}
        logs.append(cols)
    return logs


# -- the loader ------------------------------------------------------------------------------------
@settings(max_examples=25, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(more=st.integers(0, 400), rate=st.sampled_from([500.0, 1000.0, 2000.0]),
       extra=st.sets(st.sampled_from(["p1", "p2", "v", "F_load"])), seed=st.integers(0, 99))
def test_valid_logs_round_trip_through_csv(tmp_path_factory, more, rate, extra, seed):
    n = max(MIN_SAMPLES, math.ceil(MIN_DURATION * rate) + 1) + more
    cols = _columns(n, rate, seed)
    keep = {k: cols[k] for k in ("t", "u", "y")}
    for k in extra:
        keep[k] = cols.get(k, 0.01 * np.ones(n) if k == "v" else 1e3 * np.ones(n))
    path = _write_csv(tmp_path_factory.mktemp("log") / "log.csv", keep)
    log = load_log(path)
    assert log.n == n and log.u.shape == (n - 1, 1)
    np.testing.assert_allclose(log.t, keep["t"], rtol=1e-11)
    np.testing.assert_allclose(log.u[:, 0], keep["u"][:-1], rtol=1e-11, atol=1e-15)
    assert set(log.channels) == {"y"} | (extra & {"p1", "p2", "v"})
    if "F_load" in extra:
        np.testing.assert_allclose(log.force, keep["F_load"])


@settings(max_examples=40, deadline=None)
@given(n=st.integers(MIN_SAMPLES + 1, 500), data=st.data())
def test_bad_logs_name_the_row_or_column(n, data):
    cols = _columns(n)
    kind = data.draw(st.sampled_from(["nan", "inf", "time", "gap", "missing", "short", "mm",
                                      "mpa", "mv", "ms"]))
    row = data.draw(st.integers(1, n - 2))
    column = data.draw(st.sampled_from(["u", "y", "p1", "p2"]))
    if kind in ("nan", "inf"):
        cols[column] = cols[column].copy()
        cols[column][row] = np.nan if kind == "nan" else np.inf
        expect = f"row {row + 1}, column {column}"
    elif kind == "time":
        cols["t"] = cols["t"].copy()
        cols["t"][row + 1] = cols["t"][row]
        expect = f"row {row + 2}, column t"
    elif kind == "gap":
        cols["t"] = cols["t"].copy()
        cols["t"][row + 1:] += 0.01
        expect = f"row {row + 2}, column t"
    elif kind == "missing":
        column = data.draw(st.sampled_from(["t", "u", "y"]))
        del cols[column]
        expect = f"column {column}"
    elif kind == "short":
        cols = {k: v[:MIN_SAMPLES - 1] for k, v in cols.items()}
        expect = "rows"
    elif kind == "mm":
        cols["y"] = cols["y"] * 1e3
        expect = "column y"
    elif kind == "mpa":
        cols["p1"] = cols["p1"] * 1e-6
        expect = "column p1"
    elif kind == "mv":
        cols["u"] = cols["u"] * 1e3 + 20.0
        expect = "column u"
    else:  # t in ms: 1 Hz
        cols["t"] = cols["t"] * 1e3
        expect = "column t"
    with pytest.raises(InputError) as err:
        log_from_arrays(cols, name="L")
    assert expect in str(err.value) and "\n" not in str(err.value)


def test_sample_rate_too_low_for_the_valve():
    cols = _columns(400, 300.0)
    log_from_arrays(cols, name="L")  # fine for the oil column (53 Hz x 5)
    with pytest.raises(InputError, match="valve bandwidth 100 Hz"):
        log_from_arrays(cols, name="L", valve_bandwidth=100.0)


def test_simulate_output_is_read_as_a_log(tmp_path):
    """What `ehopt simulate --out` writes on the rig: measured columns, times moved back one
    controller period, two commands per row, the load with its sign; CSV and NPZ the same."""
    out = tmp_path / "run"
    assert main(["simulate", "--params", "rig", "--scenario", "high-speed", "--duration", "0.4",
                 "--out", str(out)]) == 0
    csv_log = load_log(out / "pid-high-speed.csv", valve_bandwidth=100.0)
    npz_log = load_log(out / "pid-high-speed.npz", valve_bandwidth=100.0)
    from ehopt.results import SimulationResult

    res = SimulationResult.load_npz(out / "pid-high-speed.npz")
    np.testing.assert_allclose(csv_log.t, res.t[1:] - 5e-4, atol=1e-12)
    np.testing.assert_allclose(csv_log.channels["y"], res["y_measured"][1:], rtol=1e-9)
    assert "v" not in csv_log.channels  # the true velocity is not a measurement
    assert csv_log.u.shape == (csv_log.n - 1, 2)
    np.testing.assert_allclose(csv_log.u[:, 0], res["u"][1:-1], rtol=1e-9, atol=1e-13)
    for a, b in ((csv_log.t, npz_log.t), (csv_log.u, npz_log.u),
                 (csv_log.channels["p1"], npz_log.channels["p1"])):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12)
    (out / "pid-high-speed.json").unlink()
    with pytest.raises(InputError, match="sample_rate"):
        load_log(out / "pid-high-speed.csv")


def test_bad_input_exits_2_before_any_work(tmp_path, capsys, synthetic):
    log = _write_csv(tmp_path / "log.csv", synthetic[0])
    cases = [
        ([str(tmp_path / "nothere.csv")], "LOG"),
        ([str(log), "--fit", "mass,nonsense"], "--fit"),
        ([str(log), "--fit", "valve_bandwidth"], "--fit"),
        ([str(log), "--out", str(log)], "--out"),
        ([str(log), "--segment", "1"], "--segment"),
        ([], "LOG"),
        (["--design-input", "--out", str(tmp_path / "d")], "--duration"),
        (["--design-input", "--duration", "-1", "--out", str(tmp_path / "d")], "--duration"),
        (["--design-input", "--duration", "2", "--signal", "chirp", "--out",
          str(tmp_path / "d")], "--signal"),
    ]
    bad = tmp_path / "bad.csv"
    cols = dict(synthetic[0])
    del cols["y"]
    _write_csv(bad, cols)
    cases.append(([str(bad)], "column y"))
    for args, needle in cases:
        assert main(["identify", *args]) == 2, args
        err = capsys.readouterr().err.strip()
        assert needle in err and len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert not (tmp_path / "d").exists()


# -- the estimator --------------------------------------------------------------------------------
def _logs(synthetic, k=(0,)):
    return [log_from_arrays(synthetic[i], name=f"log{i}") for i in k]


def test_derivatives_are_the_finite_differences(synthetic):
    from ehopt.identify.model import ModelSpec
    from ehopt.identify.problem import Problem

    spec = ModelSpec(tuple(FIELDS.split(",")), 0, parts=1, steps=2)
    pb = Problem(spec, _logs(synthetic, (1,)), segment=50)
    pb.set_data(spec.base_vector(PlantParams(), RigParams()), NOISE)
    rng = np.random.default_rng(0)
    states = pb.initial_states()
    w = pb.pack(0.05 * rng.standard_normal(pb.nth), states)
    g = pb.gradient(w)
    G = pb.jacobian_g(w).toarray()
    for j in [0, 1, 2, 3, pb.nth + 1, pb.nth + 2, pb.nth + 7, pb.n_w - 3]:
        h = 1e-6
        e = np.zeros(pb.n_w)
        e[j] = h
        fd = (pb.objective(w + e) - pb.objective(w - e)) / (2 * h)
        assert fd == pytest.approx(g[j], rel=1e-5, abs=1e-6 * np.abs(g).max())
        fdg = (pb.constraints(w + e) - pb.constraints(w - e)) / (2 * h)
        np.testing.assert_allclose(G[:, j], fdg, rtol=1e-5, atol=1e-7)
    # Gauss-Newton matrix = J'J with J the residuals' Jacobian (checked on the theta block)
    r0 = np.concatenate([E.ravel() for _, E, _ in pb.values(w)])
    J = []
    for j in range(pb.nth):
        e = np.zeros(pb.n_w)
        e[j] = 1e-6
        rp = np.concatenate([E.ravel() for _, E, _ in pb.values(w + e)])
        rm = np.concatenate([E.ravel() for _, E, _ in pb.values(w - e)])
        J.append((rp - rm) / 2e-6)
    J = np.array(J).T
    H = pb.gauss_newton(w).toarray()[:pb.nth, :pb.nth]
    np.testing.assert_allclose(H, J.T @ J, rtol=1e-4)
    assert r0.shape[0] == J.shape[0]


def test_fit_recovers_the_truth_within_three_sigma(synthetic):
    start = ParamSet(PlantParams(), RigParams())
    res = identify(_logs(synthetic, (0, 1)), start, FIELDS)
    assert res.success
    # the start (10 % off) is far in std, and the cost there agrees with the covariance
    assert res.covariance.start_check["trusted"], res.covariance.start_check
    for name, e in res.estimates.items():
        truth = getattr(TRUTH, name)
        assert abs(e["value"] - truth) <= 3 * e["std"], (name, e, truth)
        if name != "viscous_damping":
            assert e["std"] < 0.05 * truth
    for c, level in NOISE.items():  # noise levels from the residuals
        assert res.noise[c] == pytest.approx(level, rel=0.1)
    corr = res.correlations()
    np.testing.assert_allclose(np.diag(corr), 1.0)
    assert np.all(np.abs(corr) <= 1 + 1e-9)
    # the spread file holds 3 sigma relative spreads of the fitted fields
    spreads = {s.parameter: s.relative for s in res.spread_set().spreads}
    for name, e in res.estimates.items():
        assert spreads[name] == pytest.approx(min(3 * e["std"] / e["value"], 0.95))
    pred = res.predict(_logs(synthetic, (1,))[0], continuity="all")
    assert pred.ratio["y"] < 1.5 and pred.ratio["p1"] < 1.2


def test_unidentifiable_parameter_is_named(synthetic):
    """Viscous damping (95 N s/m) against 0.05 MPa pressure noise in 1.5 s: not identifiable."""
    res = identify(_logs(synthetic), ParamSet(PlantParams(), RigParams()), FIELDS)
    assert res.covariance.weak == ["viscous_damping"]
    text = " ".join(res.warnings)
    assert "viscous_damping is not identifiable" in text and "high velocities" in text


def test_cli_writes_a_result_set_the_other_commands_accept(tmp_path, synthetic):
    from ehopt.robust.spreads import SpreadSet

    log = _write_csv(tmp_path / "log.csv", synthetic[1])  # the shorter one
    out = tmp_path / "id"
    assert main(["identify", str(log), "--fit", FIELDS, "--out", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir() if not p.name.startswith(".")) == sorted(
        ["params.toml", "spread.toml", "identify.json", "identify.png"])
    data = json.loads((out / "identify.json").read_text())
    assert set(data["estimates"]) == set(FIELDS.split(","))
    for e in data["estimates"].values():
        assert set(e) >= {"value", "std", "unit"} and e["std"] > 0
    assert data["correlations"]["fields"] == FIELDS.split(",")
    assert set(data["residual_rms"][0]) >= {"y", "p1", "p2"}
    assert data["solver"]["iterations"] > 0 and data["wall_s"] > 0
    params = load_params(out / "params.toml")
    assert params.plant.spool_gain == pytest.approx(data["estimates"]["spool_gain"]["value"])
    spreads = SpreadSet.from_toml(out / "spread.toml")
    spreads.check(params.plant, params.rig)
    assert set(spreads.parameters) == set(FIELDS.split(","))


@pytest.mark.slow
def test_spread_file_runs_in_montecarlo(tmp_path, synthetic):
    log = _write_csv(tmp_path / "log.csv", synthetic[0])
    out = tmp_path / "id"
    assert main(["identify", str(log), "--fit", FIELDS, "--out", str(out)]) == 0
    mc = tmp_path / "mc"
    assert main(["montecarlo", "--controller", "pid", "--params", str(out / "params.toml"),
                 "--spread-file", str(out / "spread.toml"), "--n", "2", "--duration", "0.2",
                 "--workers", "1", "--out", str(mc)]) == 0
    assert (mc / "montecarlo.json").exists()


def test_design_input_stays_within_the_limits(tmp_path):
    out = tmp_path / "exc"
    for signal in ("multisine", "prbs"):
        assert main(["identify", "--design-input", "--duration", "2", "--signal", signal,
                     "--out", str(out)]) == 0
        data = json.loads((out / "excitation.json").read_text())
        c = data["check"]
        assert data["ok"] and c["max_abs_y"] <= c["stroke_limit"]
        assert c["p_low"] <= c["min_p"] and c["max_p"] <= c["p_high"]
        t, u = np.loadtxt(out / "excitation.csv", delimiter=",", skiprows=1, unpack=True)
        assert len(t) == 2001 and np.max(np.abs(u)) <= 10.0 + 1e-9
        assert abs(np.mean(u)) < 0.05 * np.max(np.abs(u))


def test_identify_does_not_import_heavy_modules_at_start_up():
    code = ("import sys, ehopt.identify, ehopt.identify.cli; "
            "print(any(m in sys.modules for m in ('matplotlib', 'scipy.stats', 'cvxpy')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "False"


@pytest.mark.slow
def test_identify_rig_study_short(tmp_path):
    subprocess.run([sys.executable, str(ROOT / "studies" / "identify_rig.py"), str(tmp_path),
                    "--short"], check=True, capture_output=True, text=True)
    data = json.loads((tmp_path / "identify_rig.json").read_text())
    assert data["fit"]["status"].startswith("Solve")
    assert data["chain"]["montecarlo"]["counts"]["failed"] == 0
    assert math.isfinite(data["chain"]["true_plant_max_abs_error_m"])
    # the chain's tune is robust: over the identified spread, with its rounds recorded
    first = data["chain"]["tune_attempts"][0]["bound_m"]
    tuning = json.loads((tmp_path / f"tuned-{first:g}" / "tuning.json").read_text())
    assert tuning["robust"]["rounds"], tuning.get("robust")


@pytest.mark.slow
def test_identify_benchmark_short(tmp_path):
    subprocess.run([sys.executable, str(ROOT / "benchmarks" / "bench_identify.py"), "--out",
                    str(tmp_path), "--short"], check=True, capture_output=True, text=True)
    data = json.loads((tmp_path / "bench_identify.json").read_text())
    assert set(data["targets"]) == {"two_percent", "seven_within_3_sigma", "under_60_s",
                                    "validation_within_2x_noise"}
    assert (tmp_path / "bench_identify.md").exists()
