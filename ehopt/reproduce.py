"""Reproduction of the paper's simulation results (section 3, Figs. 5-10): ``ehopt reproduce``.

Both scenarios are simulated with the PID baseline, the paper-faithful RBFSMESO law and the
corrected law. Every run is repeated with half the step, and the table states how much the maximum
error moved, so a figure that depends on the step (the chattering of the paper-faithful law under
an explicit method) is visible as such. ``stiff=True`` simulates the paper-faithful law with CVODES
(BDF) instead, which resolves its continuous-time solution but takes minutes.
"""

from __future__ import annotations

import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .outputs import ResultFolder, check_output_dir, provenance, write_json
from .params import PlantParams
from .progress import Progress
from .records import atomic_write_text
from .results import SimulationResult
from .scenarios import load_scenario
from .sim.single import Simulator

__all__ = ["PAPER_FIGURES", "RunSpec", "Reproduction", "reproduce", "eso_metrics", "error_text"]

PAPER_FIGURES = {
    "max_abs_error_m": {
        ("pid", "low-speed"): 0.42e-3,
        ("pid", "high-speed"): 2.8e-3,
        ("rbfsmeso", "low-speed"): 0.006e-3,
        ("rbfsmeso", "high-speed"): 0.0087e-3,
    },
    "eso_error_N": {
        ("low-speed", "step"): 50.0,
        ("low-speed", "sine"): 120.0,
        ("high-speed", "sine"): 666.0,
    },
}
"""Figures stated in the paper's text: maximum tracking errors [m], ESO errors [N]."""

CONVERGED = 0.01
"""Relative change of the maximum error under step halving below which a run counts converged."""


@dataclass(frozen=True)
class RunSpec:
    """One controller as reproduced: name, integration method and step."""

    controller: str
    method: str
    dt: float

    @property
    def paper_key(self) -> str:
        return "pid" if self.controller == "pid" else "rbfsmeso"


def default_runs(stiff: bool = False) -> list[RunSpec]:
    """PID and the corrected law at their recommended RK4 steps; the paper's law at 5e-6 s (RK4)
    or with CVODES when ``stiff``."""
    paper = RunSpec("rbfsmeso", "cvodes", 1e-3) if stiff else RunSpec("rbfsmeso", "rk4", 5e-6)
    return [RunSpec("pid", "rk4", 1e-4), paper, RunSpec("rbfsmeso-corrected", "rk4", 1e-4)]


def eso_metrics(result: SimulationResult, load_step_start: float, load_sine_start: float) -> dict:
    """Largest |ESO error| [N] overall, during the step load and during the sinusoidal load."""
    if "eso_error_N" not in result.output_names:
        return {}
    err, t = np.abs(result["eso_error_N"]), result.t
    step = (t >= load_step_start) & (t < load_sine_start)
    sine = t >= load_sine_start
    return {
        "eso_max_error_N": float(err.max()),
        "eso_step_max_error_N": float(err[step].max()) if step.any() else float("nan"),
        "eso_sine_max_error_N": float(err[sine].max()) if sine.any() else float("nan"),
    }


def error_text(row: dict) -> str:
    """Max |e| of a reproduction row in mm, to the digits its convergence supports: 4 significant
    digits, 3 when halving the step moves it by more than :data:`CONVERGED` (the paper-faithful
    law chatters at its step: its 4th digit differs between hosts whose libm differ in the last
    bits, 0.008178 and 0.008180 mm at high speed, same library versions)."""
    halving = row.get("halving_rel_change")
    digits = 3 if halving is not None and halving > CONVERGED else 4
    return f"{1e3 * row['max_abs_error_m']:.{digits}g}"


