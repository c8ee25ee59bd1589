"""Targets of issue 15 point 8: ``ehopt identify`` on a 20 s closed-loop rig log.

The truth is the rig preset with the seven default spread parameters and the valve's bandwidth
and damping moved by seeded factors in [0.85, 1.15] (:func:`ehopt.identify.truth.moved_params`).
Two logs are written by the real ``ehopt simulate --out`` (PID, 1 kHz output, the rig's noise,
2 kHz sampled controller): the high-speed scenario (the fit log) and the low-speed scenario with
another noise seed (the validation log). Then:

* the fit, as the real command (``python -m ehopt.cli identify LOG --params rig --out DIR``) in
  a subprocess timed from outside (wall and CPU time: the machine is shared); the first run of a
  structure compiles two small libraries into the cache (reported), the timed runs are the
  later ones;
* targets: valve gain (``spool_gain``), leakage and bulk modulus within 2 % of the truth; all
  seven within 3 reported standard deviations; wall time under 60 s;
* the identified ``params.toml`` on the validation log (:func:`ehopt.identify.predict`):
  position residual RMS within 2x the noise RMS (position re-anchored at each segment, as in the
  fit; one trajectory over the whole log reported beside it).

Usage::

    python benchmarks/bench_identify.py --out DIR [--short] [--repeat N] [--seed K]

``--short`` (the test): 2 s logs, one run; the targets are reported, not required.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

from ehopt.identify import load_log, predict
from ehopt.identify.truth import moved_params
from ehopt.outputs import write_json
from ehopt.records import atomic_write_text, toml_dumps
from ehopt.rig import load_params

SEVEN = ("bulk_modulus", "leakage", "mass", "viscous_damping", "friction_amplitude",
         "spool_gain", "supply_pressure")
TWO_PERCENT = ("spool_gain", "leakage", "bulk_modulus")


def _ehopt(args: list[str]) -> tuple[float, float, subprocess.CompletedProcess]:
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "ehopt.cli", *args], capture_output=True,
                          text=True)
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        raise SystemExit(f"ehopt {' '.join(args)} exited {proc.returncode}: {proc.stderr}")
    return wall, (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime), proc


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--short", action="store_true")
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--seed", type=int, default=15)
    a = ap.parse_args(argv)
    out = a.out
    out.mkdir(parents=True, exist_ok=True)
    duration = 2.0 if a.short else 20.0
    start = load_params("rig")
    truth, factors = moved_params(start, a.seed, 0.15)
    for name, seed in (("truth.toml", 3), ("truth-validation.toml", 4)):
        atomic_write_text(out / name, toml_dumps({"plant": truth.plant.to_dict(),
                                                  "rig": truth.rig.replace(seed=seed).to_dict()}))
    dur = ["--duration", f"{duration:g}"]
    _ehopt(["simulate", "--params", str(out / "truth.toml"), "--scenario", "high-speed", *dur,
            "--out", str(out / "log-fit")])
    _ehopt(["simulate", "--params", str(out / "truth-validation.toml"), "--scenario",
            "low-speed", *dur, "--out", str(out / "log-validation")])
    fit_log = out / "log-fit" / "pid-high-speed.csv"
    runs = []
    for _ in range(1 if a.short else max(1, a.repeat) + 1):
        wall, cpu, _ = _ehopt(["identify", str(fit_log), "--params", "rig", "--out",
                               str(out / "identified")])
        data = json.loads((out / "identified" / "identify.json").read_text())
        runs.append({"wall_s": wall, "cpu_s": cpu, "compile_s": data["solver"]["compile_s"],
                     "own_wall_s": data["wall_s"], "iterations": data["solver"]["iterations"],
                     "load_average": os.getloadavg()[0]})
    timed = runs[1:] if len(runs) > 1 else runs
    best = min(timed, key=lambda r: r["wall_s"])
    data = json.loads((out / "identified" / "identify.json").read_text())
    true_values = {**truth.plant.to_dict(), **truth.rig.to_dict()}
    rows = {}
    for name, e in data["estimates"].items():
        t = true_values[name]
        rows[name] = {"truth": t, "estimate": e["value"], "std": e["std"],
                      "relative_error": e["value"] / t - 1.0,
                      "error_sigma": (e["value"] - t) / e["std"]}
    identified = load_params(out / "identified" / "params.toml")
    val = load_log(out / "log-validation" / "pid-low-speed.csv", start.plant,
                   start.rig.valve_bandwidth)
    t0 = time.perf_counter()
    pred = predict(val, identified, data["noise"])
    pred_all = predict(val, identified, data["noise"], continuity="all")
    predict_s = time.perf_counter() - t0
    targets = {
        "two_percent": {n: abs(rows[n]["relative_error"]) <= 0.02 for n in TWO_PERCENT},
        "seven_within_3_sigma": {n: abs(rows[n]["error_sigma"]) <= 3 for n in SEVEN},
        "under_60_s": best["wall_s"] < 60.0,
        "validation_within_2x_noise": pred.ratio["y"] <= 2.0,
    }
    met = (all(targets["two_percent"].values()) and all(targets["seven_within_3_sigma"].values())
           and targets["under_60_s"] and targets["validation_within_2x_noise"])
    summary = {"short": a.short, "duration_s": duration, "seed": a.seed, "factors": factors,
               "estimates": rows, "noise": data["noise"], "warnings": data["warnings"],
               "runs": runs, "best": best, "targets": targets, "all_targets_met": met,
               "validation": {"segments": {"rms": pred.rms, "ratio": pred.ratio},
                              "one_trajectory": {"rms": pred_all.rms, "ratio": pred_all.ratio},
                              "predict_s": predict_s}}
    write_json(out / "bench_identify.json", summary)
    md = _markdown(summary)
    atomic_write_text(out / "bench_identify.md", md)
    print(md)
    return 0


def _markdown(s: dict) -> str:
    lines = [f"# bench_identify ({s['duration_s']:g} s rig log, seed {s['seed']})", "",
             "| field | truth | estimate | std | rel. error | error / std |",
             "|---|---:|---:|---:|---:|---:|"]
    for name, r in s["estimates"].items():
        lines.append(f"| {name} | {r['truth']:.5g} | {r['estimate']:.5g} | {r['std']:.3g} | "
                     f"{100 * r['relative_error']:+.3f} % | {r['error_sigma']:+.2f} |")
    b = s["best"]
    v = s["validation"]
    lines += ["", f"Fit: {b['wall_s']:.3g} s wall, {b['cpu_s']:.3g} s CPU (load average "
              f"{b['load_average']:.2g} on 2 cores), {b['iterations']} IPOPT iterations; runs: "
              + ", ".join(f"{r['wall_s']:.3g} s (compile {r['compile_s']:.3g} s)"
                          for r in s["runs"]) + ".",
              f"Validation (low-speed log, other noise seed): y residual RMS "
              f"{1e6 * v['segments']['rms']['y']:.3g} um = {v['segments']['ratio']['y']:.3g}x "
              f"the noise (re-anchored per segment); one trajectory "
              f"{1e6 * v['one_trajectory']['rms']['y']:.3g} um = "
              f"{v['one_trajectory']['ratio']['y']:.3g}x.",
              f"Targets: {json.dumps(s['targets'])}; all met: {s['all_targets_met']}.", ""]
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
