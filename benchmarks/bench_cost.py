"""Calibrate the cost model of ehopt/runplan.py: seconds per simulated step per run.

Usage::

    python benchmarks/bench_cost.py --out DIR [--short]

For each engine (one run through :class:`ehopt.simulate.Simulator`; a batch of 64 runs through
:class:`ehopt.robust.batch.BatchSimulator`) and each cost class of runplan.STEP_COST_S (the
5-state PID; the 61-state RBF laws; the same with the rig's sampled loop), it simulates the
high-speed scenario for 0.4 s and 2 s (``--short``: the PID only, 0.1 s and 0.5 s, to keep it
from rotting in the tests) after a warm-up call that compiles, and fits
``wall = runs * (per_run + steps * per_step)`` through the two: the slope is the cost per
simulated step per run (``runplan.STEP_COST_S``), the intercept the fixed cost of a run
(``runplan.RUN_COST_S``). Writes ``DIR/cost_benchmark.json`` with both beside the
constants runplan.py uses now. To recalibrate, run it and copy the figures (rounded up) into
runplan.py.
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
from ehopt.robust.batch import BatchSimulator
from ehopt.runplan import RUN_COST_S, STEP_COST_S, cost_class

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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--short", action="store_true")
    args = ap.parse_args(argv)
    durations = (0.1, 0.5) if args.short else (0.4, 2.0)
    cases = CASES[:1] if args.short else CASES
    rows = [measure(c, r, e, durations) for c, r in cases for e in ("single", "batch")]
    args.out.mkdir(parents=True, exist_ok=True)
    data = {"short": args.short, "machine": platform.platform(), "processor": platform.processor(),
            "date": time.strftime("%Y-%m-%d %H:%M:%S"), "load_average": os.getloadavg(),
            "rows": rows}
    (args.out / "cost_benchmark.json").write_text(json.dumps(data, indent=2) + "\n")
    for r in rows:
        print(f"{r['controller']:>20} {r['rig']:>5} {r['engine']:>6}: "
              f"{r['s_per_step_run']:.3g} s per step per run (runplan {r['runplan_step']:.3g}), "
              f"{r['s_per_run']:.3g} s per run (runplan {r['runplan_run']:.3g})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
