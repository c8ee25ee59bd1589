"""Ideal plant vs the ``rig`` preset: tracking error, control activity and run time (issue 8.1).

Usage::

    python benchmarks/bench_rig.py --out DIR [--short]

For PID and rbfsmeso-corrected (default gains), on both paper scenarios, simulates the paper's
ideal case and the ``--params rig`` preset (2nd-order 100 Hz / 0.7 valve, 1 um and 0.05 MPa RMS
noise, 2 kHz ZOH controller, ESO velocity) for 20 s (``--short``: PID only, 0.2 s) at the
controllers' recommended step (1e-4 s), and reports max |e1|, the RMS of du/dt, max |u| and the
run time (best of 3, compile excluded and reported apart). Then each effect of the preset alone
(high-speed scenario): the valve, the noise (sampled at the integration step), the 2 kHz ZOH, the
ESO velocity. Writes ``DIR/rig_benchmark.json`` and
``DIR/rig_benchmark.md`` and prints the table. Timings are ratios to read, never asserts.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
from datetime import UTC, datetime
from pathlib import Path

import ehopt
from ehopt import Simulator, load_scenario
from ehopt.records import atomic_write_text
from ehopt.rig import RigParams, load_params

CONTROLLERS = ("pid", "rbfsmeso-corrected")
SCENARIOS = ("low-speed", "high-speed")
CASES = ("ideal", "rig")
EFFECTS = {
    "valve 100 Hz / 0.7": {"valve_order": 2},
    "noise 1 um, 0.05 MPa": {"noise_position": 1e-6, "noise_pressure": 5e4},
    "ZOH 2 kHz": {"sample_rate": 2000.0},
    "ESO velocity": {"velocity": "eso"},
}
"""Each effect of the preset alone: the fields it takes from the preset (the rest ideal)."""


def _run(controller: str, scenario: str, case: str, duration: float, repeats: int) -> dict:
    params = load_params(None if case == "ideal" else "rig")
    rig = params.rig
    if case in EFFECTS:
        preset = load_params("rig").rig
        rig = RigParams(**{k: getattr(preset, k) for k in EFFECTS[case]})
    sim = Simulator(controller, dt=1e-4, rig=rig)
    gains = sim.loop.controller.default_gains()
    sc = load_scenario(scenario)
    best = math.inf
    for _ in range(repeats):
        res = sim.run(params.plant, gains, sc, duration=duration)
        best = min(best, res.info["wall_s"])
    m = res.metrics
    return {
        "controller": controller, "scenario": scenario, "case": case, "status": res.status,
        "message": res.message, "max_abs_error_m": m["max_abs_error_m"],
        "rms_error_m": m["rms_error_m"], "rms_du_dt": m["rms_du_dt"],
        "max_abs_u": m["max_abs_u"], "wall_s": best, "compile_s": sim.compile_s,
        "duration_s": float(res.t[-1]), "steps": res.info["steps"], "rig": res.info["rig"],
    }


def render_markdown(data: dict) -> str:
    """The rig table (docs/results.md): one row per controller and scenario, ideal and rig
    side by side."""
    lines = [
        f"Simulated {data['duration_s']:g} s at dt = 1e-4 s, default gains; run time best of "
        f"{data['repeats']}, compile excluded.",
        "",
        "| controller | scenario | max abs e1 ideal [um] | rig [um] | RMS du/dt ideal [V/s] "
        "| rig [V/s] | max abs u rig [V] | run ideal [s] | rig [s] | slowdown |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    by = {(r["controller"], r["scenario"], r["case"]): r for r in data["runs"]}
    for c in data["controllers"]:
        for s in SCENARIOS:
            i, r = by[(c, s, "ideal")], by[(c, s, "rig")]
            lines.append(
                f"| {c} | {s} | {1e6 * i['max_abs_error_m']:.4g} | {1e6 * r['max_abs_error_m']:.4g}"
                f" | {i['rms_du_dt']:.4g} | {r['rms_du_dt']:.4g} | {r['max_abs_u']:.3g} "
                f"| {i['wall_s']:.3g} | {r['wall_s']:.3g} | {r['wall_s'] / i['wall_s']:.2f}x |"
            )
    lines += [
        "",
        "Each effect alone (high-speed scenario; the others ideal; the noise alone is "
        "sampled at the integration step, 10 kHz):",
        "",
        "| controller | effect | max abs e1 [um] | RMS du/dt [V/s] | max abs u [V] |",
        "|---|---|---:|---:|---:|",
    ]
    for c in data["controllers"]:
        for e in EFFECTS:
            r = by[(c, "high-speed", e)]
            lines.append(f"| {c} | {e} | {1e6 * r['max_abs_error_m']:.4g} | "
                         f"{r['rms_du_dt']:.4g} | {r['max_abs_u']:.3g} |")
    return "\n".join(lines) + "\n"


def _clean(obj):
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_clean(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; see the module docstring."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True, type=Path, help="folder for the JSON and Markdown")
    parser.add_argument("--short", action="store_true",
                        help="quick mode for tests: PID only, 0.2 s, 1 run")
    args = parser.parse_args(argv)
    duration, repeats = (0.2, 1) if args.short else (20.0, 3)
    controllers = CONTROLLERS[:1] if args.short else CONTROLLERS
    runs = [_run(c, s, case, duration, repeats)
            for c in controllers for s in SCENARIOS for case in CASES]
    runs += [_run(c, "high-speed", e, duration, 1) for c in controllers for e in EFFECTS]
    data = _clean({
        "benchmark": "rig", "issue": "8, point 1",
        "date": datetime.now(UTC).isoformat(timespec="seconds"),
        "mode": "short" if args.short else "full", "duration_s": duration, "repeats": repeats,
        "controllers": list(controllers),
        "machine": {"platform": platform.platform(), "cpu_count": os.cpu_count(),
                    "python": platform.python_version(), "ehopt": ehopt.__version__},
        "runs": runs,
    })
    markdown = render_markdown(data)
    args.out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out / "rig_benchmark.json", json.dumps(data, indent=2) + "\n")
    atomic_write_text(args.out / "rig_benchmark.md", markdown)
    print(markdown)
    return 0


if __name__ == "__main__":
    sys.exit(main())
