"""Pareto fronts of the error bound against control activity, and how the best gains move.

1. For two or more sensor-noise levels of the rig preset and a list of bounds E_max, tune
   rbfsmeso-corrected for least activity with both methods; each feasible result is a point
   (simulated max |e1| and certified bound against RMS du/dt, worst scenario). The paper's gains
   and the hand-chosen defaults are simulated on the same plant and drawn as points.
2. At one bound, tune (lmi) with the valve bandwidth and, separately, the sample rate varied, and
   record the tuned gains.

Usage::

    python studies/tune_pareto.py --out DIR [--short] [--methods lmi,nlp]

``--short`` (the test): ideal plant, 0.3 s, lmi, one bound, one noise level, one iteration.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from ehopt import Simulator, load_scenario  # noqa: E402
from ehopt.controllers import CorrectedGains, RBFSMESOGains  # noqa: E402
from ehopt.plotting import save_figure  # noqa: E402
from ehopt.records import atomic_write_text, read_toml  # noqa: E402
from ehopt.rig import load_params  # noqa: E402
from ehopt.tune import Infeasible, TuningProblem, tune  # noqa: E402

CTRL = "rbfsmeso-corrected"
START = Path(__file__).resolve().parent / "rig_start_gains.toml"
SCENARIOS = ("low-speed", "high-speed")


def paper_gains() -> CorrectedGains:
    """The paper's published gains (section 3) on the corrected law's record."""
    paper = RBFSMESOGains().to_dict()
    return CorrectedGains.from_dict({k: v for k, v in paper.items()})


_SIMS: dict = {}


def simulate_point(plant, rig, gains, duration) -> dict:
    key = rig.structure() if not rig.is_ideal else "ideal"
    if key not in _SIMS:  # one compiled simulator per loop structure
        _SIMS[key] = Simulator(CTRL, dt=1e-4, rig=None if rig.is_ideal else rig)
    sim = _SIMS[key]
    err, act = 0.0, 0.0
    for s in SCENARIOS:
        kw = {} if rig.is_ideal else {"rig": rig}
        r = sim.run(plant, gains, load_scenario(s), duration=duration, **kw)
        err = max(err, r.metrics["max_abs_error_m"])
        act = max(act, r.metrics["rms_du_dt"])
    return {"max_abs_error_m": err, "activity": act}


def tune_point(plant, rig, start, bound, method, duration, max_iter) -> dict:
    pr = TuningProblem.create(CTRL, scenarios=SCENARIOS, bound=bound, start=start, plant=plant,
                              rig=rig, duration=duration)
    opts = {"max_iter": max_iter}
    try:
        o = tune(pr, method, solver_options=opts, outer=2)
        feasible = True
    except Infeasible as exc:
        o, feasible = exc.outcome, False
    return {"bound_m": bound, "method": method, "feasible": feasible,
            "binding": None if o.binding is None else o.binding[0],
            "max_abs_error_m": max(a.max_abs_error_m for a in o.after),
            "activity": max(a.activity for a in o.after),
            "certified_bound_m": o.certified_bound_m, "wall_s": o.wall_s,
            "gains": {n: getattr(o.gains, n) for n in pr.names}}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--short", action="store_true")
    ap.add_argument("--methods", default="lmi,nlp")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    base = load_params(None if args.short else "rig")
    if args.short:
        noise_levels, bounds, duration, methods, max_iter = [1.0], [6e-5], 0.3, ["lmi"], 1
        nlp_bounds = bounds
        start = CorrectedGains()
        sweeps = {}
    else:
        noise_levels, bounds, duration, max_iter = [0.5, 1.0], [4e-3, 6e-3, 1e-2], None, 15
        methods = args.methods.split(",")
        nlp_bounds = [6e-3, 1e-2]  # the NLP takes minutes per point: fewer points, noise x1 only
        start = CorrectedGains.from_dict(read_toml(START)["gains"])
        sweeps = {"valve_bandwidth": [50.0, 100.0, 200.0], "sample_rate": [1000.0, 2000.0,
                                                                           5000.0]}
    report = {"fronts": [], "points": {}, "sweeps": {}}
    fig, ax = plt.subplots(figsize=(7, 5))
    for level in noise_levels:
        rig = base.rig.replace(noise_position=base.rig.noise_position * level,
                               noise_pressure=base.rig.noise_pressure * level)
        label = f"noise x{level:g}"
        for name, g in (("paper", paper_gains()), ("defaults", CorrectedGains())):
            pt = simulate_point(base.plant, rig, g, duration)
            report["points"][f"{name}, {label}"] = pt
            ax.plot(pt["activity"], 1e6 * pt["max_abs_error_m"], "kx" if name == "paper" else "k+",
                    ms=9)
            ax.annotate(f"{name} ({label})", (pt["activity"], 1e6 * pt["max_abs_error_m"]),
                        fontsize=7)
        for method in methods:
            if method == "nlp" and level != 1.0 and not args.short:
                continue
            bs = nlp_bounds if method == "nlp" else bounds
            front = [tune_point(base.plant, rig, start, b, method, duration,
                                30 if method == "nlp" and not args.short else max_iter)
                     for b in bs]
            report["fronts"].append({"noise_level": level, "method": method, "points": front})
            ok = [p for p in front if p["feasible"]]
            if ok:
                ax.plot([p["activity"] for p in ok], [1e6 * p["max_abs_error_m"] for p in ok],
                        "o-" if method == "nlp" else "s--", label=f"{method}, {label}: simulated")
                ax.plot([p["activity"] for p in ok],
                        [1e6 * (p["certified_bound_m"] or math.nan) for p in ok],
                        ":", marker=".", label=f"{method}, {label}: certified")
            print(label, method, [(p["bound_m"], p["feasible"], p["binding"]) for p in front])
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("control activity: RMS du/dt, worst scenario [V/s]")
    ax.set_ylabel("max |e1| (simulated) or certified bound [um]")
    ax.set_title(f"{CTRL} on {'the ideal plant' if args.short else 'the rig preset'}")
    ax.legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, args.out / "pareto.png")
    for field, values in sweeps.items():
        rows = []
        for v in values:
            rig = base.rig.replace(**{field: v})
            rows.append({field: v, **tune_point(base.plant, rig, start, 6e-3, "lmi", duration,
                                                max_iter)})
            print(field, v, rows[-1]["feasible"], rows[-1]["gains"])
        report["sweeps"][field] = rows
    atomic_write_text(args.out / "tune_pareto.json", json.dumps(report, indent=2, default=str)
                      + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
