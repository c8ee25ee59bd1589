"""Monte Carlo over uncertain true plants: sampling, workers, quantiles.

:func:`run_montecarlo` draws ``n`` true plants from a :class:`~ehopt.robust.spreads.SpreadSet`
around the nominal plant (sample ``i`` from ``SeedSequence([seed, i])``), splits the indices into
jobs of ``batch`` samples, runs each job with a :class:`~ehopt.sim.batch.BatchSimulator` (in
this process, in local worker processes, or on a Dask cluster, :mod:`ehopt.robust.dask_runner`)
and reassembles the figures by sample index. The controller always keeps the nominal model.
Because a sample's plant depends only on (seed, index) and every sample runs through the same
vector code whatever its batch, the figures do not depend on the worker count or the job size.

The output (:meth:`MonteCarloResult.write`, fields in ``docs/robust.md``) is written by
:mod:`ehopt.robust.output`.
"""

from __future__ import annotations

import math
import multiprocessing
import os
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field

import numpy as np

from ..errors import CompileError, InputError
from ..jit import _note
from ..params import PlantParams
from ..progress import Progress
from ..records import Record
from ..rig.params import RigParams
from ..runplan import JobPlan, plan_job, run_seconds
from ..scenarios import Scenario
from ..sim.batch import METRICS, BatchSimulator
from .spreads import SpreadSet

__all__ = ["MonteCarloSpec", "MonteCarloResult", "run_montecarlo", "run_job", "QUANTILES",
           "job_indices"]

QUANTILES = {"median": 0.5, "p95": 0.95, "p99": 0.99, "max": 1.0}
"""Quantiles reported for each figure, over the runs that completed."""


