"""Adaptation gains of ``rbfsmeso-adaptive`` on the spread rig: a sweep on the box's corners.

Usage::

    python studies/adaptive_gains.py OUTDIR [--short] [--gains FILE] [--scales 0,1e-3,...]

``rbfsmeso-adaptive`` with the robust corrected gains (``studies/robust_gains.toml``: every loop
at or below 126 rad/s, omega_e 385 rad/s) and its adaptation gains ``gamma_f2``, ``gamma_g``
scaled by each factor of ``--scales`` from the law's defaults (1e4, 3e5; sigma-modification and
projection as default), on the nominal rig and the corners of issue 13's spread
(``studies/robust_spread.toml``) that bind the robust tune: the low-flow-gain corner (spool gain
and supply pressure -20 %, leakage +20 %), the same with a light mass and fast valve, the heavy
soft corner, the light plant, and the light stiff corner; both scenarios, 20 s, through the
batched rig kernel (every plant with one noise seed). Then, at the scale 1e-3, each network
alone (the other's gamma at 0) and gamma_g at 100.

Why a sweep and not the LMI route: its frozen-time models hold the RBF weights constant
(docs/tuning.md), so the adaptation gains do not enter them and have no gradient there.

``--plant-file FILE`` (repeatable) sweeps the plants of params files instead of the corners
(``ehopt simulate --params`` files of plants of the box, e.g. a tune's ``worst-plant.toml``;
the nominal plant is kept; each with its own rig seed), and ``--noise-seeds S1,S2,...`` runs
every plant with each of these noise seeds (the peaks of |u| depend on the realisation).

Writes ``adaptive_gains.json`` and ``adaptive_gains.md``. ``--short``: 0.3 s, two plants, two
scales (the test).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from ehopt.controllers.gainsfile import controller_and_gains
from ehopt.outputs import check_output_dir
from ehopt.records import atomic_write_text
from ehopt.robust.spreads import SpreadSet
from ehopt.tune import InputLimit, LoopBandwidth, MinError, Problem, TrackingError
from ehopt.tune.robust import Plant, PlantRunner, Uncertainty

HERE = Path(__file__).resolve().parent
LAW = "rbfsmeso-adaptive"
CORNERS = {
    "nominal": {},
    "low flow gain": {"leakage": 1, "spool_gain": -1, "supply_pressure": -1},
    "low flow gain, light, fast valve": {"leakage": 1, "spool_gain": -1, "supply_pressure": -1,
                                         "mass": -1, "valve_bandwidth": 1},
    "heavy, soft, low flow gain": {"mass": 1, "bulk_modulus": -1, "spool_gain": -1,
                                   "supply_pressure": -1},
    "light": {"mass": -1},
    "light, stiff, high flow gain, slow valve": {"mass": -1, "spool_gain": 1,
                                                 "supply_pressure": 1, "bulk_modulus": 1,
                                                 "valve_bandwidth": -1},
}
"""Corners in the standard box (+-1 = the spread's ends), the others at nominal."""
NOISE_SEED = 12345


def spread_set() -> SpreadSet:
    return SpreadSet.from_toml(HERE / "robust_spread.toml")


def corner_of_file(path: Path, spreads: SpreadSet) -> tuple[dict, int]:
    """Standard draws (spread parameter -> z) and rig seed of the plant of a params file."""
    from ehopt.rig import load_params

    ps, pre = load_params(path), load_params("rig")
    nominal = ps.nominal or pre.plant
    z = {}
    for sp in spreads.spreads:
        v, v0 = ((getattr(ps.rig, sp.parameter), getattr(pre.rig, sp.parameter)) if sp.on_rig
                 else (getattr(ps.plant, sp.parameter), getattr(nominal, sp.parameter)))
        z[sp.parameter] = round((v / v0 - 1.0) / sp.relative, 9)
    return z, int(ps.rig.seed)


def sweep(gains_file: Path, scales, corners: dict, duration: float | None, extra: list,
          seeds: dict | None = None) -> dict:
    """Every setting on every corner; ``seeds`` maps a corner's name to its noise seeds (default
    :data:`NOISE_SEED`), a corner with several is listed once per seed."""
    spreads = spread_set()
    names = [s.parameter for s in spreads.spreads]
    ctrl, base = controller_and_gains(LAW, str(gains_file))
    default = ctrl.default_gains()
    prob = Problem(LAW, params="rig", spreads=spreads, start=base, duration=duration,
                   goals=TrackingError(1e-3) & InputLimit(0.95) & LoopBandwidth(0.25),
                   certificate_optional=True, objective=MinError()).tuning_problem()
    runner = PlantRunner(prob, Uncertainty(spreads, samples=8, validate=8))
    seeds = seeds or {}
    labels, plants = [], []
    for name, c in corners.items():
        own = seeds.get(name, [NOISE_SEED])
        for k in own:
            labels.append(name if len(own) == 1 else f"{name} (seed {k})")
            plants.append(Plant(tuple(float(c.get(n, 0)) for n in names), int(k)))
    settings = [{"scale": s, "gamma_f2": default.gamma_f2 * s, "gamma_g": default.gamma_g * s}
                for s in scales] + extra
    out = []
    for st in settings:
        g = base.replace(gamma_f2=st["gamma_f2"], gamma_g=st["gamma_g"])
        t = time.perf_counter()
        rows = runner.run(g, plants)
        out.append({**st, "wall_s": time.perf_counter() - t, "plants": {
            name: {r["scenario"]: {"max_abs_error_m": r["max_abs_error_m"],
                                   "max_abs_u": r["max_abs_u"], "status": r["status"]}
                   for r in per} for name, per in zip(labels, rows)}})
    return {"law": LAW, "gains_file": str(gains_file), "duration_s": duration,
            "noise_seed": NOISE_SEED, "noise_seeds": seeds,
            "u_limit_V": prob.u_margin * prob.plant.input_limit,
            "corners": corners, "plants": labels, "settings": out}


def _md(data) -> str:
    lines = ["# Adaptation gains of rbfsmeso-adaptive (studies/adaptive_gains.py)", "",
             "max |e1| [mm] low / high speed, max |u| [V] at high speed (`*` at the input "
             f"limit {data['u_limit_V']:g} V or above, `!` a failed run)", "",
             "| gamma_f2 | gamma_g | " + " | ".join(data["plants"]) + " |",
             "|---:|---:|" + "---|" * len(data["plants"])]
    for st in data["settings"]:
        cells = []
        for p in st["plants"].values():
            lo, hi = p.get("low-speed", {}), p.get("high-speed", {})
            flag = "!" if "failed" in (lo.get("status"), hi.get("status")) else (
                "*" if hi.get("max_abs_u", 0) >= data["u_limit_V"] else "")
            cells.append(f"{1e3 * lo.get('max_abs_error_m', float('nan')):.3f} / "
                         f"{1e3 * hi.get('max_abs_error_m', float('nan')):.3f} "
                         f"({hi.get('max_abs_u', float('nan')):.2f} V){flag}")
        lines.append(f"| {st['gamma_f2']:g} | {st['gamma_g']:g} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("outdir", type=Path, help="output folder")
    ap.add_argument("--gains", type=Path, default=HERE / "robust_gains.toml",
                    help="gains TOML of the loops (default studies/robust_gains.toml)")
    ap.add_argument("--scales", default=None, help="factors on the default adaptation gains")
    ap.add_argument("--plant-file", type=Path, action="append", default=[],
                    help="params file of a plant of the box to sweep instead of the corners "
                         "(repeatable)")
    ap.add_argument("--noise-seeds", default=None,
                    help="comma-separated noise seeds, every plant run with each")
    ap.add_argument("--short", action="store_true")
    args = ap.parse_args(argv)
    out = check_output_dir(args.outdir, "OUTDIR")
    if not args.gains.is_file():
        ap.error(f"--gains: file {args.gains} does not exist")
    for f in args.plant_file:
        if not f.is_file():
            ap.error(f"--plant-file: file {f} does not exist")
    try:
        noise = (None if args.noise_seeds is None
                 else [int(k) for k in args.noise_seeds.split(",")])
    except ValueError:
        noise = [-1]
    if noise is not None and (not noise or any(k < 0 for k in noise)):
        ap.error(f"--noise-seeds: got {args.noise_seeds!r}, expected comma-separated whole "
                 "numbers >= 0")
    try:
        scales = [float(s) for s in (args.scales or ("0,1e-3" if args.short else
                                                     "0,3e-4,1e-3,3e-3,1e-2,0.1,1")).split(",")]
    except ValueError:
        ap.error(f"--scales: got {args.scales!r}, expected comma-separated numbers >= 0")
    if any(s < 0 for s in scales):
        ap.error(f"--scales: got {args.scales!r}, expected comma-separated numbers >= 0")
    corners = dict(list(CORNERS.items())[:2]) if args.short else CORNERS
    seeds = {}
    if args.plant_file:
        corners = {"nominal": {}}
        for f in args.plant_file:
            corners[f.stem], seed = corner_of_file(f, spread_set())
            seeds[f.stem] = [seed]
    if noise is not None:
        seeds = {name: noise for name in corners}
    extra = [] if args.short else [
        {"scale": 1e-3, "gamma_f2": 0.0, "gamma_g": 300.0},
        {"scale": 1e-3, "gamma_f2": 10.0, "gamma_g": 0.0},
        {"scale": 1e-3, "gamma_f2": 10.0, "gamma_g": 100.0}]
    t0 = time.perf_counter()
    if args.plant_file:
        extra = []
    data = sweep(args.gains, scales, corners, 0.3 if args.short else None, extra, seeds)
    data["wall_s"] = time.perf_counter() - t0
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "adaptive_gains.json", json.dumps(data, indent=1) + "\n")
    atomic_write_text(out / "adaptive_gains.md", _md(data))
    print(_md(data) + f"\nwrote {out}/adaptive_gains.{{json,md}} in {data['wall_s']:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
