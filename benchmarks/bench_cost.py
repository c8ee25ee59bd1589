"""Calibrate the cost model of ehopt/runplan.py: seconds per simulated step per run.

Usage::

    python benchmarks/bench_cost.py --out DIR [--short] [--identify-only]

For each engine (one run through :class:`ehopt.simulate.Simulator`; a batch of 64 runs through
:class:`ehopt.sim.batch.BatchSimulator`) and each cost class of runplan.STEP_COST_S (the
5-state PID; the 61-state RBF laws; the same with the rig's sampled loop), it simulates the
high-speed scenario for 0.4 s and 2 s (``--short``: the PID only, 0.1 s and 0.5 s, to keep it
from rotting in the tests) after a warm-up call that compiles, and fits
``wall = runs * (per_run + steps * per_step)`` through the two: the slope is the cost per
simulated step per run (``runplan.STEP_COST_S``), the intercept the fixed cost of a run
(``runplan.RUN_COST_S``). Writes ``DIR/cost_benchmark.json`` with both beside the
constants runplan.py uses now. To recalibrate, run it and copy the figures (rounded up) into
runplan.py.

**identify** (``runplan.IDENTIFY_*``, ``DESIGN_*``; ``--short``: only the first step, on tiny
logs without fitted fields, on CasADi's virtual machine; ``--identify-only``: this case alone):
on synthetic rig logs (second-order valve, multisine command, the nominal plant, 1 kHz) of two
lengths, (1) IPOPT on the problem with all nine default fields,
held at 15 iterations: the slope of seconds per iteration against the rows' RK4 steps is
``IDENTIFY_ROW_STEP_S``, the intercept ``IDENTIFY_ITER_S`` (the same without fields, the
cheaper first pass, reported beside); (2) the real command, ``ehopt identify LOG.csv --params
rig --out DIR`` in a subprocess: wall time less IPOPT's and compiling, per row
(``IDENTIFY_ROW_S``; the intercept ``IDENTIFY_FIXED_S``: imports, plotting), its seconds per
IPOPT iteration against the RK4 row steps (the real fit's figure of (1), whose larger value
runplan.py takes), its peak memory per row (``IDENTIFY_BYTES_PER_ROW``), and its estimate (a
bound) beside the measured wall; (3) the peak Python memory of reading the CSV per cell
(``IDENTIFY_BYTES_PER_CELL``); (4) ``ehopt identify --design-input`` of two durations: wall and
peak memory per sample (``DESIGN_*``).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

from ehopt import PlantParams, Simulator, load_scenario
from ehopt.controllers import get_controller
from ehopt.rig import load_params
from ehopt.runplan import RUN_COST_S, STEP_COST_S, cost_class
from ehopt.sim import BatchSimulator

CASES = [("pid", "ideal"), ("rbfsmeso-corrected", "ideal"), ("pid", "rig"),
         ("rbfsmeso-corrected", "rig")]


def _wall(controller: str, rig_name: str, engine: str, durations: tuple[float, float]):
    plant = PlantParams()
    scenario = load_scenario("high-speed")
    rig = load_params("rig").rig if rig_name == "rig" else None
    ctrl = get_controller(controller)
    gains = ctrl.default_gains()
    dt = ctrl.recommended_dt
    if engine == "single":
        sim, runs = Simulator(controller, dt=dt, rig=rig), 1

        def run(d):
            return sim.run(plant, gains, scenario, duration=d)
    else:
        runs = 64
        sim = BatchSimulator(controller, dt=dt, batch=runs, rig=rig)

        def run(d):
            return sim.run([plant] * runs, gains, scenario, duration=d)
    run(0.01)  # warm-up: compile or load
    walls = []
    for d in durations:
        start = time.perf_counter()
        run(d)
        walls.append(time.perf_counter() - start)
    return dt, runs, walls


def measure(controller: str, rig_name: str, engine: str, durations: tuple[float, float]) -> dict:
    dt, runs, (w0, w1) = _wall(controller, rig_name, engine, durations)
    n0, n1 = (round(d / dt) for d in durations)
    per_step = max(w1 - w0, 0.0) / ((n1 - n0) * runs)
    per_run = max(w0 / runs - n0 * per_step, 0.0)
    key = cost_class(controller, rig_name != "ideal", engine)
    return {"controller": controller, "rig": rig_name, "engine": engine, "dt": dt,
            "runs": runs, "durations_s": list(durations), "wall_s": [w0, w1],
            "s_per_step_run": per_step, "s_per_run": per_run,
            "runplan_step": STEP_COST_S[key], "runplan_run": RUN_COST_S[key]}


def _rig_log(duration: float, seed: int = 1):
    import numpy as np

    from ehopt.identify.excitation import _multisine, _simulator

    params = load_params("rig")
    n = int(duration * 1000) + 1
    shape, _ = _multisine(n, 1000.0, duration, 200.0, seed)
    X = _simulator(params, 1000.0)(3.0 * shape)
    rng = np.random.default_rng(seed)
    return {"t": np.arange(n) / 1000.0, "u": 3.0 * shape,
            "y": X[0] + 1e-6 * rng.standard_normal(n),
            "p1": X[2] + 5e4 * rng.standard_normal(n), "p2": X[3] + 5e4 * rng.standard_normal(n)}


def _iterations(durations, fields, iterations=15, backend="auto") -> dict:
    import numpy as np

    from ehopt.identify.fit import noise_prior
    from ehopt.identify.logs import log_from_arrays
    from ehopt.identify.model import ModelSpec
    from ehopt.identify.predict import fill_states, steps_for
    from ehopt.identify.problem import Problem

    params = load_params("rig")
    points = []
    for d in durations:
        log = log_from_arrays(_rig_log(d), name=f"{d:g} s")
        per_row = steps_for(log.step, 1)
        spec = ModelSpec(tuple(fields), params.rig.valve_order, parts=1, steps=per_row)
        pb = Problem(spec, [log], segment=50, backend=backend)
        pb.set_data(spec.base_vector(params.plant, params.rig), noise_prior(log))
        k = len(fields)
        w0 = pb.pack(np.full(k, 0.05), fill_states(pb, params.plant))
        sol = pb.solve(w0, (-np.ones(k), np.ones(k)), max_iter=iterations, tol=1e-14,
                       obj_change=1e-30)
        points.append({"rows": log.n, "row_steps": log.n * per_row,
                       "iterations": sol.iterations, "solve_s": sol.solve_s,
                       "s_per_iteration": sol.solve_s / max(sol.iterations, 1)})
    (a, b) = points
    slope = max(b["s_per_iteration"] - a["s_per_iteration"], 0.0) / (b["row_steps"]
                                                                      - a["row_steps"])
    return {"fields": list(fields), "points": points, "s_per_row_step": slope,
            "s_per_iteration_fixed": max(a["s_per_iteration"] - slope * a["row_steps"], 0.0)}


def _peak_rss_run(args: list[str]) -> tuple[float, float]:
    """Wall [s] and peak resident memory [bytes] of ``python -m ehopt.cli ARGS``."""
    import subprocess
    import sys

    code = ("import resource, sys; from ehopt.cli import main; sys.argv = ['ehopt'] + "
            f"{args!r}; c = main(sys.argv[1:]); "
            "sys.stderr.write('MAXRSS %d\\n' % resource.getrusage(resource.RUSAGE_SELF)"
            ".ru_maxrss); sys.exit(c)")
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"ehopt {' '.join(args)} exited {proc.returncode}: {proc.stderr}")
    rss = next(int(x.split()[1]) for x in proc.stderr.splitlines() if x.startswith("MAXRSS"))
    return wall, rss * 1024.0


def _write_log(path: Path, cols: dict) -> Path:
    import numpy as np

    np.savetxt(path, np.column_stack(list(cols.values())), delimiter=",",
               header=",".join(cols), comments="", fmt="%.12g")
    return path


def _commands(out: Path, durations) -> dict:
    import tracemalloc

    from ehopt.identify.cost import check_logs
    from ehopt.identify.logs import _read_csv, load_log

    params = load_params("rig")
    fits = []
    for d in durations:
        log = _write_log(out / f"log-{d:g}.csv", _rig_log(d))
        folder = out / f"identified-{d:g}"
        wall, rss = _peak_rss_run(["identify", str(log), "--params", "rig", "--out",
                                   str(folder), "--force"])
        solver = json.loads((folder / "identify.json").read_text())["solver"]
        loaded = load_log(log, params.plant, params.rig.valve_bandwidth)
        bound = check_logs([loaded], [log], segment=50, max_iter=100, force=True)
        fits.append({"duration_s": d, "rows": loaded.n, "wall_s": wall, "peak_rss_bytes": rss,
                     "iterations": solver["iterations"], "solve_s": solver["solve_s"],
                     "compile_s": solver["compile_s"],
                     "other_s": wall - solver["solve_s"] - solver["compile_s"],
                     "estimate_bound_s": bound.seconds, "estimate_bytes": bound.bytes_estimate})
    a, b = fits
    tracemalloc.start()
    _read_csv(out / f"log-{durations[1]:g}.csv")
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    designs = []
    for d in durations:
        wall, rss = _peak_rss_run(["identify", "--design-input", "--duration", f"{d:g}",
                                   "--out", str(out / f"design-{d:g}"), "--force"])
        designs.append({"duration_s": d, "samples": int(d * 1000) + 1, "wall_s": wall,
                        "peak_rss_bytes": rss})
    da, db = designs
    rows = b["rows"] - a["rows"]
    # the real fits' seconds per iteration (line-search trials and the cheaper first pass in)
    per_it = [f["solve_s"] / max(f["iterations"], 1) for f in (a, b)]
    fit_slope = max(per_it[1] - per_it[0], 0.0) / (2 * rows)  # 2 RK4 steps per 1 ms row
    return {"fits": fits, "fit_s_per_row_step": fit_slope,
            "fit_s_per_iteration_fixed": max(per_it[0] - fit_slope * 2 * a["rows"], 0.0),
            "s_fixed_other": max(a["other_s"] - a["rows"] * max(b["other_s"] - a["other_s"],
                                                                0.0) / rows, 0.0),
            "s_per_row_other": max(b["other_s"] - a["other_s"], 0.0) / rows,
            "bytes_per_row": max(b["peak_rss_bytes"] - a["peak_rss_bytes"], 0.0) / rows,
            "csv_bytes_per_cell": peak / (b["rows"] * 5),
            "designs": designs,
            "design_s_per_sample": max(db["wall_s"] - da["wall_s"], 0.0)
            / (db["samples"] - da["samples"]),
            "design_bytes_per_sample": max(db["peak_rss_bytes"] - da["peak_rss_bytes"], 0.0)
            / (db["samples"] - da["samples"])}


def measure_identify(out: Path, short: bool) -> dict:
    from ehopt import runplan
    from ehopt.identify.model import default_fields

    if short:
        # CasADi's VM (nothing compiled): only that the case runs, not its figures
        return {"no_fields": _iterations((0.3, 0.6), (), iterations=3, backend="vm")}
    data = {"nine_fields": _iterations((1.0, 4.0), default_fields(2)),
            "no_fields": _iterations((1.0, 4.0), ()),
            **_commands(out, (2.0, 8.0))}
    data["runplan"] = {k: getattr(runplan, k) for k in runplan.__all__
                       if k.startswith(("IDENTIFY_", "DESIGN_"))}
    return data


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--short", action="store_true")
    ap.add_argument("--identify-only", action="store_true",
                    help="only the identify case (no simulation rows)")
    args = ap.parse_args(argv)
    durations = (0.1, 0.5) if args.short else (0.4, 2.0)
    cases = CASES[:1] if args.short else CASES
    args.out.mkdir(parents=True, exist_ok=True)
    rows = [] if args.identify_only else [measure(c, r, e, durations) for c, r in cases
                                          for e in ("single", "batch")]
    data = {"short": args.short, "machine": platform.platform(), "processor": platform.processor(),
            "date": time.strftime("%Y-%m-%d %H:%M:%S"), "load_average": os.getloadavg(),
            "rows": rows, "identify": measure_identify(args.out, args.short)}
    (args.out / "cost_benchmark.json").write_text(json.dumps(data, indent=2) + "\n")
    for r in rows:
        print(f"{r['controller']:>20} {r['rig']:>5} {r['engine']:>6}: "
              f"{r['s_per_step_run']:.3g} s per step per run (runplan {r['runplan_step']:.3g}), "
              f"{r['s_per_run']:.3g} s per run (runplan {r['runplan_run']:.3g})")
    ident = data["identify"]
    for key in ("nine_fields", "no_fields"):
        if key in ident:
            r = ident[key]
            print(f"identify, {len(r['fields'])} fields: {r['s_per_row_step']:.3g} s per RK4 row "
                  f"step per iteration, {r['s_per_iteration_fixed']:.3g} s per iteration")
    if "fits" in ident:
        for f in ident["fits"]:
            print(f"identify {f['duration_s']:g} s log: {f['wall_s']:.3g} s wall "
                  f"({f['iterations']} iterations, {f['solve_s']:.3g} s IPOPT), estimate "
                  f"<= {f['estimate_bound_s']:.3g} s; peak {f['peak_rss_bytes'] / 1e6:.3g} MB, "
                  f"estimate {f['estimate_bytes'] / 1e6:.3g} MB")
        print(f"identify, the fits: {ident['fit_s_per_row_step']:.3g} s per RK4 row step per "
              f"iteration, {ident['fit_s_per_iteration_fixed']:.3g} s per iteration")
        print(f"identify: {ident['s_per_row_other']:.3g} s per row besides IPOPT (and "
              f"{ident['s_fixed_other']:.3g} s fixed), "
              f"{ident['bytes_per_row']:.3g} bytes per row, {ident['csv_bytes_per_cell']:.3g} "
              f"bytes per CSV cell; design: {ident['design_s_per_sample']:.3g} s and "
              f"{ident['design_bytes_per_sample']:.3g} bytes per sample (runplan "
              f"{ident['runplan']})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
