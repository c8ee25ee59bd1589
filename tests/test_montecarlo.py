"""Monte Carlo over uncertain plants: batched figures equal single runs, seeds do not depend on
workers or batching (local processes and a real Dask LocalCluster), worst cases re-run, failures
are listed, bad input is one line (exit 2) before any work."""

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ehopt import PlantParams, Simulator, load_scenario
from ehopt.cli import main
from ehopt.controllers import PIDGains
from ehopt.errors import InputError
from ehopt.robust import BatchSimulator, SpreadSet
from ehopt.robust.montecarlo import MonteCarloSpec, run_montecarlo
from ehopt.robust.spreads import Spread

HIGH = load_scenario("high-speed")


SPREAD = SpreadSet.uniform(0.2)


def _spec(n=12, batch=8, duration=0.5, spread=SPREAD, seed=5):
    return MonteCarloSpec("pid", PIDGains(), HIGH, PlantParams(), spread, n, seed=seed,
                          duration=duration, batch=batch)


def test_batched_figures_equal_single_runs():
    nom = PlantParams()
    spreads = SpreadSet.uniform(0.2)
    plants = [spreads.sample(nom, 3, i) for i in range(3)]
    res = BatchSimulator("pid", batch=8).run(plants, PIDGains(), HIGH, nominal=nom, duration=1.0)
    sim = Simulator("pid", dt=1e-4)
    for i, plant in enumerate(plants):
        one = sim.run(plant, PIDGains(), HIGH, nominal=nom, duration=1.0)
        for k in ("max_abs_error_m", "rms_error_m", "max_abs_u", "rms_du_dt"):
            assert res.metrics[k][i] == pytest.approx(one.metrics[k], rel=1e-9)
    assert res.status == ["ok"] * 3


def test_batched_rig_runs_equal_single_runs():
    from ehopt.rig import load_params

    preset = load_params("rig")
    spreads = SpreadSet.from_dict({"valve_bandwidth": 0.3, "noise_pressure": 0.5,
                                   "spool_gain": 0.2})
    plants = [spreads.sample(preset.plant, 2, i) for i in range(2)]
    rigs = [spreads.sample_rig(preset.rig, 2, i) for i in range(2)]
    assert rigs[0].seed != rigs[1].seed and rigs[0].valve_bandwidth != 100.0
    batch = BatchSimulator("pid", batch=8, rig=preset.rig)
    res = batch.run(plants, PIDGains(), HIGH, nominal=preset.plant, duration=0.5, rigs=rigs)
    sim = Simulator("pid", dt=1e-4, rig=preset.rig)
    for i in range(2):
        one = sim.run(plants[i], PIDGains(), HIGH, nominal=preset.plant, duration=0.5,
                      rig=rigs[i])
        for k in ("max_abs_error_m", "rms_error_m", "max_abs_u", "rms_du_dt"):
            assert res.metrics[k][i] == pytest.approx(one.metrics[k], rel=1e-9)


def test_same_seed_same_numbers_whatever_workers_and_batch():
    a = run_montecarlo(_spec(batch=8), workers=1)
    b = run_montecarlo(_spec(batch=16), workers=2)
    for k in a.metrics:
        np.testing.assert_array_equal(a.metrics[k], b.metrics[k])
    assert a.nominal["max_abs_error_m"] == b.nominal["max_abs_error_m"]
    c = run_montecarlo(_spec(batch=8, seed=6), workers=1)
    assert not np.array_equal(a.metrics["max_abs_error_m"], c.metrics["max_abs_error_m"])


def _dask_same_numbers(processes: bool):
    distributed = pytest.importorskip("distributed")
    local = run_montecarlo(_spec(), workers=1)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=processes,
                                  dashboard_address=None) as cluster:
        remote = run_montecarlo(_spec(), scheduler=cluster.scheduler_address)
    assert remote.info["workers"] == 2
    for k in local.metrics:
        np.testing.assert_array_equal(local.metrics[k], remote.metrics[k])


def test_dask_local_cluster_gives_the_same_numbers():
    # a real scheduler and two workers, in this process (worker processes: the slow test below)
    _dask_same_numbers(processes=False)


@pytest.mark.slow
def test_dask_local_cluster_with_worker_processes():
    _dask_same_numbers(processes=True)


