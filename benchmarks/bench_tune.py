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

``--robust`` (issue 13 points 7 and 9, through ``ehopt.tune.Problem``): robust tunes on the spread
rig, their validation, and the nominal-tuned and PID rows on the same unseen plants. The headline
requests of docs/tuning.md, as benchmark runs::

    python benchmarks/bench_tune.py --robust --laws rbfsmeso-corrected --bounds 2e-3 \
        --certified-bound 5e-3 --input-limit 0.95 --loop-bandwidth 0.25 \
        --start studies/robust_start_gains.toml --samples 64 --rounds 5 --skip-compare --out DIR
    python benchmarks/bench_tune.py --robust --laws rbfsmeso-adaptive --bounds 1e-3 \
        --input-limit 0.95 --loop-bandwidth 0.25 --start studies/robust_adaptive_gains.toml \
        --samples 64 --rounds 5 --skip-compare --out DIR

(``--loop-bandwidth 0.25`` of the slowest valve of the set, 80 Hz, is ``ehopt tune
--valve-bandwidth 40``; the adaptive law is run without a certificate.)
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


SPREAD = {"valve_bandwidth": 0.2, "noise_position": 0.5, "noise_pressure": 0.5}
"""Issue 13 point 9: 20 % on the seven default plant parameters (``SpreadSet.uniform(0.2)``),
20 % on the valve bandwidth, 50 % on both noise levels."""


def robust_spreads(relative: float = 0.2):
    from ehopt.robust.spreads import SpreadSet

    return SpreadSet.uniform(relative).merged(SpreadSet.from_dict(SPREAD))


def _figures(results, bound: float) -> dict:
    """Per scenario, the table's figures of a list of MonteCarloResult (same plants)."""
    out = {}
    for r in results:
        q = r.quantiles()
        e = q["max_abs_error_m"]
        out[r.spec.scenario.name] = {
            "median_m": e["median"], "p95_m": e["p95"], "p99_m": e["p99"], "max_m": e["max"],
            "failed": len(r.failed()), "activity_median_V_s": q["rms_du_dt"]["median"],
            "activity_p95_V_s": q["rms_du_dt"]["p95"],
            "nominal_max_abs_error_m": (r.nominal or {}).get("max_abs_error_m"),
            "nominal_activity_V_s": (r.nominal or {}).get("rms_du_dt"),
            "p99_within_bound": bool(e["p99"] <= bound), "wall_s": r.info["wall_s"]}
    return out