@dataclass(frozen=True)
class MonteCarloSpec:
    """Everything a worker needs to run any subset of the samples (plain, picklable data).

    Attributes
    ----------
    controller : str
        Registered controller name.
    gains : Record
        The controller's gains.
    scenario : Scenario
        Reference and load.
    nominal : PlantParams
        The controller's model, and the centre of the spreads.
    spreads : SpreadSet
        Spreads of the true plant.
    n : int
        Number of samples.
    seed : int
        Seed of the sampling.
    layout : dict, optional
        RBF layout of the controller (the ``[rbf]`` table of a gains file).
    dt : float, optional
        Integration step [s] (the controller's recommended step by default).
    duration : float, optional
        Simulated time [s] (the scenario's by default).
    batch : int
        Samples per job (and per compiled call).
    rig : RigParams, optional
        Rig effects of every run (ideal by default), batched with the kernel of the sampled loop
        (:mod:`ehopt.sim.rigkernel`). Only a controller period that does not divide the output
        interval falls back to one :class:`ehopt.sim.single.Simulator` call per run.
    """

    controller: str
    gains: Record
    scenario: Scenario
    nominal: PlantParams
    spreads: SpreadSet
    n: int
    seed: int = 0
    layout: dict | None = None
    dt: float | None = None
    duration: float | None = None
    batch: int = 64
    rig: RigParams | None = None

    def __post_init__(self):
        for name, lo in (("n", 1), ("seed", 0), ("batch", 1)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
                raise InputError(name, v, f"a whole number >= {lo}")
        self.spreads.check(self.nominal, self.rig)

    @property
    def has_rig(self) -> bool:
        """Whether the runs have rig effects (a non-ideal rig or spreads on rig fields)."""
        return not ((self.rig is None or self.rig.is_ideal) and not self.spreads.rig_spreads)

    def rig_of(self, index: int) -> RigParams:
        """Rig of sample ``index`` (index -1: the nominal run, with the rig as given)."""
        rig = RigParams() if self.rig is None else self.rig
        return rig if index < 0 else self.spreads.sample_rig(rig, self.seed, index)

    def plant(self, index: int) -> PlantParams:
        """True plant of sample ``index``."""
        return self.spreads.sample(self.nominal, self.seed, index)

    def controller_instance(self):
        from ..controllers import get_controller
        from ..controllers.rbf import RBFLayout

        ctrl = get_controller(self.controller)
        if self.layout is not None:
            ctrl = type(ctrl)(layout=RBFLayout.from_dict(self.layout))
        return ctrl


_BYTES_PER_SAMPLE = 300
"""Memory kept per sample besides its figures [bytes]: status and message strings, the job's
index list, its row of samples.csv (measured with tracemalloc, rounded up)."""


def estimate(spec: MonteCarloSpec, *, workers: int, force: bool = False) -> JobPlan:
    """Run time and memory of the job (:func:`ehopt.runplan.plan_job`), before anything is built.

    ``spec.n + 1`` runs (the nominal plant too) at the batched kernel's cost; memory:
    the figures and sampled parameters of every sample plus :data:`_BYTES_PER_SAMPLE`.

    Raises
    ------
    InputError
        ``--n``: the job is above the budget and ``force`` is not set (one line, the estimate).
    """
    dt = spec.controller_instance().recommended_dt if spec.dt is None else spec.dt
    duration = spec.scenario.duration if spec.duration is None else spec.duration
    steps = math.ceil(duration / dt - 1e-9)
    per_sample = 8 * (len(METRICS) + len(spec.spreads.parameters)) + _BYTES_PER_SAMPLE
    runs = spec.n + 1
    cost = run_seconds(spec.controller, spec.has_rig, "batch", steps)
    return plan_job(runs=runs, steps=runs * steps, step_seconds=runs * cost,
                    workers=workers, bytes_estimate=runs * per_sample, force=force,
                    field="--n", value=spec.n)


_SIMULATORS: dict = {}


def simulator_for(spec: MonteCarloSpec):
    """The simulator of a spec, built once per process (workers reuse it): batched, or the rig's
    single-run simulator."""
    from ..closedloop import build_closed_loop

    rig = spec.rig_of(-1)
    key = (spec.controller, repr(spec.layout), spec.dt, spec.batch, rig.structure(),
           rig.is_ideal)
    if key not in _SIMULATORS:
        from ..sim.single import Simulator

        loop = build_closed_loop(spec.controller_instance())
        dt = loop.controller.recommended_dt if spec.dt is None else spec.dt
        try:
            _SIMULATORS[key] = BatchSimulator(loop, dt=spec.dt, batch=spec.batch, rig=rig)
        except InputError:
            if rig.is_ideal:
                raise
            # a controller period the batch cannot hold
            _SIMULATORS[key] = Simulator(loop.controller, dt=dt, rig=rig)
        except CompileError as exc:
            # no gcc, no libmvec, another architecture: the same equations, method and steps,
            # one Simulator call per sample (compiled by ehopt.jit, or CasADi's VM without CC)
            _note(f"{exc}; running each sample through the ordinary Simulator instead "
                  f"(same numbers, slower)")
            sim = Simulator(loop.controller, dt=dt, rig=rig)
            sim.fallback_reason = " ".join(str(exc).split())
            _SIMULATORS[key] = sim
    return _SIMULATORS[key]


def _run_single(sim, spec: MonteCarloSpec, indices: list[int]):
    """Fallback for rig periods the batch cannot hold, or no batched kernel: one
    :class:`~ehopt.sim.single.Simulator` call per run."""
    from ..reproduce import eso_metrics
    from ..sim.batch import BatchResult

    start = time.perf_counter()
    metrics = {k: np.full(len(indices), np.nan) for k in METRICS}
    status, message = [], []
    sc = spec.scenario
    fallback = getattr(sim, "fallback_reason", "")
    why = ("no batched kernel, " if fallback else "") + ("rig, " if spec.has_rig else "")
    for pos, i in enumerate(indices):
        plant = spec.nominal if i < 0 else spec.plant(i)
        r = sim.run(plant, spec.gains, sc, nominal=spec.nominal, duration=spec.duration,
                    rig=spec.rig_of(i))
        figs = {**r.metrics, **eso_metrics(r, sc.load_step_start, sc.load_sine_start)}
        for k in METRICS:
            metrics[k][pos] = figs.get(k, np.nan)
        status.append(r.status)
        message.append(r.message)
    info = {"controller": spec.controller, "scenario": sc.name, "method": sim.method,
            "dt": sim.dt, "output_dt": sim.output_dt,
            "duration": float(r.info["duration"]) if r.ok else (spec.duration or sc.duration),
            "wall_s": time.perf_counter() - start, "compile_s": sim.compile_s,
            "backend_detail": sim.backend_detail,
            "backend": f"{sim.backend} ({why}one call per run)"}
    if fallback:
        info["fallback_reason"] = fallback
    return BatchResult(metrics, status, message, info)


def run_job(spec: MonteCarloSpec, indices: list[int]) -> dict:
    """Run the samples ``indices`` (index -1: the nominal plant); figures by position."""
    sim = simulator_for(spec)
    if isinstance(sim, BatchSimulator):
        plants = [spec.nominal if i < 0 else spec.plant(i) for i in indices]
        rigs = [spec.rig_of(i) for i in indices]
        res = sim.run(plants, spec.gains, spec.scenario, nominal=spec.nominal,
                      duration=spec.duration, rigs=rigs)
    else:
        res = _run_single(sim, spec, indices)
    return {
        "indices": list(indices),
        "metrics": {k: v.tolist() for k, v in res.metrics.items()},
        "status": res.status,
        "message": res.message,
        "wall_s": res.info["wall_s"],
        "info": res.info,
    }


def job_indices(n: int, batch: int) -> list[list[int]]:
    """Sample indices split into jobs of at most ``batch``."""
    return [list(range(lo, min(n, lo + batch))) for lo in range(0, n, batch)]


@dataclass
class MonteCarloResult:
    """Figures of every sample, in index order, and how they were computed."""

    spec: MonteCarloSpec
    metrics: dict
    status: list
    message: list
    nominal: dict
    info: dict = field(default_factory=dict)

    @property
    def ok(self) -> np.ndarray:
        return np.array([s == "ok" for s in self.status])

    def quantiles(self) -> dict:
        """``{figure: {median, p95, p99, max}}`` over the completed runs (NaN if none)."""
        ok = self.ok
        out = {}
        for k in METRICS:
            v = np.asarray(self.metrics[k])[ok]
            v = v[np.isfinite(v)]
            out[k] = {q: (float(np.quantile(v, p)) if v.size else float("nan"))
                      for q, p in QUANTILES.items()}
        return out

    def worst(self, count: int = 3) -> list[int]:
        """Indices of the completed runs with the largest max |e1|, worst first."""
        e = np.asarray(self.metrics["max_abs_error_m"], dtype=float)
        idx = np.flatnonzero(self.ok & np.isfinite(e))
        return [int(i) for i in idx[np.argsort(-e[idx], kind="stable")][:count]]

    def failed(self) -> list[int]:
        return [i for i, s in enumerate(self.status) if s != "ok"]


def _local_pool(workers: int):
    # fork shares the compiled kernel already loaded by the parent; spawn elsewhere
    method = "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"
    return ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context(method))


