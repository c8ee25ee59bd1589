"""Benchmark the batched Monte Carlo simulator (issue 9: robustness at scale).

Usage::

    python benchmarks/bench_montecarlo.py --out DIR [--short]

Writes ``DIR/montecarlo_benchmark.json`` and ``DIR/montecarlo_benchmark.md`` and prints the table.

What is measured, on the high-speed scenario with a 20 % uniform spread on the seven default
parameters (``--short``: 1 s runs and small N):

* **targets**: 1000 twenty-second runs of ``rbfsmeso-corrected`` (target < 60 s) and of ``pid``
  (target < 20 s) with 2 local workers, wall time from the call to the last figure, compile
  excluded (the kernel is compiled once before timing, as ``ehopt montecarlo`` does);
* **scaling in N** (corrected law, 2 workers) and **in workers** (1 and 2);
* **per-run cost** against one :class:`ehopt.simulate.Simulator` run of the same plant, as a
  speed-up ratio, with the CPU time (this process and its workers) beside the wall time.

The machine is shared: the load average before and after each measurement is recorded, and the
CPU seconds say what the work itself cost. No figure here is asserted in a test.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

import ehopt
from ehopt import PlantParams, Simulator, load_scenario
from ehopt.controllers import get_controller
from ehopt.records import atomic_write_text
from ehopt.robust.montecarlo import MonteCarloSpec, run_montecarlo, simulator_for
from ehopt.robust.spreads import SpreadSet

SCENARIO = "high-speed"
SPREAD = 0.2


def _cpu() -> float:
    me = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def _spec(controller: str, n: int, duration: float) -> MonteCarloSpec:
    return MonteCarloSpec(
        controller=controller,
        gains=get_controller(controller).default_gains(),
        scenario=load_scenario(SCENARIO),
        nominal=PlantParams(),
        spreads=SpreadSet.uniform(SPREAD),
        n=n,
        seed=1,
        duration=duration,
    )


def measure(controller: str, n: int, duration: float, workers: int) -> dict:
    spec = _spec(controller, n, duration)
    simulator_for(spec)  # compile (or load) before timing
    load0 = os.getloadavg()[0]
    cpu0 = _cpu()
    res = run_montecarlo(spec, workers=workers)
    cpu = _cpu() - cpu0
    return {
        "controller": controller,
        "n": n,
        "duration_s": duration,
        "workers": workers,
        "wall_s": res.info["wall_s"],
        "cpu_s": cpu,
        "wall_per_run_s": res.info["wall_s"] / n,
        "cpu_per_run_s": cpu / n,
        "failed": len(res.failed()),
        "load_before": load0,
        "load_after": os.getloadavg()[0],
        "max_abs_error_m_max": res.quantiles()["max_abs_error_m"]["max"],
    }


def single_run(controller: str, duration: float) -> dict:
    ctrl = get_controller(controller)
    sim = Simulator(controller, dt=ctrl.recommended_dt)
    spec = _spec(controller, 1, duration)
    walls = []
    for _ in range(3):
        r = sim.run(spec.plant(0), spec.gains, spec.scenario, nominal=spec.nominal,
                    duration=duration)
        walls.append(r.info["wall_s"])
    return {"controller": controller, "duration_s": duration, "wall_s": min(walls)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--short", action="store_true", help="1 s runs, small N (for the tests)")
    args = ap.parse_args(argv)
    duration = 1.0 if args.short else 20.0
    n_target = 16 if args.short else 1000
    ns = [8, 16] if args.short else [125, 250, 500, 1000]
    controllers = ["pid"] if args.short else ["rbfsmeso-corrected", "pid"]

    singles = {c: single_run(c, duration) for c in controllers}
    targets = {c: measure(c, n_target, duration, 2) for c in controllers}
    main_ctrl = controllers[0]
    scaling_n = [targets[main_ctrl] if n == n_target else measure(main_ctrl, n, duration, 2)
                 for n in ns]
    scaling_w = [measure(main_ctrl, ns[1], duration, w) for w in (1, 2)]
    limits = {"rbfsmeso-corrected": 60.0, "pid": 20.0}
    data = {
        "date": datetime.now(UTC).isoformat(timespec="seconds"),
        "mode": "short" if args.short else "full",
        "machine": {
            "platform": platform.platform(),
            "cpu_count": os.cpu_count(),
            "python": platform.python_version(),
            "numpy": np.__version__,
            "ehopt": ehopt.__version__,
            "note": "shared machine: see load_before / load_after of each measurement",
        },
        "scenario": SCENARIO,
        "spread": f"{SPREAD} uniform on {', '.join(SpreadSet.uniform(SPREAD).parameters)}",
        "single_run": singles,
        "targets": {
            c: {**targets[c], "target_s": limits[c] if not args.short else None,
                "speedup_vs_single_run": singles[c]["wall_s"] * targets[c]["n"]
                / targets[c]["wall_s"],
                "cpu_speedup_vs_single_run": singles[c]["wall_s"] / targets[c]["cpu_per_run_s"]}
            for c in controllers
        },
        "scaling_n": scaling_n,
        "scaling_workers": scaling_w,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out / "montecarlo_benchmark.json", json.dumps(data, indent=2) + "\n")
    lines = [
        f"Monte Carlo benchmark ({data['mode']}, {data['date']}, {os.cpu_count()} cores, shared)",
        "",
        "| controller | N | duration [s] | workers | wall [s] | CPU [s] | wall/run [ms] | "
        "load before/after | target [s] |",
        "|---|---:|---:|---:|---:|---:|---:|---|---:|",
    ]
    rows = [targets[c] for c in controllers] + scaling_n + scaling_w
    for r in rows:
        tgt = limits.get(r["controller"]) if (r["n"] == 1000 and not args.short) else None
        lines.append(
            f"| {r['controller']} | {r['n']} | {r['duration_s']:g} | {r['workers']} | "
            f"{r['wall_s']:.3g} | {r['cpu_s']:.3g} | {1e3 * r['wall_per_run_s']:.3g} | "
            f"{r['load_before']:.1f} / {r['load_after']:.1f} | {tgt or '-'} |"
        )
    lines.append("")
    for c in controllers:
        t = data["targets"][c]
        lines.append(
            f"{c}: one Simulator run {singles[c]['wall_s']:.3g} s; batched {t['n']} runs "
            f"{t['speedup_vs_single_run']:.3g}x faster in wall time, "
            f"{t['cpu_speedup_vs_single_run']:.3g}x in CPU time per run."
        )
    text = "\n".join(lines) + "\n"
    atomic_write_text(args.out / "montecarlo_benchmark.md", text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
