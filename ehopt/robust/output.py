"""Write a Monte Carlo result: JSON summary, per-sample CSV, histograms, worst-case plant files.

Everything goes into a temporary folder swapped into place at the end
(:class:`ehopt.outputs.ResultFolder`), so an interrupted run never leaves a half-written result.
:func:`check_out_dir` validates the folder before any computation.
"""

from __future__ import annotations

import io
import json
import math
import os
from pathlib import Path

import numpy as np

from ..sim.batch import METRICS
from .montecarlo import MonteCarloResult
from .plantfile import rerun_command, write_plant_file

__all__ = ["check_out_dir", "summary", "write_result", "UNITS"]

UNITS = {"max_abs_error_m": "m", "rms_error_m": "m", "max_abs_u": "V", "eso_max_error_N": "N",
         "rms_du_dt": "V/s"}
LABELS = {
    "max_abs_error_m": "max |e1| [mm]",
    "rms_error_m": "RMS e1 [mm]",
    "max_abs_u": "max |u| [V]",
    "eso_max_error_N": "max |ESO error| [N]",
    "rms_du_dt": "RMS du/dt [V/s]",
}
SCALE = {"max_abs_error_m": 1e3, "rms_error_m": 1e3, "max_abs_u": 1.0, "eso_max_error_N": 1.0,
         "rms_du_dt": 1.0}


def check_out_dir(out: str | os.PathLike) -> Path:
    """The output folder, validated before any computation (:func:`ehopt.outputs.check_output_dir`:
    not a file, not under a file or /proc, /sys, /dev, creatable and writable)."""
    from ..outputs import check_output_dir

    return check_output_dir(out, "--out")


def _finite(value):
    """JSON has no NaN: non-finite numbers become null."""
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    return value


def _rerun_command(res: MonteCarloResult, params_file: str, gains_file: str | None) -> str:
    spec = res.spec
    return rerun_command(spec.controller, spec.scenario.name, params_file, gains_file,
                         dt=spec.dt, duration=spec.duration)


def _rig_info(res: MonteCarloResult) -> dict | None:
    return None if res.spec.rig is None else res.spec.rig.to_dict()


def summary(res: MonteCarloResult, *, worst_files: dict | None = None,
            gains_file: str | None = None) -> dict:
    """The JSON summary (field names in docs/robust.md)."""
    spec = res.spec
    worst_files = worst_files or {}
    worst = []
    for i in res.worst():
        name = worst_files.get(i)
        worst.append({
            "index": i,
            **{k: res.metrics[k][i] for k in METRICS},
            "plant": _changed(res, i),
            "params_file": name,
            "command": _rerun_command(res, name, gains_file) if name else None,
        })
    failed = [{"index": i, "message": res.message[i], "plant": _changed(res, i),
               "params_file": worst_files.get(i)} for i in res.failed()]
    nominal_e = res.nominal["max_abs_error_m"] if res.nominal else float("nan")
    q = res.quantiles()
    return _finite({
        "controller": spec.controller,
        "scenario": spec.scenario.name,
        "n": spec.n,
        "seed": spec.seed,
        "spreads": spec.spreads.to_list(),
        "gains": spec.gains.to_dict(),
        "counts": {"ok": int(res.ok.sum()), "failed": len(res.failed())},
        "quantiles": q,
        "nominal": res.nominal,
        "worst_to_nominal": q["max_abs_error_m"]["max"] / nominal_e if nominal_e else None,
        "worst": worst,
        "failed": failed,
        "units": UNITS,
        "rig": _rig_info(res),
        **{k: res.info[k] for k in ("method", "dt", "output_dt", "duration", "backend",
                                     "workers", "scheduler", "jobs", "batch", "wall_s",
                                     "compute_s", "runs_per_s")},
        **{k: res.info[k] for k in ("backend_detail", "fallback_reason") if k in res.info},
    })


def _changed(res: MonteCarloResult, i: int) -> dict:
    plant, out = res.spec.plant(i), {}
    rig = res.spec.rig_of(i) if res.spec.has_rig else None
    for s in res.spec.spreads.spreads:
        out[s.parameter] = getattr(rig if s.on_rig else plant, s.parameter)
    if rig is not None:
        out["rig_seed"] = rig.seed
    return out


def _histograms(res: MonteCarloResult, folder: Path) -> list[str]:
    from ..plotting import plt, save_figure

    names = []
    ok = res.ok
    for k in METRICS:
        v = np.asarray(res.metrics[k])[ok]
        v = v[np.isfinite(v)] * SCALE[k]
        if v.size == 0:
            continue
        fig, ax = plt.subplots(figsize=(6, 4))
        ax.hist(v, bins=min(50, max(5, int(np.sqrt(v.size)) + 1)), color="0.6", edgecolor="k")
        if res.nominal and res.nominal.get(k) is not None and math.isfinite(res.nominal[k]):
            ax.axvline(res.nominal[k] * SCALE[k], color="r", lw=1.5, label="nominal plant")
            ax.legend()
        ax.set_xlabel(LABELS[k])
        ax.set_ylabel("runs")
        spec = res.spec
        ax.set_title(f"{spec.controller} / {spec.scenario.name}: {len(v)} runs "
                     f"({len(res.failed())} failed)", fontsize=10)
        fig.tight_layout()
        save_figure(fig, folder / f"hist-{k}.png")
        names.append(f"hist-{k}.png")
    return names


def _samples_csv(res: MonteCarloResult) -> str:
    params = res.spec.spreads.parameters
    cols = ["index", "status", *METRICS, *params]
    buf = io.StringIO()
    buf.write(",".join(cols) + "\n")
    for i in range(res.spec.n):
        changed = _changed(res, i)
        vals = [str(i), res.status[i]]
        vals += [repr(float(res.metrics[k][i])) for k in METRICS]
        vals += [repr(float(changed[p])) for p in params]
        buf.write(",".join(vals) + "\n")
    return buf.getvalue()


def write_result(res: MonteCarloResult, out: str | os.PathLike, *,
                 gains_file: str | None = None) -> tuple[dict, list[Path]]:
    """Write everything into ``out`` as one result set (:class:`ehopt.outputs.ResultFolder`:
    a temporary folder swapped into place, a rerun replaces exactly its previous files);
    returns (summary, files)."""
    from ..outputs import ResultFolder

    out = check_out_dir(out)
    with ResultFolder(out, "montecarlo") as tmp:
        worst_files = {}
        for rank, i in enumerate(res.worst(), start=1):
            worst_files[i] = f"worst-{rank}-sample-{i}.toml"
        for i in res.failed():
            worst_files[i] = f"failed-sample-{i}.toml"
        for i, name in worst_files.items():
            rig = res.spec.rig_of(i) if res.spec.has_rig else None
            write_plant_file(
                tmp / name, res.spec.plant(i), res.spec.nominal, rig=rig,
                comment=(f"ehopt montecarlo: sample {i} of seed {res.spec.seed} "
                         f"({res.status[i]}: {res.message[i]})\n[plant] is the true plant, "
                         "[nominal] the controller's model"),
            )
        data = summary(res, worst_files=worst_files, gains_file=gains_file)
        names = [*worst_files.values(), *_histograms(res, tmp)]
        (tmp / "samples.csv").write_text(_samples_csv(res))
        data["files"] = sorted(["montecarlo.json", "samples.csv", *names])
        (tmp / "montecarlo.json").write_text(json.dumps(data, indent=2, allow_nan=False) + "\n")
    return data, [out / n for n in data["files"]]
