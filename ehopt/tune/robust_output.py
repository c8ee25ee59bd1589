"""``ehopt tune --spread ...``: run the robust loop, print its phases, write its result set.

The result set (``tune``, one :class:`ehopt.outputs.ResultFolder` commit) holds ``tuning.json``
(the nominal tune's fields plus ``robust``, ``validation`` and ``start``), ``tuning.png`` (solver
iterations and the outer rounds), ``gains.toml`` when feasible, the validation's three worst
plants ``validation-worst-<rank>.toml``, and on an infeasible request ``worst-plant.toml``: params
files (``[plant]``, ``[nominal]``, ``[rig]``) that ``ehopt simulate --params`` re-runs. An
infeasible request writes no ``gains.toml``; the gains its worst plant was judged with go to
``worst-plant-gains.toml``, which the plant's re-run command names (without them ``simulate``
would run the controller's defaults, which limit-cycle on the rig, not the binding figure).
"""

from __future__ import annotations

import sys
import time

from ..outputs import ResultFolder, dumps_json, provenance, write_json
from ..robust.plantfile import rerun_command, write_plant_file
from .outer import RobustInfeasible, plant_summary, robust_tune
from .validation import BETA, epsilon

__all__ = ["run_robust", "robust_json", "write_robust"]

EXIT_INFEASIBLE = 1


def _rerun(problem, scenario: str, params_file: str, gains_file: str | None) -> str:
    return rerun_command(problem.controller, scenario, params_file, gains_file,
                         duration=problem.duration)


def robust_json(robust, start=None) -> dict:
    """``tuning.json`` of a robust run (without the files' names, added by :func:`write_robust`)."""
    out = robust.outcome
    pb = out.problem
    data = out.to_json()
    unc = robust.uncertainty
    data["robust"] = {
        "uncertainty": unc.to_dict(),
        "objective_over_set": "worst case (largest over the working set's frozen models)",
        "rounds": robust.rounds,
        "working_set": [{"index": k, **plant_summary(w.plant, w.rig, pb.model)}
                        for k, w in enumerate(robust.working)],
        "working_set_figures": [[e.summary() for e in evs] for evs in out.working_after],
        "phases_s": robust.phases,
        "wall_s": robust.wall_s,
        "loop_bandwidth_limit_rad_s": pb.loop_bandwidth_max,
        "adaptation": robust.adaptation,
    }
    v = robust.validation
    if v is not None:
        vd = v.to_dict()
        vd["worst"] = [{"index": w["index"], "scenario": w["scenario"], "score": w["score"],
                        "scenarios": {r["scenario"]: {k: r[k] for k in ("max_abs_error_m",
                                                                          "max_abs_u", "status")}
                                      for r in w["rows"]},
                        "plant": plant_summary(w["plant"], w["rig"], pb.model)}
                       for w in v.worst]
        data["validation"] = vd
    else:
        data["validation"] = None
    if start is not None:
        data["start"] = start.to_dict()
    return data


