"""Identification on data no one tuned to: a rig with moved parameters, fitted back, then the
whole chain identify -> tune -> Monte Carlo -> certified bound.

Usage::

    python studies/identify_rig.py OUTDIR [--short] [--seed K]

1. **Truth.** The rig preset (``--params rig``) with the seven default spread parameters and the
   valve's bandwidth and damping each moved by a seeded factor in [0.85, 1.15] (0.92-1.08 in the
   short mode), written to ``OUTDIR/truth.toml``; noise on at the preset's levels (1 um,
   0.05 MPa RMS).
2. **Logs.** ``ehopt simulate --params truth.toml --controller pid --out`` on the high-speed
   scenario (the fit log) and on the low-speed scenario with another noise seed (the validation
   log): the files exactly as the command writes them, 20 s at 1 kHz (``--short``: 2 s).
3. **Fit.** ``ehopt.identify`` from the preset's nominal values; each estimate is compared with
   the truth in units of its reported standard deviation (pass: within 3).
4. **Prediction.** The identified model on the validation log (parameters fixed, states fitted):
   position residual RMS against the noise level; with the position re-anchored at every segment
   (as in the fit) and as one trajectory over the whole log (the harder test; its drift is the
   random walk of the controller samples a 1 kHz log does not record, docs/identify.md).
5. **Chain.** Robust ``ehopt tune`` (``rbfsmeso-corrected``, lmi, ``--bound 6e-3``, then 1.5e-2
   if the tuner finds 6 mm infeasible, start gains ``studies/rig_start_gains.toml``) on the
   *identified* params over the *identified* spread (``--spread-file``: the working set, the
   search of the box, validation on fresh plants, the bound certified over the parameter box);
   if no bound works, the start gains go on, and the JSON says so. ``ehopt montecarlo
   --spread-file`` on the identified spread with those gains; and the same gains simulated on
   the *true* plant (which no step saw).

Writes ``identify_rig.json``, ``identify_rig.md`` and the commands' own folders
(``log-fit/``, ``log-validation/``, ``identified/``, ``tuned-BOUND/``, ``montecarlo/``,
``truth-run/``). ``--short``: 2 s logs, a 2 s tuning horizon, one robust round on 8 plants, 16
validation plants and 8 Monte Carlo samples (tests).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from ehopt.cli import main as ehopt
from ehopt.identify import identify, load_log
from ehopt.identify.output import write_result
from ehopt.identify.truth import moved_params
from ehopt.outputs import write_json
from ehopt.records import atomic_write_text, toml_dumps
from ehopt.rig import load_params

START_GAINS = Path(__file__).with_name("rig_start_gains.toml")
BOUNDS = (6e-3, 1.5e-2)
"""Bounds tried in turn for ``ehopt tune`` (max |e1| [m], simulated and certified)."""


def _run(args: list[str], allowed=(0,)) -> int:
    code = ehopt(args)
    if code not in allowed:
        raise SystemExit(f"ehopt {' '.join(args)} exited {code}")
    return code


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("outdir", type=Path)
    ap.add_argument("--short", action="store_true")
    ap.add_argument("--seed", type=int, default=2026)
    a = ap.parse_args(argv)
    out = a.outdir
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    duration = 2.0 if a.short else 20.0
    start = load_params("rig")
    truth, factors = moved_params(start, a.seed, 0.08 if a.short else 0.15)
    plant, rig = truth.plant, truth.rig
    truth_file = out / "truth.toml"
    atomic_write_text(truth_file, "# study truth: rig preset with moved parameters\n"
                      + toml_dumps({"plant": plant.to_dict(), "rig": rig.to_dict()}))
    val_file = out / "truth-validation.toml"
    atomic_write_text(val_file, toml_dumps({"plant": plant.to_dict(),
                                            "rig": rig.replace(seed=rig.seed + 7).to_dict()}))
    dur = ["--duration", f"{duration:g}"]
    _run(["simulate", "--params", str(truth_file), "--scenario", "high-speed", "--controller",
          "pid", *dur, "--out", str(out / "log-fit")])
    _run(["simulate", "--params", str(val_file), "--scenario", "low-speed", "--controller",
          "pid", *dur, "--out", str(out / "log-validation")])

    # 3. the fit (through the API, so the same result object gives the prediction)
    bw = start.rig.valve_bandwidth
    log = load_log(out / "log-fit" / "pid-high-speed.csv", start.plant, bw)
    val = load_log(out / "log-validation" / "pid-low-speed.csv", start.plant, bw)
    t0 = time.perf_counter()
    res = identify([log], start)
    fit_s = time.perf_counter() - t0
    write_result(res, out / "identified")
    true_values = {**plant.to_dict(), **rig.to_dict()}
    rows = []
    for name, e in res.estimates.items():
        truth = true_values[name]
        rows.append({"field": name, "unit": e["unit"], "start": e["start"], "truth": truth,
                     "estimate": e["value"], "std": e["std"],
                     "error_sigma": (e["value"] - truth) / e["std"] if e["std"] else None,
                     "relative_error": e["value"] / truth - 1.0})
    within = all(r["error_sigma"] is not None and abs(r["error_sigma"]) <= 3.0 for r in rows)

    # 4. prediction on the validation log
    pred = res.predict(val)
    pred_all = res.predict(val, continuity="all")

    # 5. the chain on the identified model
    tune_dur = dur if a.short else []
    robust = (["--samples", "8", "--validate", "16", "--rounds", "1"] if a.short
              else ["--samples", "64", "--validate", "200", "--rounds", "3"])
    attempts = []
    gains = START_GAINS
    tuned = {}
    for bound in BOUNDS:  # the README's 6 mm first; a looser bound if the tuner finds it infeasible
        code = _run(["tune", "--controller", "rbfsmeso-corrected", "--bound", f"{bound:g}",
                     "--method", "lmi", "--params", str(out / "identified" / "params.toml"),
                     "--gains", str(START_GAINS), *tune_dur,
                     "--spread-file", str(out / "identified" / "spread.toml"), *robust,
                     "--out", str(out / f"tuned-{bound:g}")], allowed=(0, 1))
        attempts.append({"bound_m": bound, "exit_code": code})
        if code == 0:
            tuned = json.loads((out / f"tuned-{bound:g}" / "tuning.json").read_text())
            gains = out / f"tuned-{bound:g}" / "gains.toml"
            break
    n_mc = 8 if a.short else 64
    _run(["montecarlo", "--controller", "rbfsmeso-corrected", "--gains",
          str(gains), "--params", str(out / "identified" / "params.toml"),
          "--spread-file", str(out / "identified" / "spread.toml"), "--n", str(n_mc),
          "--scenario", "high-speed", *dur, "--out", str(out / "montecarlo")])
    mc = json.loads((out / "montecarlo" / "montecarlo.json").read_text())
    _run(["simulate", "--params", str(truth_file), "--controller", "rbfsmeso-corrected",
          "--gains", str(gains), "--scenario", "high-speed", *dur,
          "--out", str(out / "truth-run")])
    truth_run = json.loads((out / "truth-run" / "rbfsmeso-corrected-high-speed.json").read_text())

    summary = {
        "short": a.short, "seed": a.seed, "duration_s": duration, "factors": factors,
        "fit": {"rows": rows, "all_within_3_sigma": within, "status": res.status,
                "iterations": res.iterations, "fit_s": fit_s, "compile_s": res.compile_s,
                "noise": res.noise, "warnings": res.warnings},
        "prediction": {"log": val.name, "segments": {"rms": pred.rms, "ratio": pred.ratio},
                       "one_trajectory": {"rms": pred_all.rms, "ratio": pred_all.ratio}},
        "chain": {
            "robust_tuning": "ehopt tune --spread-file on the identified spread",
            "tune_validation": tuned.get("validation"),
            "tune_attempts": attempts,
            "tune_bound_m": attempts[-1]["bound_m"] if tuned else None,
            "gains_file": str(gains),
            "tune_certified_bound_m": tuned.get("certified_bound_m"),
            "tune_status": tuned.get("status"),
            "tuned_gains": tuned.get("gains"),
            "montecarlo": {"n": mc["n"], "counts": mc["counts"],
                           "max_abs_error_m": mc["quantiles"]["max_abs_error_m"],
                           "spreads": mc["spreads"]},
            "true_plant_max_abs_error_m": truth_run["max_abs_error_m"],
        },
        "wall_s": time.perf_counter() - t_start,
    }
    write_json(out / "identify_rig.json", summary)
    atomic_write_text(out / "identify_rig.md", _markdown(summary))
    print(_markdown(summary))
    return 0


def _markdown(s: dict) -> str:
    lines = [f"# identify_rig ({'short' if s['short'] else 'full'}: {s['duration_s']:g} s logs)",
             "", "| field | unit | start | truth | estimate | std | error / std | rel. error |",
             "|---|---|---:|---:|---:|---:|---:|---:|"]
    for r in s["fit"]["rows"]:
        lines.append(f"| {r['field']} | {r['unit']} | {r['start']:.5g} | {r['truth']:.5g} | "
                     f"{r['estimate']:.5g} | {r['std']:.3g} | {r['error_sigma']:+.2f} | "
                     f"{100 * r['relative_error']:+.3f} % |")
    f = s["fit"]
    lines += ["", f"All within 3 sigma: {f['all_within_3_sigma']}; IPOPT {f['status']}, "
              f"{f['iterations']} iterations, fit {f['fit_s']:.3g} s (compile {f['compile_s']:.3g}"
              " s, cached after the first run)."]
    p = s["prediction"]
    for key, label in (("segments", "position re-anchored every segment"),
                       ("one_trajectory", "one trajectory")):
        rms, ratio = p[key]["rms"], p[key]["ratio"]
        lines.append(f"Validation log ({label}): y residual RMS {1e6 * rms['y']:.3g} um = "
                     f"{ratio['y']:.3g}x the noise; p1 {ratio.get('p1', 0):.3g}x, p2 "
                     f"{ratio.get('p2', 0):.3g}x.")
    c = s["chain"]
    mc = c["montecarlo"]["max_abs_error_m"]
    cb = c["tune_certified_bound_m"]
    tb = c["tune_bound_m"]
    tried = ", ".join(f"{1e3 * t['bound_m']:g} mm: exit {t['exit_code']}"
                      for t in c["tune_attempts"])
    lines += ["", f"Chain: {c['robust_tuning']}. Tune attempts ({tried}); gains used "
              f"{c['gains_file']}; certified bound {'none' if cb is None else f'{1e3 * cb:.4g} mm'}"
              f" (bound {'-' if tb is None else f'{1e3 * tb:g} mm'}); Monte Carlo on "
              f"the identified spread ({c['montecarlo']['n']} plants, "
              f"{c['montecarlo']['counts']['failed']} failed): max |e1| median "
              f"{1e3 * mc['median']:.4g} mm, max {1e3 * mc['max']:.4g} mm; on the true plant "
              f"{1e3 * c['true_plant_max_abs_error_m']:.4g} mm.", ""]
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
