"""Pareto fronts of the error bound against control activity, and how the best gains move.

1. For two sensor-noise levels of the rig preset and a list of bounds E_max, tune
   rbfsmeso-corrected for least activity with both methods, by **continuation**: the bounds are
   taken from the tightest to the loosest, each solved from the rig start gains *and* from the
   previous bound's result (a gain set valid at a tighter bound is valid at a looser one), and
   the better validated result kept. Every validated gain set (re-simulated on the fine grid,
   certified) is a point (certified bound and simulated max |e1| against RMS du/dt, worst
   scenario); the **non-dominated** ones in (certified bound, activity) form the front, the
   dominated ones are drawn hollow. The NLP, minutes per solve, gets two bounds at both noise
   levels, 30 iterations per outer run, and its second bound only from the first one's
   result. The paper's gains and the hand-chosen defaults are simulated on the same plant and
   drawn as points.
2. At one bound, tune (lmi) with the valve bandwidth and, separately, the sample rate varied, and
   record the tuned gains.

Usage::

    python studies/tune_pareto.py --out DIR [--short] [--methods lmi,nlp]

``--short`` (the test): ideal plant, 0.3 s, lmi, two bounds, one noise level, one iteration.
"""

from __future__ import annotations

import argparse
import json
import time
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
from ehopt.tune.formulation import Evaluator  # noqa: E402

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


_EVALUATORS: dict = {}


def tune_point(plant, rig, start, bound, method, duration, max_iter, outer=3) -> dict:
    pr = TuningProblem.create(CTRL, scenarios=SCENARIOS, bound=bound, start=start, plant=plant,
                              rig=rig, duration=duration)
    key = (rig.structure() if not rig.is_ideal else "ideal", duration)
    if key not in _EVALUATORS:  # one compiled fine-grid simulator per structure
        _EVALUATORS[key] = Evaluator(pr)
    ev = _EVALUATORS[key]
    ev.problem = pr
    try:
        o = tune(pr, method, solver_options={"max_iter": max_iter}, outer=outer, evaluator=ev)
        feasible = True
    except Infeasible as exc:
        o, feasible = exc.outcome, False
    return {"bound_m": bound, "method": method, "feasible": feasible,
            "binding": None if o.binding is None else o.binding[0],
            "max_abs_error_m": max(a.max_abs_error_m for a in o.after),
            "activity": max(a.activity for a in o.after),
            "certified_bound_m": o.certified_bound_m, "wall_s": o.wall_s,
            "outer_runs": len(o.outer),
            "gains": {n: getattr(o.gains, n) for n in pr.names}}


def continuation(plant, rig, base_start, bounds, method, duration, max_iter,
                 both_starts=True) -> list[dict]:
    """Bounds tightest first; each from the base start and from the previous result (only
    from the previous one after the first bound if not ``both_starts``)."""
    rows, prev = [], None
    outer = 3 if method == "lmi" else 2
    for b in sorted(bounds):
        tries = []
        for label, g in (("start", base_start), ("previous bound", prev)):
            if g is None or (label == "start" and prev is not None and not both_starts):
                continue
            r = tune_point(plant, rig, g, b, method, duration, max_iter, outer)
            r["from"] = label
            tries.append(r)
        ok = [r for r in tries if r["feasible"]]
        best = min(ok, key=lambda r: r["activity"]) if ok else tries[0]
        best["tries"] = [{k: r[k] for k in ("from", "feasible", "binding", "activity",
                                             "max_abs_error_m", "certified_bound_m", "wall_s")}
                         for r in tries]
        rows.append(best)
        if best["feasible"]:
            prev = base_start.replace(**best["gains"])
        print(f"  {method} bound {1e3 * b:g} mm: " + "; ".join(
            f"from {r['from']}: {'feasible' if r['feasible'] else r['binding']}, "
            f"{r['activity']:.3g} V/s, {r['wall_s']:.1f} s" for r in tries), flush=True)
    return rows


def mark_dominated(points: list[dict]) -> None:
    """``dominated``: another feasible point has no larger certified bound and no larger
    activity, and is strictly better in one of them."""
    ok = [p for p in points if p["feasible"] and p["certified_bound_m"] is not None]
    for p in points:
        p["dominated"] = None if p not in ok else any(
            q is not p and q["certified_bound_m"] <= p["certified_bound_m"]
            and q["activity"] <= p["activity"]
            and (q["certified_bound_m"] < p["certified_bound_m"] or q["activity"] < p["activity"])
            for q in ok)