@dataclass
class Reproduction:
    """Outcome of :func:`reproduce`: one row per (controller, scenario) and the files written."""

    rows: list[dict]
    files: list[Path] = field(default_factory=list)
    wall_s: float = 0.0
    results: dict = field(default_factory=dict, repr=False)
    """The SimulationResult of every (controller, scenario), for the figures."""
    provenance: dict = field(default_factory=dict)

    @property
    def shortened(self) -> bool:
        """True when any run was shorter than its scenario (no comparison with the paper)."""
        return any(r.get("shortened") for r in self.rows)

    def table_markdown(self) -> str:
        """The reproduction table in Markdown, beside the paper's figures.

        Shortened runs (``--duration`` below the scenario's) are marked as such, and the
        comparisons that do not apply to them (paper figures, ESO windows not reached) are
        left out.
        """
        lines = [
            "| controller | scenario | method, dt [s] | max abs e [mm] | paper [mm] | vs paper | "
            "change at dt/2 | ESO step / sine max [N] | paper ESO [N] | wall [s] |",
            "|---|---|---|---|---|---|---|---|---|---|",
        ]
        for r in self.rows:
            paper = r["paper_max_abs_error_m"]
            ratio = r["max_abs_error_m"] / paper
            verdict = (
                f"{ratio:.2f}x above ({ratio:.3g})" if ratio > 1 else f"at or below ({ratio:.3g})"
            )
            paper_text = f"{1e3 * paper:.4g}"
            if r.get("shortened"):
                verdict = f"shortened to {r['duration']:g} of {r['scenario_duration']:g} s: n/a"
                paper_text = "-"
            halving = r.get("halving_rel_change")
            conv = (
                "n/a"
                if halving is None
                else (
                    f"{100 * halving:.2g} %" + ("" if halving <= CONVERGED else " (not converged)")
                )
            )
            eso = (
                "-"
                if "eso_step_max_error_N" not in r
                else f"{_newtons(r['eso_step_max_error_N'])} / "
                f"{_newtons(r['eso_sine_max_error_N'])}"
            )
            peso = r.get("paper_eso_N", "-") if not r.get("shortened") else "-"
            lines.append(
                f"| {r['controller']} | {r['scenario']} | {r['method']}, {r['dt']:g} | "
                f"{error_text(r)} | {paper_text} | {verdict} "
                f"| {conv} | {eso} | {peso} | {r['wall_s']:.2f} |"
            )
        return "\n".join(lines) + "\n"

    def write(self, folder: str | os.PathLike, plots: bool = True) -> list[Path]:
        """Write ``reproduction.md``, ``reproduction.json`` and the figures into ``folder``
        (directly: :func:`reproduce` and ``ehopt report`` call it inside a ResultFolder)."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        files = _figures(self.results, folder) if plots else []
        md = folder / "reproduction.md"
        atomic_write_text(md, _markdown(self))
        js = write_json(folder / "reproduction.json", self.to_json())
        return files + [md, js]

    def to_json(self) -> dict:
        return {
            "rows": self.rows,
            "shortened": self.shortened,
            "provenance": self.provenance,
            "wall_s": self.wall_s,
            "converged_threshold": CONVERGED,
            "paper": {
                "max_abs_error_m": {
                    f"{c}/{s}": v for (c, s), v in PAPER_FIGURES["max_abs_error_m"].items()
                },
                "eso_error_N": {
                    f"{s}/{p}": v for (s, p), v in PAPER_FIGURES["eso_error_N"].items()
                },
            },
        }


def _newtons(value) -> str:
    return "n/a" if value is None or not math.isfinite(value) else f"{value:.0f}"


def _paper_eso(scenario: str) -> str:
    figs = PAPER_FIGURES["eso_error_N"]
    parts = [
        f"{figs[(scenario, k)]:.0f}" if (scenario, k) in figs else "-" for k in ("step", "sine")
    ]
    return " / ".join(parts)


def reproduce(
    out: str | os.PathLike | None = None,
    *,
    runs: list[RunSpec] | None = None,
    scenarios: tuple[str, ...] = ("low-speed", "high-speed"),
    duration: float | None = None,
    halving: bool = True,
    plots: bool = True,
    progress: bool = False,
) -> Reproduction:
    """Simulate every run on every scenario, compare with the paper, write table and figures.

    Parameters
    ----------
    out : path, optional
        Folder for ``reproduction.md``, ``reproduction.json`` and the figures.
    runs : list of RunSpec, optional
        Controllers with their methods and steps; :func:`default_runs` by default.
    scenarios : tuple of str
        Scenario names.
    duration : float, optional
        Simulated time [s]; the scenarios' 20 s by default (shorter only for quick checks).
    halving : bool
        Repeat each fixed-step run at dt/2 and report the change of the maximum error.
    plots : bool
        Write PNG figures like the paper's Figs. 5-10.
    progress : bool
        Print one line per run on stderr when it is a terminal; off a terminal a status line
        over the whole job every 30 s (:class:`~ehopt.progress.Progress`), on long jobs only.
    """
    runs = default_runs() if runs is None else runs
    if out is not None:
        out = check_output_dir(out)  # before minutes of simulation, not after
    plant = PlantParams()
    start = time.perf_counter()
    rows, results = [], {}
    total = sum(len(scenarios) * (2 if halving and s.method != "cvodes" else 1) for s in runs)
    # off a terminal each run's own status (sim.single) shows only runs above 30 s, and the job
    # is a dozen shorter runs: one status over all of them (on a terminal each run draws a bar)
    status = Progress(total, "reproduce", enabled=progress and not sys.stderr.isatty())
    done = 0
    for spec in runs:
        sim = Simulator(spec.controller, dt=spec.dt, method=spec.method)
        half = (
            Simulator(spec.controller, dt=spec.dt / 2, method=spec.method)
            if halving and spec.method != "cvodes"
            else None
        )
        gains = sim.loop.controller.default_gains()
        for name in scenarios:
            sc = load_scenario(name)
            if progress and sys.stderr.isatty():
                print(f"reproduce: {spec.controller} / {name} ...", file=sys.stderr, flush=True)
            res = sim.run(plant, gains, sc, duration=duration)
            done += 1
            status.update(done)
            row = {
                "controller": spec.controller,
                "scenario": name,
                "method": spec.method,
                "dt": spec.dt,
                "status": res.status,
                "message": res.message,
                **res.metrics,
                "wall_s": res.info["wall_s"],
                "compile_s": sim.compile_s,
                "backend": sim.backend_detail,
                "steps": res.info["steps"],
                "duration": res.info["duration"],
                "scenario_duration": sc.duration,
                "shortened": bool(res.info["duration"] < sc.duration - 1e-9),
                "paper_max_abs_error_m": PAPER_FIGURES["max_abs_error_m"][(spec.paper_key, name)],
                "gains": gains.to_dict(),
            }
            row.update(eso_metrics(res, sc.load_step_start, sc.load_sine_start))
            if "eso_max_error_N" in row and not row["shortened"]:
                row["paper_eso_N"] = _paper_eso(name)
            if half is not None:
                res_half = half.run(plant, gains, sc, duration=duration)
                done += 1
                status.update(done)
                e0, e1 = res.metrics["max_abs_error_m"], res_half.metrics["max_abs_error_m"]
                row["halving_max_abs_error_m"] = e1
                row["halving_rel_change"] = float(abs(e0 - e1) / max(abs(e1), 1e-300))
            rows.append(row)
            results[(spec.controller, name)] = res
    status.close()
    repro = Reproduction(
        rows=rows,
        wall_s=time.perf_counter() - start,
        results=results,
        provenance=provenance(
            plant=plant,
            scenarios={name: load_scenario(name).to_dict() for name in scenarios},
            runs=[{"controller": r.controller, "method": r.method, "dt": r.dt} for r in runs],
            duration=duration,
        ),
    )
    if out is not None:
        with ResultFolder(out, "reproduce") as tmp:
            written = repro.write(tmp, plots=plots)
        repro.files = [Path(out) / p.name for p in written]
    return repro


def _markdown(repro: Reproduction) -> str:
    short = (
        "**Shortened run** (`--duration` below the scenarios' 20 s): the figures are not "
        "comparable with the paper's, which are therefore left out.\n\n"
        if repro.shortened
        else ""
    )
    prov = repro.provenance
    made = (
        f"\nMade by `{prov.get('command', '')}` with ehopt "
        f"{prov.get('versions', {}).get('ehopt', '?')}, CasADi "
        f"{prov.get('versions', {}).get('casadi', '?')} on {prov.get('created_utc', '?')}; "
        "plant parameters, scenarios and gains in reproduction.json.\n"
        if prov
        else ""
    )
    return (
        "# Reproduction of the paper's simulation results\n\n"
        + short
        + "Generated by `ehopt reproduce`. Paper figures from section 3 of the paper; the ESO "
        "columns give the largest |m (d1_hat - d1)| during the step load (5-15 s) and the "
        "sinusoidal load (from 15 s). 'change at dt/2' is the relative change of the maximum "
        f"error when the step is halved (converged below {100 * CONVERGED:g} %).\n\n"
        + repro.table_markdown()
        + f"\nTotal wall time {repro.wall_s:.1f} s. Backends: "
        + "; ".join(sorted({f"{r['controller']}: {r.get('backend', '?')}" for r in repro.rows}))
        + ".\n"
        + made
    )


def _figures(results: dict, folder: Path) -> list[Path]:
    from .plotting import plot_eso, plot_tracking, save_figure

    numbers = {
        ("pid", "low-speed"): 5,
        ("pid", "high-speed"): 8,
        ("rbf", "low-speed"): 6,
        ("rbf", "high-speed"): 9,
    }
    files = []
    for (ctrl, scen), res in results.items():
        fig_no = numbers[("pid" if ctrl == "pid" else "rbf", scen)]
        files.append(save_figure(plot_tracking(res), folder / f"fig{fig_no}_{ctrl}_{scen}.png"))
    for scen, fig_no in (("low-speed", 7), ("high-speed", 10)):
        for ctrl in ("rbfsmeso-corrected", "rbfsmeso"):
            if (ctrl, scen) in results:
                files.append(
                    save_figure(
                        plot_eso(results[(ctrl, scen)]), folder / f"fig{fig_no}_eso_{scen}.png"
                    )
                )
                break
    return files