def write_robust(out, robust, data: dict, worst_plant=None, gains_written: bool = True) -> None:
    """The result set (see the module docstring)."""
    from ..plotting import save_figure
    from .certify import write_claims
    from .plot import plot_robust

    pb = robust.outcome.problem
    gains_file = str(out / "gains.toml") if gains_written else None
    with ResultFolder(out, "tune") as tmp:
        if robust.validation is not None:
            for rank, (w, entry) in enumerate(zip(robust.validation.worst,
                                                  data["validation"]["worst"]), 1):
                name = f"validation-worst-{rank}.toml"
                cmd = _rerun(pb, w["scenario"], str(out / name), gains_file)
                write_plant_file(tmp / name, w["plant"], pb.model,
                                 f"validation plant {w['index']} (seed "
                                 f"{robust.validation.seed}), worst rank {rank}\nre-run: {cmd}",
                                 rig=None if w["rig"].is_ideal else w["rig"])
                entry["params_file"], entry["command"] = name, cmd
        if worst_plant is not None:
            plant, rig, scenario, binding = worst_plant
            cmd = _rerun(pb, scenario, str(out / "worst-plant.toml"),
                         str(out / "worst-plant-gains.toml"))
            write_plant_file(tmp / "worst-plant.toml", plant, pb.model,
                             f"plant on which the binding constraint binds\nre-run (with the "
                             f"gains of tuning.json, worst-plant-gains.toml): {cmd}",
                             rig=None if rig.is_ideal else rig)
            robust.outcome.gains.to_toml(tmp / "worst-plant-gains.toml")
            name, value, limit, unit = binding
            data["worst_plant"] = {"params_file": "worst-plant.toml",
                                   "gains_file": "worst-plant-gains.toml", "command": cmd,
                                   "scenario": scenario, "binding_constraint": name,
                                   "value": value, "limit": limit, "unit": unit,
                                   "plant": plant_summary(plant, rig, pb.model)}
        write_json(tmp / "tuning.json", data)
        save_figure(plot_robust(robust), tmp / "tuning.png")
        if gains_written:
            robust.outcome.gains.to_toml(tmp / "gains.toml")
        if robust.outcome.certified_after and pb.require_certificate:  # re-provable claims
            write_claims(tmp / "claims", robust.outcome.certified_after)


def _scenario_of(binding_name: str, problem) -> str:
    for s in problem.scenarios:
        if f"({s.name}" in binding_name:
            return s.name
    return problem.scenarios[-1].name


def run_robust(args, problem, unc, start, out, opts) -> int:
    """The command's robust branch: phases on stderr, summary on stdout, exit 0 or 1."""
    clock = time.perf_counter()

    def report(phase, msg):
        print(f"ehopt tune [{time.perf_counter() - clock:6.1f} s] {phase}: {msg}",
              file=sys.stderr, flush=True)

    try:
        robust = robust_tune(problem, unc, args.method, report=report, solver_options=opts)
        code, message, worst = 0, None, None
    except RobustInfeasible as exc:
        robust, code, message = exc.robust, EXIT_INFEASIBLE, str(exc)
        plant, rig = exc.plant
        worst = (plant, rig, _scenario_of(exc.binding[0], problem), exc.binding)
    data = robust_json(robust, start)
    data["feasible"] = code == 0
    data["provenance"] = provenance(plant=problem.model, gains=robust.gains,
                                    controller=problem.controller)
    if out is not None:
        write_robust(out, robust, data, worst, gains_written=code == 0)
    if args.json:
        print(dumps_json(data))
    else:
        _summary(robust, data)
    if message:
        print(f"ehopt tune: {message}"
              + (f"; worst plant written to {out / 'worst-plant.toml'}" if out else ""),
              file=sys.stderr)
    return code


def _summary(robust, data) -> None:
    out = robust.outcome
    print(f"robust tune: {len(robust.rounds)} round(s), working set {len(robust.working)} "
          f"plant(s); phases " + ", ".join(f"{k[:-2]} {v:.1f} s"
                                           for k, v in robust.phases.items()))
    cb = out.certified_bound_m
    print(f"certified |e1| bound {'none' if cb is None else f'{1e3 * cb:.4g} mm'}; gains "
          + ", ".join(f"{n} = {getattr(out.gains, n):.4g}" for n in out.problem.names))
    v = robust.validation
    if v is None:
        return
    for name, s in v.per_scenario.items():
        q = s["quantiles"]["max_abs_error_m"]
        a = s["quantiles"]["rms_du_dt"]
        print(f"validation {name}: max |e1| median {1e3 * q['median']:.4g}, 95 % "
              f"{1e3 * q['p95']:.4g}, 99 % {1e3 * q['p99']:.4g}, max {1e3 * q['max']:.4g} mm; "
              f"{s['failed']} failed, {s['above_bound']} above the bound; activity median "
              f"{a['median']:.4g} V/s")
    print(v.statement())
    print(f"scenario approach: epsilon = ln(1/beta)/N = {100 * epsilon(v.n, BETA):.3g} % for "
          f"beta = {BETA:g}, N = {v.n}"
          + ("" if v.violations == 0 else f" (NOT supported: {v.violations} violations)"))