def plot_fronts(report: dict, title: str):
    fig, ax = plt.subplots(figsize=(11, 5.5))
    colours = {}
    for fr in report["fronts"]:
        key = (fr["method"], fr["noise_level"])
        c = colours.setdefault(key, f"C{len(colours)}")
        mk = "s" if fr["method"] == "lmi" else "o"
        lab = f"{fr['method']}, noise x{fr['noise_level']:g}"
        ok = [p for p in fr["points"] if p["feasible"]]
        front = sorted((p for p in ok if not p["dominated"]), key=lambda p: p["activity"])
        dom = [p for p in ok if p["dominated"]]
        if front:
            ax.plot([p["activity"] for p in front], [1e3 * p["certified_bound_m"] for p in front],
                    "-", marker=mk, color=c, ms=7, label=f"{lab}: certified bound (front)")
            ax.plot([p["activity"] for p in front], [1e3 * p["max_abs_error_m"] for p in front],
                    ":", marker=mk, color=c, ms=4, mfc="white",
                    label=f"{lab}: simulated max |e1|")
        if not ok:  # say so in the legend rather than drop the series silently
            why = ", ".join(sorted({str(p["binding"]) for p in fr["points"]}))
            ax.plot([], [], ls="", marker=mk, color=c, mfc="none",
                    label=f"{lab}: no feasible result ({why})")
        if dom:
            ax.plot([p["activity"] for p in dom], [1e3 * p["certified_bound_m"] for p in dom],
                    "none", marker=mk, color=c, ms=7, mfc="none", ls="",
                    label=f"{lab}: dominated (certified)")
    for name, pt in report["points"].items():
        mk = "X" if name.startswith("paper") else "P"
        shade = "0.0" if name.endswith("x1") else "0.5"
        ax.plot(pt["activity"], 1e3 * pt["max_abs_error_m"], mk, color=shade, ms=9, ls="",
                label=f"{name}: simulated (no certificate)")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("control activity: RMS du/dt, worst scenario [V/s]")
    ax.set_ylabel("max |e1|, worst scenario [mm]")
    ax.set_title(title, fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0)
    fig.tight_layout()
    return fig


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--short", action="store_true")
    ap.add_argument("--methods", default="lmi,nlp")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    clock = time.perf_counter()
    base = load_params(None if args.short else "rig")
    if args.short:
        noise_levels, bounds, duration, methods, max_iter = [1.0], [4e-5, 6e-5], 0.3, ["lmi"], 1
        nlp_bounds, nlp_iter = bounds, 1
        start = CorrectedGains()
        sweeps = {}
    else:
        noise_levels, duration, max_iter = [0.5, 1.0], None, 30
        bounds = [3e-3, 4e-3, 6e-3, 8e-3, 1.2e-2]
        methods = args.methods.split(",")
        nlp_bounds, nlp_iter = [4e-3, 8e-3], 30  # the NLP takes minutes per solve
        start = CorrectedGains.from_dict(read_toml(START)["gains"])
        sweeps = {"valve_bandwidth": [50.0, 100.0, 200.0], "sample_rate": [1000.0, 2000.0,
                                                                           5000.0]}
    report = {"fronts": [], "points": {}, "sweeps": {}}
    for level in noise_levels:
        rig = base.rig.replace(noise_position=base.rig.noise_position * level,
                               noise_pressure=base.rig.noise_pressure * level)
        label = f"noise x{level:g}"
        for name, g in (("paper", paper_gains()), ("defaults", CorrectedGains())):
            report["points"][f"{name}, {label}"] = simulate_point(base.plant, rig, g, duration)
        for method in methods:
            print(label, method, flush=True)
            bs, it = (nlp_bounds, nlp_iter) if method == "nlp" else (bounds, max_iter)
            front = continuation(base.plant, rig, start, bs, method, duration, it,
                                 both_starts=method == "lmi")
            mark_dominated(front)
            report["fronts"].append({"noise_level": level, "method": method, "points": front})
    fig = plot_fronts(report, f"{CTRL} on {'the ideal plant' if args.short else 'the rig preset'}"
                              ": tuned for least activity under --bound (continuation)")
    save_figure(fig, args.out / "pareto.png")
    for field, values in sweeps.items():
        rows = []
        for v in values:
            rig = base.rig.replace(**{field: v})
            rows.append({field: v, **tune_point(base.plant, rig, start, 6e-3, "lmi", duration,
                                                max_iter)})
            print(field, v, rows[-1]["feasible"], rows[-1]["gains"], flush=True)
        report["sweeps"][field] = rows
    report["wall_s"] = time.perf_counter() - clock
    atomic_write_text(args.out / "tune_pareto.json", json.dumps(report, indent=2, default=str)
                      + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
