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


def sweep(gains_file: Path, scales, corners: dict, duration: float | None, extra: list) -> dict:
    spreads = SpreadSet.from_toml(HERE / "robust_spread.toml")
    names = [s.parameter for s in spreads.spreads]
    ctrl, base = controller_and_gains(LAW, str(gains_file))
    default = ctrl.default_gains()
    prob = Problem(LAW, params="rig", spreads=spreads, start=base, duration=duration,
                   goals=TrackingError(1e-3) & InputLimit(0.95) & LoopBandwidth(0.25),
                   certificate_optional=True, objective=MinError()).tuning_problem()
    runner = PlantRunner(prob, Uncertainty(spreads, samples=8, validate=8))
    plants = [Plant(tuple(float(c.get(n, 0)) for n in names), NOISE_SEED) for c in corners.values()]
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
                   for r in per} for name, per in zip(corners, rows)}})
    return {"law": LAW, "gains_file": str(gains_file), "duration_s": duration,
            "noise_seed": NOISE_SEED, "u_limit_V": prob.u_margin * prob.plant.input_limit,
            "corners": corners, "settings": out}


def _md(data) -> str:
    lines = ["# Adaptation gains of rbfsmeso-adaptive (studies/adaptive_gains.py)", "",
             "max |e1| [mm] low / high speed, max |u| [V] at high speed (`*` at the input "
             f"limit {data['u_limit_V']:g} V or above, `!` a failed run)", "",
             "| gamma_f2 | gamma_g | " + " | ".join(data["corners"]) + " |",
             "|---:|---:|" + "---|" * len(data["corners"])]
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
    ap.add_argument("--short", action="store_true")
    args = ap.parse_args(argv)
    out = check_output_dir(args.outdir, "OUTDIR")
    if not args.gains.is_file():
        ap.error(f"--gains: file {args.gains} does not exist")
    try:
        scales = [float(s) for s in (args.scales or ("0,1e-3" if args.short else
                                                     "0,3e-4,1e-3,3e-3,1e-2,0.1,1")).split(",")]
    except ValueError:
        ap.error(f"--scales: got {args.scales!r}, expected comma-separated numbers >= 0")
    if any(s < 0 for s in scales):
        ap.error(f"--scales: got {args.scales!r}, expected comma-separated numbers >= 0")
    corners = dict(list(CORNERS.items())[:2]) if args.short else CORNERS
    extra = [] if args.short else [
        {"scale": 1e-3, "gamma_f2": 0.0, "gamma_g": 300.0},
        {"scale": 1e-3, "gamma_f2": 10.0, "gamma_g": 0.0},
        {"scale": 1e-3, "gamma_f2": 10.0, "gamma_g": 100.0}]
    t0 = time.perf_counter()
    data = sweep(args.gains, scales, corners, 0.3 if args.short else None, extra)
    data["wall_s"] = time.perf_counter() - t0
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "adaptive_gains.json", json.dumps(data, indent=1) + "\n")
    atomic_write_text(out / "adaptive_gains.md", _md(data))
    print(_md(data) + f"\nwrote {out}/adaptive_gains.{{json,md}} in {data['wall_s']:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
