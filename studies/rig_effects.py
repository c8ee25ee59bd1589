"""Which rig effects explain the paper's rig results? Tracking error against valve bandwidth,
sensor noise and sample rate, and error quantiles under a 20 % plant spread.

Usage::

    python studies/rig_effects.py --out DIR [--n N] [--short]

The paper's rig measured max |e| = 1.181 mm (PID) and 0.4567 mm (RBFSMESO) at low speed and
3.045 / 1.033 mm at high speed, against 0.42 / 0.006 and 2.8 / 0.0087 mm in its simulation. This
study puts each effect of the rig-like plant (:mod:`ehopt.rig`, ``docs/rig.md``) alone on the
ideal loop, then all of them (the ``rig`` preset), for the PID, ``rbfsmeso-corrected`` and
``rbfsmeso-adaptive`` with their default gains, both scenarios, 20 s:

* valve bandwidth: second-order spool, 200 / 100 / 50 / 25 Hz (damping 0.7);
* sensor noise: the preset's levels (1 um, 0.05 MPa RMS) and ten times them, sampled at every
  integration step;
* sample rate of the controller (ZOH): 10 / 2 / 1 kHz;
* the ESO's velocity instead of the measured one;
* the preset (100 Hz valve, noise, 2 kHz, ESO velocity).

Then the error quantiles (median, 95 %, max) of each controller on the ideal plant under a
uniform 20 % spread of the seven default parameters (``ehopt.robust``, batched, ``--n`` samples),
and on the rig preset with a 20 % spread of the valve bandwidth and noise levels on top
(``--n-rig`` samples, batched with the rig kernel, each with its own noise seed). ``--tuned FILE``
adds a row for ``rbfsmeso-corrected`` with gains from ``ehopt tune`` (its ``DIR/gains.toml``),
e.g. ``ehopt tune --controller rbfsmeso-corrected --bound 6e-3 --method lmi --params rig
--gains studies/rig_start_gains.toml --out DIR``.

Writes ``rig_effects.json``, ``rig_effects.md`` and ``rig_effects.png``.
``--short``: PID only, low speed, 1 s, the valve and the sampling at one value each, 8 samples
(for the tests).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from ehopt import PlantParams, Simulator, load_scenario
from ehopt.controllers import get_controller
from ehopt.plotting import plt, save_figure
from ehopt.records import atomic_write_text
from ehopt.rig import RigParams, load_params
from ehopt.robust.montecarlo import MonteCarloSpec, run_montecarlo
from ehopt.robust.spreads import SpreadSet

PAPER_RIG = {("pid", "low-speed"): 1.181e-3, ("rbfsmeso", "low-speed"): 0.4567e-3,
             ("pid", "high-speed"): 3.045e-3, ("rbfsmeso", "high-speed"): 1.033e-3}
"""The paper's rig results, max |e| [m] (its section 4)."""


def effects(short: bool) -> list[tuple[str, str, float, RigParams]]:
    """(effect, label, x value for the plot, rig) for every configuration."""
    ideal = RigParams()
    out = [("ideal", "ideal", 0.0, ideal)]
    bands = [100.0] if short else [200.0, 100.0, 50.0, 25.0]
    out += [("valve", f"valve {b:g} Hz", b, ideal.replace(valve_order=2, valve_bandwidth=b))
            for b in bands]
    levels = [] if short else [1.0, 10.0]
    out += [("noise", f"noise x{k:g}", k, ideal.replace(noise_position=1e-6 * k,
                                                        noise_pressure=5e4 * k))
            for k in levels]
    rates = [2000.0] if short else [10000.0, 2000.0, 1000.0]
    out += [("sampling", f"ZOH {r:g} Hz", r, ideal.replace(sample_rate=r)) for r in rates]
    if not short:
        out.append(("velocity", "ESO velocity", 0.0, ideal.replace(velocity="eso")))
        out.append(("preset", "rig preset", 0.0, load_params("rig").rig))
    return out


_SIMS: dict = {}


def _resolve(label: str, tuned: dict) -> tuple[str, object]:
    """(registered controller name, gains) of a row label (``tuned``: the ``--tuned`` gains)."""
    if label == "tuned":
        return tuned["controller"], tuned["gains"]
    return label, get_controller(label).default_gains()


def run_one(label: str, scenario, rig: RigParams, duration, tuned: dict) -> dict:
    controller, gains = _resolve(label, tuned)
    ctrl = get_controller(controller)
    key = (controller, rig.structure(), rig.is_ideal)
    if key not in _SIMS:
        _SIMS[key] = Simulator(ctrl, dt=ctrl.recommended_dt, rig=rig)
    r = _SIMS[key].run(PlantParams(), gains, scenario, duration=duration, rig=rig)
    return {"max_abs_error_m": r.metrics["max_abs_error_m"], "status": r.status,
            "message": r.message, "wall_s": r.info["wall_s"]}


