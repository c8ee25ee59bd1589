"""Targets of issue 8 point 6: ``ehopt tune`` on the rig preset, both scenarios, both methods.

(i)  at the simulated max error of the hand-chosen defaults, >= 2x less control activity, or at
     their activity >= 2x smaller max error;
(ii) every returned gain set has its certified bound <= --bound;
(iii) wall time of the command (under 5 min with nlp, under 10 s with lmi on the 2-core machine).

Each method runs as the real command (``python -m ehopt.cli tune ...``) in a subprocess, timed
from outside. The first nlp run of a structure compiles its NLP into the cache (``compile_s`` in
tuning.json; later runs pay nothing). The defaults are simulated on the same plant.

Usage::

    python benchmarks/bench_tune.py --out DIR [--short] [--methods lmi,nlp] [--repeat N]

``--repeat N`` runs each command N times and reports the fastest (all are in the JSON), with
its CPU time: on the shared machine, wall time over CPU time says how loaded it was.

``--short`` (the test): the ideal plant, 0.5 s, lmi only, 1 iteration.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

from ehopt import Simulator, load_scenario
from ehopt.records import atomic_write_text
from ehopt.rig import load_params

START = Path(__file__).resolve().parent.parent / "studies" / "rig_start_gains.toml"
CTRL = "rbfsmeso-corrected"


def run_tune(method: str, bound: float, out: Path, extra: list[str], repeat: int = 1) -> dict:
    """The command ``repeat`` times: wall time from outside and the child's CPU time (user +
    system, from the OS), whose ratio shows how much of a core the shared machine gave it."""
    cmd = [sys.executable, "-m", "ehopt.cli", "tune", "--controller", CTRL, "--bound", str(bound),
           "--method", method, "--out", str(out), *extra]
    walls, cpus, owns = [], [], []
    for _ in range(repeat):
        r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True)
        walls.append(time.perf_counter() - t0)
        r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpus.append(r1.ru_utime - r0.ru_utime + r1.ru_stime - r0.ru_stime)
        data = (json.loads((out / "tuning.json").read_text())
                if (out / "tuning.json").exists() else {})
        owns.append(data.get("wall_s"))
    k = int(min(range(repeat), key=walls.__getitem__))
    return {"method": method, "exit": proc.returncode, "command_wall_s": walls[k],
            "command_cpu_s": cpus[k], "cpu_share": cpus[k] / walls[k],
            "command_wall_s_all": walls, "command_cpu_s_all": cpus, "own_wall_s": owns[k],
            "stderr": proc.stderr.strip().splitlines()[-1:] if proc.returncode else [],
            "result": data}


def defaults_on(params: str | None, duration: float | None) -> dict:
    p = load_params(params)
    sim = Simulator(CTRL, dt=1e-4, rig=None if p.rig.is_ideal else p.rig)
    g = sim.loop.controller.default_gains()
    out = {}
    for name in ("low-speed", "high-speed"):
        kw = {} if p.rig.is_ideal else {"rig": p.rig}
        r = sim.run(p.plant, g, load_scenario(name), duration=duration, **kw)
        out[name] = {"max_abs_error_m": r.metrics["max_abs_error_m"],
                     "activity": r.metrics["rms_du_dt"], "max_abs_u": r.metrics["max_abs_u"]}
    return out


def targets(defaults: dict, res: dict, bound: float) -> dict:
    """Target (i) per scenario and (ii) from a tuning.json."""
    out = {}
    scen = res.get("scenarios", {})
    for name, d in defaults.items():
        a = scen.get(name, {}).get("after")
        if a is None:
            continue
        less_activity = (a["max_abs_error_m"] <= d["max_abs_error_m"]
                         and d["activity"] >= 2 * a["activity"])
        less_error = (a["activity"] <= d["activity"]
                      and d["max_abs_error_m"] >= 2 * a["max_abs_error_m"])
        out[name] = {"activity_ratio": d["activity"] / a["activity"],
                     "error_ratio": d["max_abs_error_m"] / a["max_abs_error_m"],
                     "target_i": bool(less_activity or less_error)}
    cb = res.get("certified_bound_m")
    out["target_ii"] = bool(res.get("feasible") and cb is not None and cb <= bound)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--short", action="store_true")
    ap.add_argument("--bound", type=float, default=None, help="E_max [m] (rig: 6e-3)")
    ap.add_argument("--methods", default=None, help="comma-separated subset of lmi,nlp")
    ap.add_argument("--repeat", type=int, default=1,
                    help="runs per method; the fastest is reported, all are listed")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    if args.short:
        params, bound, duration = None, args.bound or 3e-5, 1.0
        extra = ["--duration", "0.5", "--max-iter", "1", "--vary", "k1,c_e1,mu"]
        runs = [("lmi", "lmi")]
    else:
        params, bound, duration = "rig", args.bound or 6e-3, None
        extra = ["--params", "rig", "--gains", str(START)]
        runs = [("lmi", "lmi"), ("nlp", "nlp")]
    if args.methods:
        runs = [(m, m) for m in args.methods.split(",")]
    defaults = defaults_on(params, duration)
    report = {"bound_m": bound, "params": params or "ideal", "defaults": defaults, "runs": []}
    for method, label in runs:
        r = run_tune(method, bound, args.out / label, extra, args.repeat)
        r["label"] = label
        r["targets"] = targets(defaults, r["result"], bound)
        report["runs"].append(r)
        own = r["own_wall_s"]
        print(f"{label}: exit {r['exit']}, {r['command_wall_s']:.1f} s wall "
              f"({r['command_cpu_s']:.1f} s CPU, {100 * r['cpu_share']:.0f} % of a core; "
              f"tune's own wall_s {own if own is None else round(own, 2)}; all walls "
              + ", ".join(f"{w:.1f}" for w in r["command_wall_s_all"])
              + f"), targets {r['targets']}")
    atomic_write_text(args.out / "bench_tune.json", json.dumps(report, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
