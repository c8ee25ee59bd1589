"""Monte Carlo answers a wrong implementation would get wrong (issue 16 points 5, 6, 10).

Batched equals single for the laws whose figures depend on the pressures (the kernel's
pressure-noise path and a pressure-noise spread), quantiles recomputed from the samples, spreads
that span what they say, worst cases that re-run with their noise seed, the same numbers for any
worker count with rig spreads, and a Dask cluster with worker processes.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from ehopt import PlantParams, Simulator, load_scenario
from ehopt.cli import main
from ehopt.closedloop import build_closed_loop
from ehopt.controllers import PIDGains, get_controller
from ehopt.controllers.rbf import RBFLayout
from ehopt.records import read_toml
from ehopt.reproduce import eso_metrics
from ehopt.rig import load_params
from ehopt.robust import METRICS, BatchSimulator, SpreadSet
from ehopt.robust.montecarlo import MonteCarloSpec, run_montecarlo

ROOT = Path(__file__).resolve().parents[1]
HIGH = load_scenario("high-speed")
RIG_SPREAD = {"valve_bandwidth": 0.3, "noise_pressure": 0.5, "spool_gain": 0.2, "leakage": 0.3}


# -- point 5: batched = single for the pressure-dependent laws, ideal and rig --------------------
@pytest.mark.parametrize("name, on_rig", [
    # ideal: the default 27-node law at batch 32, the kernel studies/rbf_adaptation.py --short
    # compiles too (the session's cache is shared with the subprocess studies)
    ("rbfsmeso-adaptive", False),
    ("rbfsmeso-adaptive", True),
    pytest.param("rbfsmeso-corrected", True, marks=pytest.mark.slow),
    pytest.param("rbfsmeso-corrected", False, marks=pytest.mark.slow),
])
def test_batched_equals_single_for_the_pressure_laws(name, on_rig):
    preset = load_params("rig")
    nom = preset.plant
    rig = preset.rig if on_rig else None  # preset: 2 kHz ZOH, ESO velocity, pressure noise
    spreads = SpreadSet.from_dict(RIG_SPREAD if on_rig else {"leakage": 0.3, "mass": 0.2})
    plants = [spreads.sample(nom, 4, i) for i in range(2)]
    rigs = [spreads.sample_rig(rig, 4, i) for i in range(2)] if on_rig else None
    if on_rig:
        assert len({r.noise_pressure for r in rigs}) == 2 and rigs[0].seed != rigs[1].seed
    # on the rig a 4-node network (2 x 1 x 2) instead of 27: the same law with 11 controller
    # states, a smaller kernel to compile
    ctrl = get_controller(name)
    if on_rig:
        ctrl = type(ctrl)(layout=RBFLayout(nodes_velocity=1, nodes_force=2, nodes_position=2))
    gains = ctrl.default_gains()
    if on_rig:  # the defaults limit-cycle at 10 V on the rig, where ulps grow to 1e-6 in 0.3 s
        gains = gains.replace(**read_toml(ROOT / "studies" / "rig_start_gains.toml")["gains"])
    duration = 0.2  # rounding differences (vector math) grow: 1e-12 at 0.2 s on the rig
    res = BatchSimulator(build_closed_loop(ctrl), batch=8 if on_rig else 32, rig=rig).run(
        plants, gains, HIGH, nominal=nom, duration=duration, rigs=rigs)
    sim = Simulator(ctrl, dt=1e-4, rig=rig)
    assert ("w_f2_4" in sim.loop.state_names) != on_rig
    assert res.status == ["ok"] * 2
    for i, plant in enumerate(plants):
        kw = {"rig": rigs[i]} if on_rig else {}
        one = sim.run(plant, gains, HIGH, nominal=nom, duration=duration, **kw)
        figs = {**one.metrics, **eso_metrics(one, HIGH.load_step_start, HIGH.load_sine_start)}
        for k in METRICS:
            assert np.isfinite(figs[k]) and figs[k] > 0, k
            assert res.metrics[k][i] == pytest.approx(figs[k], rel=1e-9), (k, i)
    if on_rig:  # the pressure noise reaches the figures: without it they differ
        quiet = sim.run(plants[0], gains, HIGH, nominal=nom, duration=duration,
                        rig=rigs[0].replace(noise_pressure=0.0))
        assert abs(quiet.metrics["max_abs_u"] - res.metrics["max_abs_u"][0]) > 1e-6


# -- point 6: quantiles and spreads ---------------------------------------------------------
def _pid_spec(n=24, batch=8, seed=3, **kw):
    return MonteCarloSpec("pid", PIDGains(), HIGH, PlantParams(), SpreadSet.uniform(0.2), n,
                          seed=seed, duration=0.3, batch=batch, **kw)


def test_quantiles_are_those_of_the_samples(tmp_path, capsys):
    out = tmp_path / "mc"
    assert main(["montecarlo", "--controller", "pid", "--n", "24", "--spread", "0.2",
                 "--duration", "0.3", "--workers", "1", "--batch", "8", "--out", str(out),
                 "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    with open(out / "samples.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 24
    for k in ("max_abs_error_m", "rms_error_m", "max_abs_u"):
        v = np.array([float(r[k]) for r in rows])
        assert len(set(v)) == 24  # distinct samples: the quantiles below are not all equal
        q = data["quantiles"][k]
        for name, p in (("median", 0.5), ("p95", 0.95), ("p99", 0.99), ("max", 1.0)):
            assert q[name] == pytest.approx(np.quantile(v, p), rel=1e-12), (k, name)
        assert q["median"] < q["p95"] < q["p99"] < q["max"]


def test_uniform_draws_span_the_stated_spread():
    s = SpreadSet.uniform(0.2)
    z = np.array([s.draws(11, i) for i in range(3000)])
    assert np.abs(z).max() <= 1.0 and np.abs(z).max() > 0.95  # U(-1, 1): the whole spread
    np.testing.assert_allclose(z.var(axis=0), 1 / 3, atol=0.03)
    np.testing.assert_allclose(z.mean(axis=0), 0.0, atol=0.04)
    assert np.abs(np.corrcoef(z.T) - np.eye(z.shape[1])).max() < 0.08  # independent fields
    normal = SpreadSet.uniform(0.1, ("mass",), distribution="normal")
    zn = np.array([normal.draws(11, i)[0] for i in range(3000)])
    assert zn.var() == pytest.approx(0.973, abs=0.08) and np.abs(zn).max() <= 3.0
    # the sampled plants: the spread fields move by the stated factors, nothing else moves
    nom = PlantParams()
    for i in range(20):
        plant, zi = s.sample(nom, 11, i), s.draws(11, i)
        for f in PlantParams.names():
            a, b = getattr(plant, f), getattr(nom, f)
            if f in s.parameters:
                k = s.parameters.index(f)
                assert a == pytest.approx(b * (1 + 0.2 * zi[k]), rel=1e-15), f
            else:
                assert a == b, f
    rig = load_params("rig").rig
    rs = SpreadSet.from_dict(RIG_SPREAD)
    r = rs.sample_rig(rig, 11, 0)
    moved = {f for f in rig.to_dict() if getattr(r, f) != getattr(rig, f)}
    assert moved == {"valve_bandwidth", "noise_pressure", "seed"}


# -- point 10: worst cases re-run with their noise seed; any worker count, rig spreads ---------
def test_worst_case_file_reruns_the_rig_sample_with_its_noise_seed(tmp_path, capsys,
                                                                   monkeypatch):
    spread = tmp_path / "spread.toml"
    spread.write_text("[spread]\n" + "".join(f"{k} = {v}\n" for k, v in RIG_SPREAD.items()))
    out = tmp_path / "mc"
    assert main(["montecarlo", "--controller", "pid", "--params", "rig", "--n", "6",
                 "--spread-file", str(spread), "--duration", "0.3", "--workers", "1",
                 "--batch", "8", "--out", str(out), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    monkeypatch.chdir(out)
    seeds = set()
    for w in data["worst"][:2]:
        seeds.add(read_toml(out / w["params_file"])["rig"]["seed"])
        assert main(w["command"].split()[1:] + ["--json"]) == 0
        rerun = json.loads(capsys.readouterr().out)
        for k in ("max_abs_error_m", "rms_error_m", "max_abs_u"):
            assert rerun[k] == pytest.approx(w[k], rel=1e-9), k
    assert len(seeds) == 2  # each sample has its own noise


def test_same_numbers_for_any_worker_count_with_rig_spreads():
    preset = load_params("rig")
    spec = dict(controller="pid", gains=PIDGains(), scenario=HIGH, nominal=preset.plant,
                spreads=SpreadSet.from_dict(RIG_SPREAD), n=6, seed=2, duration=0.3,
                rig=preset.rig)
    a = run_montecarlo(MonteCarloSpec(**spec, batch=2), workers=1)
    b = run_montecarlo(MonteCarloSpec(**spec, batch=3), workers=2)
    assert b.info["workers"] == 2
    for k in ("max_abs_error_m", "rms_error_m", "max_abs_u"):
        np.testing.assert_array_equal(a.metrics[k], b.metrics[k])
        assert len(set(a.metrics[k])) == 6
    c = run_montecarlo(MonteCarloSpec(**{**spec, "seed": 3}, batch=3), workers=1)
    assert not np.array_equal(a.metrics["max_abs_error_m"], c.metrics["max_abs_error_m"])


def test_dask_cluster_with_worker_processes_gives_the_same_numbers():
    distributed = pytest.importorskip("distributed")
    spec = _pid_spec(n=4, batch=2)
    local = run_montecarlo(spec, workers=1)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        remote = run_montecarlo(spec, scheduler=cluster.scheduler_address)
    assert remote.info["workers"] == 2
    for k in local.metrics:
        np.testing.assert_array_equal(local.metrics[k], remote.metrics[k])