def quantiles(label, scenario, spreads, n, duration, tuned, rig=None, nominal=None) -> dict:
    controller, gains = _resolve(label, tuned)
    spec = MonteCarloSpec(controller, gains, scenario, nominal or PlantParams(),
                          spreads, n, seed=0, duration=duration, batch=32, rig=rig)
    res = run_montecarlo(spec, workers=2)
    q = res.quantiles()["max_abs_error_m"]
    return {"controller": label, "scenario": scenario.name, "n": n,
            "rig": "preset" if rig is not None else "ideal",
            "nominal_m": res.nominal["max_abs_error_m"], "median_m": q["median"],
            "p95_m": q["p95"], "max_m": q["max"], "failed": len(res.failed()),
            "wall_s": res.info["wall_s"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--n", type=int, default=200, help="samples on the ideal plant")
    ap.add_argument("--n-rig", type=int, default=64, help="samples on the rig preset")
    ap.add_argument("--tuned", type=Path, metavar="FILE",
                    help="gains of rbfsmeso-corrected from `ehopt tune` (DIR/gains.toml): a row")
    ap.add_argument("--short", action="store_true")
    args = ap.parse_args(argv)
    tuned = {}
    if args.tuned is not None:
        ctrl = get_controller("rbfsmeso-corrected")
        tuned = {"controller": ctrl.name, "file": str(args.tuned),
                 "gains": ctrl.gains_type.from_toml(args.tuned, defaults=ctrl.default_gains())}
    start = time.perf_counter()
    duration = 1.0 if args.short else None
    controllers = ["pid"] if args.short else ["pid", "rbfsmeso-corrected", "rbfsmeso-adaptive"]
    if tuned:
        controllers.append("tuned")
    scen_names = ["low-speed"] if args.short else ["low-speed", "high-speed"]
    scenarios = {s: load_scenario(s) for s in scen_names}
    rows = []
    for effect, label, x, rig in effects(args.short):
        for c in controllers:
            for s, sc in scenarios.items():
                rows.append({"effect": effect, "label": label, "x": x, "controller": c,
                             "scenario": s, **run_one(c, sc, rig, duration, tuned)})
    n = 8 if args.short else args.n
    n_rig = 2 if args.short else args.n_rig
    spread = SpreadSet.uniform(0.2)
    rig_spread = spread.merged(SpreadSet.from_dict(
        {"valve_bandwidth": 0.2, "noise_position": 0.2, "noise_pressure": 0.2}))
    preset = load_params("rig")
    qrows = []
    for c in controllers:
        for sc in scenarios.values():
            qrows.append(quantiles(c, sc, spread, n, duration, tuned))
            qrows.append(quantiles(c, sc, rig_spread, n_rig, duration, tuned, rig=preset.rig,
                                   nominal=preset.plant))
    data = {"short": args.short, "duration_s": duration or 20.0,
            "paper_rig_m": {f"{c}/{s}": v for (c, s), v in PAPER_RIG.items()},
            "effects": rows, "spread_quantiles": qrows, "wall_s": time.perf_counter() - start,
            "tuned_gains": ({"file": tuned["file"], "gains": tuned["gains"].to_dict()}
                            if tuned else None)}
    args.out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out / "rig_effects.json", json.dumps(data, indent=2) + "\n")

    head = "| effect | " + " | ".join(f"{c} {s} [mm]" for c in controllers for s in scen_names)
    lines = [head + " |", "|---|" + "---:|" * (len(controllers) * len(scen_names))]
    for label in dict.fromkeys(r["label"] for r in rows):
        cells = []
        for c in controllers:
            for s in scen_names:
                r = next(r for r in rows if r["label"] == label and r["controller"] == c
                         and r["scenario"] == s)
                v = f"{1e3 * r['max_abs_error_m']:.4g}"
                cells.append(v if r["status"] == "ok" else f"failed ({v})")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    lines.append("| **paper's rig** | " + " | ".join(
        f"{1e3 * PAPER_RIG[('pid' if c == 'pid' else 'rbfsmeso', s)]:.4g}"
        for c in controllers for s in scen_names) + " |")
    lines += ["", "| controller | scenario | plant | n | nominal [mm] | median [mm] | 95 % [mm] | "
              "max [mm] | failed |", "|---|---|---|---:|---:|---:|---:|---:|---:|"]
    for q in qrows:
        lines.append(f"| {q['controller']} | {q['scenario']} | {q['rig']} | {q['n']} | "
                     f"{1e3 * q['nominal_m']:.4g} | {1e3 * q['median_m']:.4g} | "
                     f"{1e3 * q['p95_m']:.4g} | {1e3 * q['max_m']:.4g} | {q['failed']} |")
    text = "\n".join(lines) + "\n"
    atomic_write_text(args.out / "rig_effects.md", text)

    kinds = [k for k in ("valve", "noise", "sampling") if any(r["effect"] == k for r in rows)]
    fig, axes = plt.subplots(len(scen_names), len(kinds), figsize=(4 * len(kinds),
                                                                    3.2 * len(scen_names)),
                             squeeze=False)
    xlabels = {"valve": "valve bandwidth [Hz]", "noise": "noise / preset level",
               "sampling": "controller sample rate [Hz]"}
    for i, s in enumerate(scen_names):
        for j, k in enumerate(kinds):
            ax = axes[i, j]
            for c in controllers:
                pts = sorted((r["x"], r["max_abs_error_m"]) for r in rows
                             if r["effect"] == k and r["controller"] == c and r["scenario"] == s)
                ideal = next(r["max_abs_error_m"] for r in rows if r["effect"] == "ideal"
                             and r["controller"] == c and r["scenario"] == s)
                line, = ax.loglog([p[0] for p in pts], [1e3 * p[1] for p in pts], "o-", label=c)
                ax.axhline(1e3 * ideal, color=line.get_color(), ls=":", lw=0.8)
            for key, ls in (("pid", "--"), ("rbfsmeso", "-.")):
                ax.axhline(1e3 * PAPER_RIG[(key, s)], color="k", ls=ls, lw=0.8,
                           label=f"paper's rig ({key})")
            ax.set_xlabel(xlabels[k])
            ax.set_ylabel("max |e| [mm]")
            ax.set_title(s, fontsize=9)
            ax.grid(alpha=0.3, which="both")
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, args.out / "rig_effects.png")
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