def run_montecarlo(spec: MonteCarloSpec, *, workers: int | None = None,
                   scheduler: str | None = None, progress: bool = False) -> MonteCarloResult:
    """Run every sample of ``spec`` and the nominal plant.

    Parameters
    ----------
    spec : MonteCarloSpec
        What to run.
    workers : int, optional
        Local worker processes (default: the number of cores); 1 runs in this process. With a
        ``scheduler``, ignored (the cluster has its own workers).
    scheduler : str, optional
        Address of a Dask distributed scheduler (``tcp://host:8786``), or a
        ``distributed.Client``.
    progress : bool
        Draw a progress bar on a terminal.
    """
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int)
                                or workers < 1):
        raise InputError("workers", workers, "a whole number >= 1")
    start = time.perf_counter()
    jobs = job_indices(spec.n, spec.batch)
    jobs.append([-1])  # the nominal plant, for the ratio of the worst case to it
    n_workers = workers or os.cpu_count() or 1
    bar = Progress(spec.n + 1, f"montecarlo {spec.controller}/{spec.scenario.name}",
                   enabled=progress)
    done = 0
    results = []
    if scheduler is not None:
        from .dask_runner import run_jobs_dask

        def tick(r):
            nonlocal done
            done += len(r["indices"])
            bar.update(done)

        results, n_workers = run_jobs_dask(scheduler, run_job, spec, jobs, on_result=tick)
    elif n_workers == 1 or len(jobs) == 1:
        n_workers = 1
        for job in jobs:
            results.append(run_job(spec, job))
            done += len(job)
            bar.update(done)
    else:
        simulator_for(spec)  # compile once, in the parent: the workers find it loaded or cached
        n_workers = min(n_workers, len(jobs))
        with _local_pool(n_workers) as pool:
            futures = [pool.submit(run_job, spec, job) for job in jobs]
            for fut in as_completed(futures):
                r = fut.result()
                results.append(r)
                done += len(r["indices"])
                bar.update(done)
    bar.close()
    metrics = {k: np.full(spec.n, np.nan) for k in METRICS}
    status, message = ["missing"] * spec.n, ["not run"] * spec.n
    nominal = None
    for r in results:
        for pos, i in enumerate(r["indices"]):
            row = {k: r["metrics"][k][pos] for k in METRICS}
            if i < 0:
                nominal = {**row, "status": r["status"][pos], "message": r["message"][pos]}
                continue
            for k in METRICS:
                metrics[k][i] = row[k]
            status[i], message[i] = r["status"][pos], r["message"][pos]
    info = dict(next(r["info"] for r in results))
    info.pop("runs", None)
    info.update({
        "wall_s": time.perf_counter() - start,
        "workers": n_workers,
        "scheduler": None if scheduler is None else str(getattr(scheduler, "scheduler", None)
                                                          and scheduler.scheduler.address
                                                          or scheduler),
        "jobs": len(jobs),
        "batch": spec.batch,
        "compute_s": float(sum(r["wall_s"] for r in results)),
    })
    info["runs_per_s"] = (spec.n + 1) / info["wall_s"] if info["wall_s"] > 0 else math.inf
    return MonteCarloResult(spec, metrics, status, message, nominal, info)
