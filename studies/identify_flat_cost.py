"""Why a short rig log's valve estimates are overconfident: the cost along the way from the
optimum back to the start, against the covariance's quadratic (docs/identify.md, Limits).

Usage::

    python studies/identify_flat_cost.py LOG OUTDIR [--params rig]

Fits ``LOG`` from ``--params`` (the rig preset: the truth of an ``ehopt simulate --params rig``
log) and writes ``OUTDIR/identify_flat_cost.json`` with

* ``profile``: at fractions t of the way back to the start (log parameters
  ``(1 - t) theta``), the cost with the node states re-fitted minus the optimum's, and
  ``0.5 d' Cov^-1 d`` (the rise the covariance predicts);
* ``curvature``: for each valve field, steps of +-0.1 % and 1 % with the node states held: the
  cost's change and the Gauss-Newton model's (gradient and ``J'J``), which tells a wrong
  derivative from a badly linearised elimination of the node states;
* ``residual_acf``: lag 1, 2, 5, 10 autocorrelation of each measured channel's residuals.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from ehopt.identify import identify, load_log
from ehopt.identify.model import CHANNELS
from ehopt.rig import load_params


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("log")
    ap.add_argument("out")
    ap.add_argument("--params", default="rig")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    start = load_params(args.params)
    log = load_log(args.log, start.plant, start.rig.valve_bandwidth)
    res = identify([log], start)
    pb, w = res.problem, res.w
    theta, states = pb.unpack(w)
    f0 = pb.objective(w)
    info = np.linalg.inv(res.covariance.theta)
    profile = []
    for t in (0.02, 0.1, 0.25, 0.5, 1.0):
        th = (1.0 - t) * theta
        sol = pb.solve(pb.pack(th, states), (th, th), max_iter=100)
        d = th - theta
        profile.append({"t": t, "rise": sol.objective - f0,
                        "predicted_rise": 0.5 * float(d @ info @ d), "status": sol.status})
        print(profile[-1], flush=True)
    H = pb.gauss_newton(w).toarray()
    g = pb.gradient(w)
    curvature = []
    for name in ("valve_bandwidth", "valve_damping"):
        if name not in res.fields:
            continue
        j = res.fields.index(name)
        for h in (1e-3, -1e-3, 1e-2, -1e-2):
            ww = w.copy()
            ww[j] += h
            curvature.append({"field": name, "step": h, "change": pb.objective(ww) - f0,
                              "gauss_newton": 0.5 * h * h * H[j, j] + h * g[j]})
    acf = {}
    for lay, (_, E, _) in zip(pb.layouts, pb.values(w)):
        for k, name in enumerate(CHANNELS):
            if name in lay.log.channels:
                e = E[k] - E[k].mean()
                acf[name] = [float(e[:-lag] @ e[lag:] / (e @ e)) for lag in (1, 2, 5, 10)]
    data = {"log": str(args.log), "estimates": res.estimates, "objective": f0,
            "start_check": res.covariance.start_check, "warnings": res.warnings,
            "profile": profile, "curvature": curvature, "residual_acf": acf}
    (out / "identify_flat_cost.json").write_text(json.dumps(data, indent=1, default=float))
    print(f"written to {out}/identify_flat_cost.json")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
