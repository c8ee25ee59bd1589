"""When do the RBF networks help? Adaptation gains, robust modifications and the gamma = 0 ablation.

Usage::

    python studies/rbf_adaptation.py --out DIR [--n N] [--short]

Monte Carlo (``ehopt.robust``) over a uniform 20 % spread of the true plant's valve gain and
leakage, high-speed scenario, the controller keeping the nominal model. For each configuration
the table gives the nominal-plant max |e1|, the median / 95 % / max over the sampled plants and
the ratio of the worst case to the nominal error. Configurations:

* ``rbfsmeso-corrected`` with its default gains (the paper's gamma_f2 = 12, gamma_g = 2.5), with
  gamma = 0 (ablation) and with the gammas scaled by powers of ten (the sweep behind the defaults
  of ``rbfsmeso-adaptive``);
* ``rbfsmeso-adaptive`` (rescaled gamma, sigma-modification, projection) with its defaults, with
  gamma = 0, with sigma = 0 and with other RBF layouts (:data:`LAYOUTS`: inputs, node counts,
  widths);
* the paper-faithful ``rbfsmeso`` (networks carry all of f2 and g) with the paper's and with
  scaled gammas, on fewer samples (it needs dt = 5e-6: 20x the steps).

The networks' share is measured on the worst sampled plant of ``rbfsmeso-adaptive``, simulated
once with :class:`ehopt.simulate.Simulator`: RMS of the networks' outputs (``f2_network``,
``g_network``) over RMS of ``f2_hat`` and ``g_hat``, and the part of the worst-case error that
adaptation removes, ``1 - worst(adaptive) / worst(gamma = 0)``.

Writes ``rbf_adaptation.json``, ``rbf_adaptation.md`` and ``rbf_adaptation.png`` (worst case
against the gamma scale). ``--short``: 1 s runs, 8 samples, only ``rbfsmeso-adaptive`` and its
ablation (for the tests).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from ehopt import PlantParams, Simulator, load_scenario
from ehopt.controllers import get_controller
from ehopt.controllers.rbf import RBFLayout
from ehopt.plotting import plt, save_figure
from ehopt.records import atomic_write_text
from ehopt.robust.montecarlo import MonteCarloSpec, run_montecarlo
from ehopt.robust.spreads import SpreadSet

SPREAD = SpreadSet.uniform(0.2, ("spool_gain", "leakage"))
SCENARIO = "high-speed"
LAYOUTS = (
    {"nodes_position": 1, "nodes_velocity": 5, "nodes_force": 5},  # no position input
    {"width": 0.5},  # narrower nodes
    {"width": 2.0},  # wider nodes
    {"nodes_position": 5, "nodes_velocity": 5, "nodes_force": 5},  # 125 nodes
)
"""RBF layouts compared with the default (3 x 3 x 3 grid over (x1, x2, x3), width = spacing)."""


def mc(controller: str, changes: dict, n: int, duration: float | None, workers: int,
       layout: dict | None = None) -> dict:
    gains = get_controller(controller).default_gains().replace(**changes)
    full_layout = None if layout is None else RBFLayout(**layout).to_dict()
    spec = MonteCarloSpec(controller, gains, load_scenario(SCENARIO), PlantParams(), SPREAD, n,
                          seed=0, duration=duration, batch=32, layout=full_layout)
    res = run_montecarlo(spec, workers=workers)
    q = res.quantiles()["max_abs_error_m"]
    nom = res.nominal["max_abs_error_m"]
    worst = res.worst(1)
    return {
        "controller": controller,
        "changes": changes,
        "layout": layout or {},
        "n": n,
        "nominal_m": nom,
        "median_m": q["median"],
        "p95_m": q["p95"],
        "max_m": q["max"],
        "worst_to_nominal": q["max"] / nom if nom > 0 else None,
        "failed": len(res.failed()),
        "worst_index": worst[0] if worst else None,
        "wall_s": res.info["wall_s"],
        "spec": spec,
    }


def network_share(row: dict, duration: float | None) -> dict:
    spec = row["spec"]
    sim = Simulator(row["controller"], dt=get_controller(row["controller"]).recommended_dt)
    r = sim.run(spec.plant(row["worst_index"]), spec.gains, spec.scenario, nominal=spec.nominal,
                duration=duration)

    def rms(v):
        return float(np.sqrt(np.mean(np.square(v))))

    return {
        "sample": row["worst_index"],
        "max_abs_error_m": r.metrics["max_abs_error_m"],
        "f2_network_rms_over_f2_hat_rms": rms(r["f2_network"]) / rms(r["f2_hat"]),
        "g_network_rms_over_g_hat_rms": rms(r["g_network"]) / rms(r["g_hat"]),
        "f2_network_max_N_per_s": float(np.max(np.abs(r["f2_network"]))),
        "g_network_max_rel": float(np.max(np.abs(r["g_network"]) / r["g_hat"])),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--n", type=int, default=200, help="samples per configuration (default 200)")
    ap.add_argument("--n-paper", type=int, default=16, help="samples for the paper-faithful law")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--short", action="store_true")
    args = ap.parse_args(argv)
    start = time.perf_counter()
    duration = 1.0 if args.short else None
    n = 8 if args.short else args.n
    n_paper = 8 if args.short else args.n_paper
    scales = [] if args.short else [0, 1, 1e2, 1e3, 1e4]  # times the paper's gammas
    base = get_controller("rbfsmeso-corrected").default_gains()
    rows = []
    for k in scales:
        rows.append(mc("rbfsmeso-corrected", {"gamma_f2": base.gamma_f2 * k,
                                              "gamma_g": base.gamma_g * k}, n, duration,
                       args.workers))
    if not args.short:
        for gf, gg in ((1e4, 1e5), (1e4, 1e6), (1e4, 3e6), (1e3, 3e6)):
            rows.append(mc("rbfsmeso-corrected", {"gamma_f2": gf, "gamma_g": gg}, n, duration,
                           args.workers))
    adaptive = mc("rbfsmeso-adaptive", {}, n, duration, args.workers)
    rows.append(adaptive)
    ablation = mc("rbfsmeso-adaptive", {"gamma_f2": 0.0, "gamma_g": 0.0}, n, duration,
                  args.workers)
    rows.append(ablation)
    if not args.short:
        rows.append(mc("rbfsmeso-adaptive", {"sigma_f2": 0.0, "sigma_g": 0.0}, n, duration,
                       args.workers))
        for layout in LAYOUTS:
            rows.append(mc("rbfsmeso-adaptive", {}, n, duration, args.workers, layout))
        for k in (1, 1e3):
            rows.append(mc("rbfsmeso", {"gamma_f2": 12.0 * k, "gamma_g": 2.5 * k}, n_paper,
                           duration, args.workers))
    share = network_share(adaptive, duration)
    share["worst_error_removed_by_adaptation"] = 1 - adaptive["max_m"] / ablation["max_m"]
    for r in rows:
        r.pop("spec")
    data = {"short": args.short, "scenario": SCENARIO, "spread": SPREAD.to_list(),
            "duration_s": duration or 20.0, "rows": rows, "network_share": share,
            "wall_s": time.perf_counter() - start}
    args.out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out / "rbf_adaptation.json", json.dumps(data, indent=2) + "\n")
    lines = ["| controller | changed gains | n | nominal [um] | median [um] | 95 % [um] | "
             "max [um] | max / nominal | failed |", "|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        ch = ", ".join(f"{k} = {v:g}" for k, v in {**r["changes"], **r["layout"]}.items())
        ch = ch or "defaults"
        ratio = "-" if r["worst_to_nominal"] is None else f"{r['worst_to_nominal']:.3g}"
        lines.append(f"| {r['controller']} | {ch} | {r['n']} | {1e6 * r['nominal_m']:.4g} | "
                     f"{1e6 * r['median_m']:.4g} | {1e6 * r['p95_m']:.4g} | "
                     f"{1e6 * r['max_m']:.4g} | {ratio} | {r['failed']} |")
    lines += ["", f"Networks on the worst plant of rbfsmeso-adaptive (sample {share['sample']}): "
              f"RMS f2 network / RMS f2_hat = {share['f2_network_rms_over_f2_hat_rms']:.3g}, "
              f"RMS g network / RMS g_hat = {share['g_network_rms_over_g_hat_rms']:.3g}; "
              f"adaptation removes {100 * share['worst_error_removed_by_adaptation']:.3g} % of "
              "the worst-case error of the gamma = 0 ablation."]
    text = "\n".join(lines) + "\n"
    atomic_write_text(args.out / "rbf_adaptation.md", text)
    fig, ax = plt.subplots(figsize=(6, 4))
    sweep = rows[: len(scales)] if scales else [ablation, adaptive]
    xs = [max(s, 1e-1) for s in scales] if scales else [1e-1, 1e4]
    ax.loglog(xs, [1e6 * r["max_m"] for r in sweep], "o-", label="worst sampled plant")
    ax.loglog(xs, [1e6 * r["nominal_m"] for r in sweep], "s--", label="nominal plant")
    ax.set_xlabel("gamma / paper's gamma (0 plotted at 0.1)")
    ax.set_ylabel("max |e1| [um]")
    ax.set_title("rbfsmeso-corrected, 20 % valve gain and leakage, high speed", fontsize=9)
    ax.legend()
    ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    save_figure(fig, args.out / "rbf_adaptation.png")
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