def test_cli_outputs_and_worst_case_reruns_to_the_same_figure(tmp_path, capsys, monkeypatch):
    out = tmp_path / "mc"
    assert main(["montecarlo", "--controller", "pid", "--n", "10", "--spread", "0.2",
                 "--duration", "0.5", "--workers", "1", "--batch", "8", "--out", str(out),
                 "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data == json.loads((out / "montecarlo.json").read_text())
    assert data["counts"] == {"ok": 10, "failed": 0} and data["n"] == 10
    for k in ("max_abs_error_m", "rms_error_m", "max_abs_u", "eso_max_error_N"):
        assert set(data["quantiles"][k]) == {"median", "p95", "p99", "max"}
    e = data["quantiles"]["max_abs_error_m"]
    assert e["median"] <= e["p95"] <= e["p99"] <= e["max"]
    for name in ("hist-max_abs_error_m.png", "hist-rms_error_m.png", "hist-max_abs_u.png",
                 "samples.csv"):
        assert (out / name).stat().st_size > 100
    worst = data["worst"][0]
    assert worst["max_abs_error_m"] == e["max"]
    monkeypatch.chdir(out)
    args = worst["command"].split()[1:] + ["--json"]
    assert main(args) == 0
    rerun = json.loads(capsys.readouterr().out)
    assert rerun["max_abs_error_m"] == pytest.approx(worst["max_abs_error_m"], rel=1e-9)
    assert rerun["max_abs_u"] == pytest.approx(worst["max_abs_u"], rel=1e-9)


def test_failed_runs_are_counted_and_listed(tmp_path, capsys):
    spread = tmp_path / "spread.toml"
    spread.write_text('[spread]\nleakage = 0.9\n')
    out = tmp_path / "mc"
    assert main(["montecarlo", "--controller", "pid", "--n", "16", "--spread-file", str(spread),
                 "--duration", "2", "--workers", "1", "--batch", "16", "--out", str(out),
                 "--json"]) == 0
    captured = capsys.readouterr()
    data = json.loads(captured.out)
    assert data["counts"]["failed"] >= 1
    assert data["counts"]["ok"] + data["counts"]["failed"] == 16
    bad = data["failed"][0]
    assert "pressure" in bad["message"] and "leakage" in bad["plant"]
    assert f"sample {bad['index']} failed" in captured.err
    assert (out / bad["params_file"]).exists()
    rows = (out / "samples.csv").read_text().splitlines()
    assert len(rows) == 17 and sum(",failed," in r for r in rows) == data["counts"]["failed"]


@pytest.mark.parametrize("argv, field", [
    (["--spread", "1.5"], "spread"),
    (["--spread", "0.2", "--n", "0"], "--n"),
    (["--spread", "0.2", "--workers", "0"], "--workers"),
    ([], "--spread"),
    (["--spread", "0.2", "--controller", "nope"], "controller"),
])
def test_bad_input_is_one_line_exit_2(argv, field, capsys):
    assert main(["montecarlo", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and field in err


def test_out_path_checked_before_any_work(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    assert main(["montecarlo", "--spread", "0.2", "--controller", "pid", "--out", str(f)]) == 2
    assert "--out" in capsys.readouterr().err


def test_spread_sampling_depends_on_seed_and_index_only():
    s = SpreadSet.uniform(0.1, ("mass", "leakage"))
    nom = PlantParams()
    assert s.sample(nom, 4, 7) == s.sample(nom, 4, 7)
    assert s.sample(nom, 4, 7) != s.sample(nom, 4, 8)
    z = np.array([s.draws(0, i) for i in range(400)])
    assert np.all(np.abs(z) <= 1) and abs(z.mean()) < 0.1
    normal = Spread("valve_gain", 0.1, "normal")
    assert normal.parameter == "spool_gain" and normal.extremes() == pytest.approx((0.7, 1.3))


_values = st.one_of(st.floats(allow_nan=True), st.integers(), st.text(max_size=5), st.booleans(),
                    st.dictionaries(st.sampled_from(["relative", "distribution", "x"]),
                                    st.one_of(st.floats(), st.sampled_from(["uniform", "normal",
                                                                            "cauchy"]))))


@settings(max_examples=150, deadline=None)
@given(st.dictionaries(st.sampled_from(["leakage", "mass", "valve_gain", "distribution", "nope",
                                        "bulk_modulus"]), _values, max_size=4))
def test_spread_table_parser_accepts_or_names_the_field(table):
    try:
        spreads = SpreadSet.from_dict(table)
    except InputError as exc:
        assert str(exc).startswith("spread")
        return
    for s in spreads.spreads:
        assert 0 <= s.relative < 1 and s.distribution in ("uniform", "normal")


def test_slow_controller_rig_falls_back_to_single_runs():
    from ehopt.rig import RigParams

    rig = RigParams(sample_rate=500.0)  # period 2 ms: longer than the 1 ms output interval
    spec = MonteCarloSpec("pid", PIDGains(), HIGH, PlantParams(), SPREAD, 3, seed=1,
                          duration=0.2, batch=8, rig=rig)
    res = run_montecarlo(spec, workers=1)
    assert "one call per run" in res.info["backend"] and res.status == ["ok"] * 3
    assert np.all(np.isfinite(res.metrics["max_abs_error_m"]))