def robust_bench(args) -> dict:
    """Issue 13 points 7 and 9: robust tunes (lmi, API), then nominal-tuned, robust-tuned and
    PID gains on the same unseen plants (the validation's seed)."""
    from ehopt.controllers import get_controller
    from ehopt.tune import (
        CertifiedBound,
        InputLimit,
        LoopBandwidth,
        MinError,
        Problem,
        TrackingError,
    )
    from ehopt.tune.robust import PlantRunner, Uncertainty, validation_seed

    short = args.short
    laws = (args.laws or ("rbfsmeso-corrected" if short
                          else "rbfsmeso-corrected,rbfsmeso-adaptive")).split(",")
    spreads = robust_spreads()
    bounds = [float(b) for b in (args.bounds or ("5e-3" if short else "5e-4,1e-3,2e-3")
                                 ).split(",")]
    kw = dict(params="rig", spreads=spreads, objective=MinError(),
              samples=16 if short else args.samples, validate=16 if short else args.validate,
              rounds=2 if short else args.rounds, seed=0)
    from ehopt.controllers.gainsfile import controller_and_gains as _controller_and_gains

    if short:
        kw.update(duration=0.3, vary="k1,c_e1,mu", max_iter=1)
    start_file = None if args.start == "defaults" else (args.start or str(START))
    cert = float(args.certified_bound or (0.05 if short else 6e-3))
    report = {"mode": "short" if short else "full", "spreads": spreads.to_list(),
              "start": start_file or "defaults (automatic stabilising start)",
              "certified_bound_limit_m": cert, "laws": {}}
    clock0 = time.perf_counter()
    for law in laws:
        entry = {"tries": []}
        report["laws"][law] = entry
        # the verifier's step-1 reduction does not cover the sigma-modified adaptive law: no
        # certificate for it, the simulated constraints only
        certified = ("sigma_f2" not in get_controller(law).default_gains().names()
                     and not args.no_certificate)
        entry["certificate_required"] = certified

        def goals_for(bound, certified=certified):
            g = TrackingError(bound)
            if args.input_limit is not None:  # the 2 mm request of docs/tuning.md: 0.95
                g = g & InputLimit(args.input_limit)
            if args.loop_bandwidth is not None:  # 0.25 x the slowest valve = a 40 Hz valve's 0.5
                g = g & LoopBandwidth(args.loop_bandwidth)
            return g & CertifiedBound(max(cert, bound)) if certified else g
        for bound in ([] if args.compare_only else bounds):
            t0 = time.perf_counter()
            goals = goals_for(bound)

            def say(phase, msg, t0=t0, law=law):
                print(f"[{law} {time.perf_counter() - t0:7.1f} s] {phase}: {msg}", flush=True)

            start = None if start_file is None else _controller_and_gains(law, start_file)[1]
            res = Problem(law, goals=goals, certificate_optional=not certified, start=start,
                          **kw).solve(report=say)
            wall = time.perf_counter() - t0
            v = res.validation or {}
            entry["tries"].append({
                "bound_m": bound, "feasible": res.feasible, "binding": res.binding,
                "wall_s": wall, "phases_s": res.data["robust"]["phases_s"],
                "rounds": len(res.rounds),
                "working_set": len(res.data["robust"]["working_set"]),
                "certified_bound_m": res.certificate["certified_bound_m"],
                "validation_violations": v.get("violations"), "gains": res.gains.to_dict()})
            print(f"{law} bound {bound:g}: feasible {res.feasible} ({res.binding}), "
                  f"{wall:.1f} s", flush=True)
            if res.feasible:
                entry["robust"] = {"bound_m": bound, "result": res.data, "gains": res.gains,
                                   "validation_results": res.outcome.validation.results}
                break
        if args.compare_only:  # the comparison rows alone, at the first bound (another run of
            entry["robust"] = {"bound_m": bounds[0]}  # the benchmark has the robust row)
            start = None if start_file is None else _controller_and_gains(law, start_file)[1]
        if "robust" not in entry or args.skip_compare:
            if "robust" in entry and "validation_results" in entry["robust"]:
                bound = entry["robust"]["bound_m"]
                entry["table"] = {"robust-tuned": _figures(
                    entry["robust"].pop("validation_results", None), bound)}
                entry["robust"].pop("gains", None)
                entry["robust"]["gains"] = entry["tries"][-1]["gains"]
            continue
        bound = entry["robust"]["bound_m"]
        # the same unseen plants for every gain set: the validation's seed and spreads
        nominal = Problem(law, goals=goals_for(bound), certificate_optional=not certified,
                          start=start, **{k: v for k, v in kw.items()
                             if k not in ("spreads", "samples", "validate", "rounds", "seed")}
                          ).solve()
        entry["nominal_tuned"] = {"feasible": nominal.feasible, "binding": nominal.binding,
                                  "gains": nominal.gains.to_dict()}
        prob = Problem(law, goals=TrackingError(bound), certificate_optional=True,
                       **kw).tuning_problem()
        unc = Uncertainty(spreads, samples=8, validate=kw["validate"])
        seed, n = validation_seed(0), kw["validate"]
        # the robust-tuned: the validation itself (same seed, spreads and kernel)
        rows = ({} if args.compare_only else
                {"robust-tuned": _figures(entry["robust"]["validation_results"], bound)})
        todo = [("nominal-tuned", law, nominal.gains)]
        if not args.skip_pid:
            todo.append(("pid", "pid", get_controller("pid").default_gains()))
        for label, ctrl, gains in todo:
            pb = prob if ctrl == law else _pid_problem(prob)
            rows[label] = _figures(PlantRunner(pb, unc).montecarlo(gains, n, seed), bound)
        entry["robust"].pop("validation_results", None)
        entry["table"] = rows
        entry["robust"] = {k: v for k, v in entry["robust"].items() if k != "gains"}
        if entry["tries"]:
            entry["robust"]["gains"] = entry["tries"][-1]["gains"]
    for entry in report["laws"].values():
        robust_targets(entry)
    report["wall_s"] = time.perf_counter() - clock0
    report["table_md"] = table_md(report)
    return report


def robust_targets(entry: dict, pid_rows: dict | None = None) -> dict | None:
    """Issue 13 point 9's targets of one law's entry, into ``entry["targets"]``: from its
    robust-tuned rows (zero failures, 99 % <= the bound, the 0.5 mm goal), its PID rows or
    ``pid_rows`` (another run's, on the same plants: 95 % at high speed >= 5x below the PID's),
    its feasible try's wall time (< 10 min). A target whose data the entry lacks is ``None``
    (e.g. ``--skip-compare`` has no PID row), never a guess."""
    rows = entry.get("table", {})
    robust = rows.get("robust-tuned")
    if not robust:
        return None
    bound = next((r["bound_m"] for r in reversed(entry.get("tries", [])) if r["feasible"]),
                 (entry.get("robust") or {}).get("bound_m"))
    pid = rows.get("pid") or pid_rows or {}
    hs = "high-speed"
    ratio = (pid[hs]["p95_m"] / robust[hs]["p95_m"]) if hs in pid and hs in robust else None
    entry["p95_high_speed_ratio_pid_over_robust"] = ratio
    feasible_try = next((r for r in reversed(entry.get("tries", [])) if r["feasible"]), None)
    entry["targets"] = {
        "zero_failures": all(r["failed"] == 0 for r in robust.values()),
        "p99_within_bound": all(r["p99_within_bound"] for r in robust.values()),
        "p95_high_speed_5x_below_pid": None if ratio is None else bool(ratio >= 5),
        "robust_tune_under_10_min": (None if feasible_try is None
                                     else bool(feasible_try["wall_s"] < 600)),
        "goal_bound_0_5_mm": None if bound is None else bool(bound <= 5e-4)}
    return entry["targets"]


