"""What a certified bound costs over a parameter box (issue 13 point 4): ``certify(..., box=...)``.

Usage::

    python studies/box_certificate.py OUTDIR|--out OUTDIR [--gains FILE] [--short]

For ``rbfsmeso-corrected`` on the rig preset (both scenarios, the whole horizon), the step-1
claim of :mod:`ehopt.tune.certify` is proved for the one nominal plant and for boxes of growing
width around it: the mass at +-5 % and +-20 %, the three velocity-equation fields (mass,
damping, friction) at +-20 %, and the seven default parameters of ``--spread 0.2``. Each box's
claims and certificates go to ``OUTDIR/<box>/claims`` (``ehopt verify OUTDIR/<box>/claims``
re-proves them). Writes ``box_certificate.json`` and ``box_certificate.md``.

Gains: ``--gains FILE`` (a ``[gains]`` table), by default ``studies/rig_start_gains.toml``.
``--short``: 1 s, the nominal plant and the +-20 % mass box only.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from ehopt.controllers import get_controller
from ehopt.outputs import check_output_dir
from ehopt.records import atomic_write_text
from ehopt.rig import load_params
from ehopt.robust.spreads import SpreadSet
from ehopt.tune import TuningProblem
from ehopt.tune.certify import box_from_spread, certify, write_claims
from ehopt.tune.formulation import Evaluator

CTRL = "rbfsmeso-corrected"
START = Path(__file__).resolve().parent / "rig_start_gains.toml"


def boxes(plant, short: bool) -> dict:
    m = plant.mass
    out = {"nominal": None, "mass-20": {"mass": (0.8 * m, 1.2 * m)}}
    if short:
        return out
    vel = SpreadSet.uniform(0.2, ("mass", "viscous_damping", "friction_amplitude"))
    return {"nominal": None, "mass-5": {"mass": (0.95 * m, 1.05 * m)}, **out,
            "velocity-eq-20": box_from_spread(vel, plant),
            "spread-0.2": box_from_spread(SpreadSet.uniform(0.2), plant)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("outdir", type=Path, nargs="?", help="output folder")
    ap.add_argument("--out", type=Path, help="output folder (same as OUTDIR)")
    ap.add_argument("--gains", type=Path, default=START)
    ap.add_argument("--short", action="store_true")
    args = ap.parse_args(argv)
    if (args.out or args.outdir) is None:
        ap.error("an output folder (OUTDIR or --out) is required")
    out = check_output_dir(args.out or args.outdir, "OUTDIR")
    ctrl = get_controller(CTRL)
    gains = ctrl.gains_type.from_toml(args.gains, defaults=ctrl.default_gains())
    params = load_params("rig")
    pr = TuningProblem.create(CTRL, bound=0.05, start=gains, plant=params.plant,
                              rig=params.rig, duration=1.0 if args.short else None)
    t0 = time.perf_counter()
    evals = Evaluator(pr)(gains)
    noise = pr.noise if pr.noisy_plant else None
    rows = []
    out.mkdir(parents=True, exist_ok=True)
    for name, box in boxes(pr.plant, args.short).items():
        t = time.perf_counter()
        bounds = certify(pr, gains, evals, noise, box=box)
        write_claims(out / name / "claims", bounds)
        for b in bounds:
            rows.append({"box": name, "fields": sorted(box or {}), "scenario": b.scenario,
                         "status": b.status, "bound_m": b.bound_m,
                         "d1_tilde_bound": b.d1_tilde_bound, "e3_bound": b.e3_bound,
                         "model_inputs": {k: list(v) for k, v in b.model_inputs.items()},
                         "plants_simulated": b.plants_simulated, "e3_source": b.e3_source,
                         "verify_s": b.wall_s})
        rows[-1]["certify_s"] = time.perf_counter() - t
    data = {"controller": CTRL, "params": "rig", "gains": str(args.gains),
            "gain_values": gains.to_dict(), "short": args.short, "rows": rows,
            "wall_s": time.perf_counter() - t0}
    atomic_write_text(out / "box_certificate.json", json.dumps(data, indent=1) + "\n")
    md = ["| box | scenario | status | certified bound [mm] | D [m/s^2] | E [N] | acc_f bound "
          "[m/s^2] | plants simulated |", "|---|---|---|---:|---:|---:|---:|---:|"]
    for r in rows:
        b = "-" if r["bound_m"] is None else f"{1e3 * r['bound_m']:.3g}"
        acc = r["model_inputs"].get("acc_f", [0, 0])[1]
        md.append(f"| {r['box']} | {r['scenario']} | {r['status']} | {b} | "
                  f"{r['d1_tilde_bound']:.3g} | {r['e3_bound']:.4g} | {acc:.3g} | "
                  f"{r['plants_simulated']} |")
    atomic_write_text(out / "box_certificate.md", "\n".join(md) + "\n")
    print("\n".join(md))
    print(f"{data['wall_s']:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
