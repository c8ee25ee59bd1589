"""Which plant parameters matter, and why: one at a time, Morris screening, the physical cause.

Usage::

    python studies/robust_sensitivity.py OUTDIR|--out OUTDIR [--short] [--nominal-gains FILE]
                                         [--robust-gains FILE] [--trajectories R] [--seed K]

For ``rbfsmeso-corrected`` on the rig preset, both scenarios, 20 s, through the batched Monte
Carlo kernel (:class:`ehopt.sim.batch.BatchSimulator`, the rig's sampled loop, every run with
the preset's noise seed: common random numbers, so a difference between two runs is the
parameter's, not the noise's):

* **one parameter at a time**: each factor below at -20, -10, +10, +20 % of its preset value, the
  others nominal (the controller always keeps the nominal model);
* **Morris elementary effects** over the joint spread of issue 13 point 9 (20 % on the seven
  default plant parameters and the valve bandwidth, 50 % on both noise levels, uniform): ``R``
  trajectories of ``k + 1`` points on a 4-level grid, step 2/3 of the range; per factor
  ``mu*`` (mean |EE|, the importance), ``mu`` and ``sigma`` (interaction or nonlinearity), on
  max |e1| [mm] (a failed run counts as ``FAILED_MM``) and on max |u| / u_max;
* **the physical cause** for the one-at-a-time plants: the spectral abscissa of the linearised
  rig loop (``ehopt.tune.linear``, at the nominal run's two operating points per scenario, with
  the true plant's parameters; > 0: the loop is unstable there), the largest ESO error (the
  model-inversion error the ESO has to absorb, N) and the largest |u| / u_max (saturation).

Gain sets (gains TOML files with a ``[gains]`` table, e.g. ``ehopt tune --out DIR``'s
``DIR/gains.toml``): ``--nominal-gains`` (default: tuned here on the nominal rig, ``ehopt tune``'s
``--objective error --bound 6e-3 --method lmi`` from ``studies/rig_start_gains.toml``, as in
issue 13; with ``--short`` the start gains themselves) and ``--robust-gains`` (optional: the
robust tune's result; without it only the nominal set is studied, and the output says so).

Writes ``robust_sensitivity.json``, ``robust_sensitivity.md`` and ``robust_sensitivity.png``.
``--short``: 1 s, the mass, spool gain and valve bandwidth only, +-20 %, 2 trajectories.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

from ehopt import load_scenario
from ehopt.controllers import get_controller
from ehopt.outputs import check_output_dir
from ehopt.plotting import plt, save_figure
from ehopt.records import atomic_write_text
from ehopt.rig import load_params
from ehopt.robust.spreads import DEFAULT_PARAMETERS
from ehopt.sim import BatchSimulator

CTRL = "rbfsmeso-corrected"
START = Path(__file__).resolve().parent / "rig_start_gains.toml"
SCENARIOS = ("low-speed", "high-speed")
RIG_FACTORS = ("valve_bandwidth", "noise_position", "noise_pressure")
FACTORS = DEFAULT_PARAMETERS + RIG_FACTORS
JOINT = {**{f: 0.2 for f in DEFAULT_PARAMETERS}, "valve_bandwidth": 0.2,
         "noise_position": 0.5, "noise_pressure": 0.5}
"""Relative half-widths of the joint spread (issue 13 point 9)."""
OAT_LEVELS = (-0.2, -0.1, 0.1, 0.2)
MORRIS_LEVELS = 4
FAILED_MM = 10.0
"""max |e1| [mm] a failed run (a pressure out of range, a non-finite state) counts as in the
Morris effects: above every completed run seen, so a failure is the largest effect there is."""


# -- Morris elementary effects (numpy only) ----------------------------------------------------
def morris_trajectories(k: int, r: int, rng: np.random.Generator, levels: int = MORRIS_LEVELS):
    """``r`` one-at-a-time trajectories of ``k + 1`` points in [0, 1]^k (Morris 1991).

    The grid has ``levels`` values; each step moves one factor (in a random order) by
    ``delta = levels / (2 (levels - 1))``, up from the lower half of the grid and down from the
    upper half, so every point stays on the grid. Returns ``(points (r, k+1, k), order (r, k),
    signed steps (r, k))``.
    """
    delta = levels / (2 * (levels - 1))
    grid = np.arange(levels) / (levels - 1)
    pts = np.empty((r, k + 1, k))
    order = np.empty((r, k), dtype=int)
    steps = np.empty((r, k))
    for t in range(r):
        x = rng.choice(grid, size=k)
        d = np.where(x + delta <= 1 + 1e-12, delta, -delta)
        perm = rng.permutation(k)
        pts[t, 0] = x
        for j, i in enumerate(perm):
            x = x.copy()
            x[i] += d[i]
            pts[t, j + 1] = x
        order[t], steps[t] = perm, d[perm]
    return pts, order, steps


def morris_indices(y: np.ndarray, order: np.ndarray, steps: np.ndarray, k: int) -> dict:
    """``mu``, ``mu_star``, ``sigma`` per factor from outputs ``y`` (r, k+1) on the trajectories.

    The elementary effect of the factor moved at step j is ``(y_j+1 - y_j) / step`` (step in
    units of the factor's range).
    """
    ee = np.empty((y.shape[0], k))
    for t in range(y.shape[0]):
        for j in range(k):
            ee[t, order[t, j]] = (y[t, j + 1] - y[t, j]) / steps[t, j]
    return {"mu": ee.mean(axis=0), "mu_star": np.abs(ee).mean(axis=0),
            "sigma": ee.std(axis=0, ddof=1) if ee.shape[0] > 1 else np.zeros(k), "ee": ee}


# -- plants --------------------------------------------------------------------------------------
def _apply(plant, rig, changes: dict):
    """True plant and rig with relative changes ``{factor: fraction}`` applied."""
    pc = {f: getattr(plant, f) * (1 + c) for f, c in changes.items() if f in DEFAULT_PARAMETERS}
    rc = {f: getattr(rig, f) * (1 + c) for f, c in changes.items() if f in RIG_FACTORS}
    return plant.replace(**pc), rig.replace(**rc)


def _batch(sim, plants_rigs, gains, scen, nominal, duration) -> list[dict]:
    res = sim.run([p for p, _ in plants_rigs], gains, scen, nominal=nominal, duration=duration,
                  rigs=[r for _, r in plants_rigs])
    u_max = nominal.input_limit
    return [{"max_abs_error_m": float(res.metrics["max_abs_error_m"][i]),
             "u_ratio": float(res.metrics["max_abs_u"][i]) / u_max,
             "eso_max_error_N": float(res.metrics["eso_max_error_N"][i]),
             "status": res.status[i], "message": res.message[i]} for i in range(len(res))]


# -- linearised loop -----------------------------------------------------------------------------
class Linearised:
    """Spectral abscissa of the linearised rig loop of a true plant at the nominal operating
    points (two per scenario, from a fine run of the nominal plant with the same gains)."""

    def __init__(self, params, gains, scenarios, duration):
        from ehopt.tune import TuningProblem
        from ehopt.tune.formulation import Evaluator
        from ehopt.tune.linear import build_linear_model
        from ehopt.tune.models import drop_common_mode, operating_points

        self.problem = TuningProblem.create(CTRL, scenarios=scenarios, bound=0.05, start=gains,
                                            plant=params.plant, rig=params.rig,
                                            duration=duration)
        self.evals = Evaluator(self.problem)(gains)
        self.lm = build_linear_model(CTRL, params.rig)
        self.ops = operating_points(self.problem, self.evals, self.lm)
        self.drop = drop_common_mode
        self.gains = gains

    def abscissa(self, plant, rig) -> dict:
        """Largest real part of the eigenvalues [1/s] over the points, and that mode's |Im|."""
        pb = self.problem
        worst, freq = -math.inf, 0.0
        for k, op in self.ops:
            p = self.lm.loop.pack(plant, self.gains, pb.scenarios[k], rig, pb.plant)
            lam = np.linalg.eigvals(self.drop(self.lm.at(op, p))["A"])
            i = int(np.argmax(lam.real))
            if lam[i].real > worst:
                worst, freq = float(lam[i].real), float(abs(lam[i].imag))
        return {"spectral_abscissa": worst, "mode_rad_s": freq}


# -- the study -----------------------------------------------------------------------------------
def load_gains(path):
    ctrl = get_controller(CTRL)
    return ctrl.gains_type.from_toml(path, defaults=ctrl.default_gains())


def nominal_tuned(params, start, duration):
    """``ehopt tune --objective error --bound 6e-3 --method lmi --params rig --gains START``."""
    from ehopt.tune import MinError, Problem, TrackingError

    # the start is the hand-stabilised file: no automatic start, as the command with --gains
    res = Problem(CTRL, scenarios=SCENARIOS, params=params, goals=TrackingError(6e-3),
                  objective=MinError(), method="lmi", start=start, duration=duration,
                  auto_start=False).solve()
    if not res.feasible:
        raise RuntimeError(f"the nominal tune is infeasible: {res.binding}")
    return res.gains


def study(gains, params, scenarios, factors, levels, r, seed, duration, sim) -> dict:
    plant, rig = params.plant, params.rig
    k = len(factors)
    lin = Linearised(params, gains, scenarios, duration)
    oat_cases = [("nominal", 0.0)] + [(f, c) for f in factors for c in levels]
    oat_plants = [_apply(plant, rig, {} if f == "nominal" else {f: c}) for f, c in oat_cases]
    lin_rows = [lin.abscissa(p, q) for p, q in oat_plants]
    rng = np.random.default_rng(seed)
    pts, order, steps = morris_trajectories(k, r, rng)
    half = np.array([JOINT[f] for f in factors])
    morris_plants = [_apply(plant, rig, dict(zip(factors, half * (2 * x - 1))))
                     for x in pts.reshape(-1, k)]
    out = {"oat": [], "morris": {}}
    for name in scenarios:
        scen = load_scenario(name)
        oat = _batch(sim, oat_plants, gains, scen, plant, duration)
        for (f, c), row, lr in zip(oat_cases, oat, lin_rows):
            out["oat"].append({"scenario": name, "factor": f, "change": c, **row, **lr})
        mr = _batch(sim, morris_plants, gains, scen, plant, duration)
        y_e = np.array([1e3 * m["max_abs_error_m"] if m["status"] == "ok" else FAILED_MM
                        for m in mr]).reshape(r, k + 1)
        y_u = np.array([m["u_ratio"] for m in mr]).reshape(r, k + 1)
        ie, iu = (morris_indices(y, order, steps, k) for y in (y_e, y_u))
        out["morris"][name] = {
            "runs": len(mr), "failed": sum(m["status"] != "ok" for m in mr),
            "max_abs_error_mm_median": float(np.median(y_e)),
            "factors": [{"factor": f, "mu_star_mm": float(ie["mu_star"][i]),
                         "mu_mm": float(ie["mu"][i]), "sigma_mm": float(ie["sigma"][i]),
                         "mu_star_u_ratio": float(iu["mu_star"][i])}
                        for i, f in enumerate(factors)]}
    return out


def _md(data) -> str:
    lines = ["# Robust sensitivity (studies/robust_sensitivity.py)", "",
             f"rig preset, {CTRL}, {data['duration_s']:g} s per run; timings on a shared "
             f"machine: {data['wall_s']:.0f} s in all.", ""]
    for gs, res in data["gain_sets"].items():
        lines += [f"## {gs} gains", "", "One at a time (max |e1| [mm], failed runs marked):", "",
                  "| scenario | factor | change | max abs e1 [mm] | max abs u / u_max | "
                  "ESO error max [N] | spectral abscissa [1/s] | status |",
                  "|---|---|---:|---:|---:|---:|---:|---|"]
        for row in res["oat"]:
            lines.append(f"| {row['scenario']} | {row['factor']} | {100 * row['change']:+.0f} % "
                         f"| {1e3 * row['max_abs_error_m']:.3g} | {row['u_ratio']:.3g} | "
                         f"{row['eso_max_error_N']:.4g} | {row['spectral_abscissa']:.3g} | "
                         f"{row['status']} |")
        lines += ["", "Morris over the joint spread (mu* of max |e1| [mm], sorted):", "",
                  "| scenario | factor | mu* [mm] | mu [mm] | sigma [mm] | mu* of u/u_max |",
                  "|---|---|---:|---:|---:|---:|"]
        for name, m in res["morris"].items():
            for f in sorted(m["factors"], key=lambda f: -f["mu_star_mm"]):
                lines.append(f"| {name} | {f['factor']} | {f['mu_star_mm']:.3g} | "
                             f"{f['mu_mm']:.3g} | {f['sigma_mm']:.3g} | "
                             f"{f['mu_star_u_ratio']:.3g} |")
            lines.append(f"| {name} | ({m['runs']} runs, {m['failed']} failed) | | | | |")
        lines.append("")
    return "\n".join(lines) + "\n"


def _figure(data, path):
    sets = list(data["gain_sets"])
    scen = data["scenarios"]
    fig, axes = plt.subplots(len(sets), 3, figsize=(15, 4.2 * len(sets)), squeeze=False)
    for row, gs in enumerate(sets):
        res = data["gain_sets"][gs]
        for name, ls in zip(scen, ("-", "--")):
            ax = axes[row, 0]
            for f in data["factors"]:
                pts = sorted([(0.0, r) for r in res["oat"] if r["factor"] == "nominal"
                              and r["scenario"] == name][:1]
                             + [(r["change"], r) for r in res["oat"]
                                if r["factor"] == f and r["scenario"] == name],
                             key=lambda t: t[0])
                x = [100 * c for c, _ in pts]
                y = [1e3 * r["max_abs_error_m"] if r["status"] == "ok" else FAILED_MM
                     for _, r in pts]
                ax.plot(x, y, ls, marker="o", ms=3, label=f if name == scen[0] else None)
            m = res["morris"][name]["factors"]
            axes[row, 1].scatter([f["mu_star_mm"] for f in m], [f["sigma_mm"] for f in m],
                                 marker="o" if ls == "-" else "^", label=name)
            for f in m:
                axes[row, 1].annotate(f["factor"], (f["mu_star_mm"], f["sigma_mm"]), fontsize=7)
        ax = axes[row, 0]
        ax.set_yscale("log")
        ax.set_xlabel("change of one factor [%] (solid low speed, dashed high speed)")
        ax.set_ylabel(f"max |e1| [mm] ({FAILED_MM:g} = failed)")
        ax.set_title(f"{gs} gains: one at a time")
        ax.legend(fontsize=7, ncol=2)
        axes[row, 1].set_xlabel("Morris mu* of max |e1| [mm]")
        axes[row, 1].set_ylabel("sigma [mm]")
        axes[row, 1].set_title(f"{gs} gains: Morris, joint spread")
        axes[row, 1].legend(fontsize=7)
        ax = axes[row, 2]
        mass = sorted([r for r in res["oat"] if r["factor"] in ("mass", "nominal")
                       and r["scenario"] == scen[-1]], key=lambda r: r["change"])
        x = [100 * r["change"] for r in mass]
        ax.plot(x, [r["spectral_abscissa"] for r in mass], "o-", label="spectral abscissa [1/s]")
        ax.plot(x, [100 * r["u_ratio"] for r in mass], "s--", label="max |u| / u_max [%]")
        ax.axhline(0, color="k", lw=0.5)
        ax2 = ax.twinx()
        ax2.plot(x, [r["eso_max_error_N"] for r in mass], "^:", color="tab:red",
                 label="ESO error max [N]")
        ax2.set_ylabel("ESO error max [N]", color="tab:red")
        ax.set_xlabel(f"mass change [%] ({scen[-1]})")
        ax.set_title(f"{gs} gains: what the mass changes")
        ax.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    save_figure(fig, path)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("outdir", type=Path, nargs="?", help="output folder")
    ap.add_argument("--out", type=Path, help="output folder (same as OUTDIR)")
    ap.add_argument("--nominal-gains", type=Path, help="gains TOML of the nominal-tuned set")
    ap.add_argument("--robust-gains", type=Path, help="gains TOML of the robust-tuned set")
    ap.add_argument("--trajectories", type=int, default=12, help="Morris trajectories (12)")
    ap.add_argument("--seed", type=int, default=2026, help="seed of the Morris design")
    ap.add_argument("--short", action="store_true")
    args = ap.parse_args(argv)
    out = args.out or args.outdir
    if out is None:
        ap.error("an output folder (OUTDIR or --out) is required")
    out = check_output_dir(out, "OUTDIR")
    for f in (args.nominal_gains, args.robust_gains):
        if f is not None and not f.is_file():
            ap.error(f"gains file {f} does not exist")
    if args.trajectories < 2:
        ap.error("--trajectories: expected a whole number >= 2")
    t0 = time.perf_counter()
    params = load_params("rig")
    duration = 1.0 if args.short else None
    scenarios = SCENARIOS
    factors = ("mass", "spool_gain", "valve_bandwidth") if args.short else FACTORS
    levels = (-0.2, 0.2) if args.short else OAT_LEVELS
    r = 2 if args.short else args.trajectories
    start = load_gains(START)
    phases = {}
    if args.nominal_gains is not None:
        sets = {"nominal-tuned": (load_gains(args.nominal_gains), str(args.nominal_gains))}
    elif args.short:
        sets = {"nominal-tuned": (start, f"{START.name} (--short: the start, not tuned)")}
    else:
        t = time.perf_counter()
        sets = {"nominal-tuned": (nominal_tuned(params, start, duration),
                                  "tuned here: lmi, --objective error --bound 6e-3, nominal rig, "
                                  f"from {START.name}")}
        phases["nominal_tune_s"] = time.perf_counter() - t
    if args.robust_gains is not None:
        sets["robust-tuned"] = (load_gains(args.robust_gains), str(args.robust_gains))
    sim = BatchSimulator(CTRL, batch=64, rig=params.rig)
    data = {"controller": CTRL, "params": "rig", "scenarios": list(scenarios),
            "duration_s": duration or max(load_scenario(s).duration for s in scenarios),
            "factors": list(factors), "oat_levels": list(levels), "joint_spread": JOINT,
            "morris": {"trajectories": r, "levels": MORRIS_LEVELS, "seed": args.seed,
                       "failed_counts_as_mm": FAILED_MM},
            "robust_gains_given": args.robust_gains is not None, "gain_sets": {}, "gains": {}}
    for name, (g, source) in sets.items():
        t = time.perf_counter()
        data["gain_sets"][name] = study(g, params, scenarios, factors, levels, r, args.seed,
                                        duration, sim)
        data["gains"][name] = {"source": source, "values": g.to_dict()}
        phases[f"{name}_s"] = time.perf_counter() - t
    data["phases_s"] = phases
    data["wall_s"] = time.perf_counter() - t0
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "robust_sensitivity.json", json.dumps(data, indent=1) + "\n")
    atomic_write_text(out / "robust_sensitivity.md", _md(data))
    _figure(data, out / "robust_sensitivity.png")
    print(f"wrote {out}/robust_sensitivity.{{json,md,png}} in {data['wall_s']:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