def _pid_problem(prob):
    from dataclasses import replace

    return replace(prob, controller="pid")


def table_md(report: dict) -> str:
    """The README table: nominal-tuned vs robust-tuned vs PID on the same unseen plants."""
    lines = ["| law | gains | scenario | median [mm] | 95 % [mm] | 99 % [mm] | max [mm] | failed | "
             "activity median [V/s] | nominal plant max abs e1 [mm] | nominal plant activity "
             "[V/s] |", "|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for law, e in report["laws"].items():
        for label, per in e.get("table", {}).items():
            for scen, r in per.items():
                lines.append(
                    f"| {law if label != 'pid' else 'pid'} | {label} | {scen} | "
                    f"{1e3 * r['median_m']:.4g} | {1e3 * r['p95_m']:.4g} | "
                    f"{1e3 * r['p99_m']:.4g} | {1e3 * r['max_m']:.4g} | {r['failed']} | "
                    f"{r['activity_median_V_s']:.4g} | "
                    f"{1e3 * (r['nominal_max_abs_error_m'] or float('nan')):.4g} | "
                    f"{r['nominal_activity_V_s'] or float('nan'):.4g} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--short", action="store_true")
    ap.add_argument("--robust", action="store_true",
                    help="issue 13: robust tunes on the spread rig, validation, the table")
    ap.add_argument("--laws", help="robust: comma-separated controllers")
    ap.add_argument("--bounds", help="robust: bounds [m] tried in order until one is feasible")
    ap.add_argument("--certified-bound", type=float, help="robust: certified-bound limit [m]")
    ap.add_argument("--samples", type=int, default=128, help="robust: plants per analysis")
    ap.add_argument("--rounds", type=int, default=6, help="robust: outer rounds at most")
    ap.add_argument("--validate", type=int, default=1000, help="robust: unseen plants")
    ap.add_argument("--start", help="robust: start gains file, or 'defaults' (the automatic "
                    "stabilising start); default studies/rig_start_gains.toml")
    ap.add_argument("--input-limit", type=float, help="robust: InputLimit fraction (0.8)")
    ap.add_argument("--loop-bandwidth", type=float,
                    help="robust: LoopBandwidth fraction of the slowest valve (0.5)")
    ap.add_argument("--no-certificate", action="store_true",
                    help="robust: the simulated constraints only (no certified-bound "
                         "constraint, no certificate computed)")
    ap.add_argument("--skip-compare", action="store_true",
                    help="robust: the robust tune and its validation only")
    ap.add_argument("--compare-only", action="store_true",
                    help="robust: only the nominal-tuned and PID rows at the first bound")
    ap.add_argument("--skip-pid", action="store_true", help="robust: no PID row (another run "
                    "of the benchmark has it: same plants)")
    ap.add_argument("--merge", nargs="+", type=Path, metavar="JSON",
                    help="robust: write the table of several bench_tune_robust.json (one per "
                         "law) into --out")
    ap.add_argument("--bound", type=float, default=None, help="E_max [m] (rig: 6e-3)")
    ap.add_argument("--methods", default=None, help="comma-separated subset of lmi,nlp")
    ap.add_argument("--repeat", type=int, default=1,
                    help="runs per method; the fastest is reported, all are listed")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    if args.robust or args.merge:
        from ehopt.outputs import dumps_json

        if args.merge:
            rep = {"laws": {}, "merged_from": [str(p) for p in args.merge]}
            for path in args.merge:  # the rows of one law may come from several runs
                for law, e in json.loads(path.read_text())["laws"].items():
                    mine = rep["laws"].setdefault(law, {"runs": []})
                    mine["runs"].append({k: v for k, v in e.items() if k != "table"})
                    mine.setdefault("table", {}).update(e.get("table", {}))
                    mine.setdefault("tries", []).extend(e.get("tries", []))
            pid = next((e["table"]["pid"] for e in rep["laws"].values()
                        if "pid" in e.get("table", {})), None)  # the same plants for every law
            for e in rep["laws"].values():
                robust_targets(e, pid)
            rep["table_md"] = table_md(rep)
        else:
            rep = robust_bench(args)
        atomic_write_text(args.out / "bench_tune_robust.json", dumps_json(rep, indent=2) + "\n")
        atomic_write_text(args.out / "bench_tune_robust.md", rep["table_md"])
        print(rep["table_md"])
        for law, e in rep["laws"].items():
            if e.get("targets") is not None:  # None: a target this run has no data for
                print(f"{law} targets: {e['targets']}")
        return 0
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
