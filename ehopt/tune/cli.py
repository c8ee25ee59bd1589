"""``ehopt tune``: arguments, validation before any computation, and the output folder.

Registered from :mod:`ehopt.cli` by :func:`add_parser`. The output folder is checked before any
computation and the outputs are written as one result set (``tune``) through
:class:`ehopt.outputs.ResultFolder`: ``gains.toml`` only when the result is feasible, so an
infeasible run also removes a previous run's gains (they belong to the same set).
"""

from __future__ import annotations

import importlib
import math
import sys
from pathlib import Path

from ..errors import InputError
from ..outputs import ResultFolder, check_output_dir, dumps_json, provenance, write_json

__all__ = ["add_parser", "write_outputs"]

EXIT_INFEASIBLE = 1


def add_parser(sub) -> None:
    from ..cli_help import add_subcommand, lazy_help, names_help

    p = add_subcommand(
        sub,
        "tune",
        "optimise controller gains under bounded-error constraints (simulated and certified "
        "max |e1| <= E_MAX)",
        example="ehopt tune --bound 6e-3 --params rig --gains studies/rig_start_gains.toml "
                "--out tuned",
        exit_codes={0: "tuned: gains.toml, tuning.json and tuning.png written (with --out)",
                    EXIT_INFEASIBLE: "infeasible: no gain set met every constraint; the binding "
                    "one is named on stderr, tuning.json and tuning.png written, no gains.toml "
                    "(a previous run's is removed)"},
        details="Constraints, solvers and the fields of tuning.json: docs/tuning.md.",
    )
    p.add_argument("--controller", default="rbfsmeso-corrected",
                   help=names_help("ehopt.controllers", "controller_names"))
    p.add_argument("--scenario", action="append", metavar="NAME",
                   help=names_help("ehopt.scenarios", "scenario_names",
                                   " or FILE.toml (repeat; default: both)"))
    p.add_argument("--bound", type=float, required=True, metavar="E_MAX",
                   help="bound on the simulated and the certified max |e1| [m]")
    p.add_argument("--objective", default="activity",
                   help=names_help("ehopt.tune.formulation", "OBJECTIVES"))
    p.add_argument("--method", default="lmi", help=names_help("ehopt.tune.formulation", "METHODS"))
    p.add_argument("--vary", metavar="LIST", help=lazy_help(lambda: (
        "gains to tune with optional lo:hi bounds, e.g. k1,c_e1=1:50,omega_e (default: "
        + ",".join(importlib.import_module("ehopt.tune.formulation").DEFAULT_VARY)
        + ", those the law has; bounds start/100:100 start)")))
    p.add_argument("--params", metavar="FILE|rig",
                   help="plant (and rig) parameters: TOML with [plant] and [rig], or the "
                        "preset rig")
    p.add_argument("--gains", metavar="FILE", help="start gains, TOML with a [gains] table")
    p.add_argument("--valve-bandwidth", type=float, metavar="HZ",
                   help="servo-valve bandwidth [Hz]: loop crossover <= half of it "
                        "(default: the rig's valve; none for an ideal valve)")
    p.add_argument("--duration", type=float, metavar="S",
                   help="simulated time per scenario [s] (default: the scenario's own)")
    p.add_argument("--max-iter", type=int, default=None, metavar="N",
                   help="solver iterations per solve (default: 30)")
    p.add_argument("--out", type=Path, metavar="DIR", help="write gains.toml, tuning.json, PNG")
    p.add_argument("--json", action="store_true", help="print tuning.json's content")
    p.set_defaults(func=run_command)


def _problem(args):
    from ..controllers.gainsfile import controller_and_gains as _controller_and_gains
    from ..rig import load_params
    from .formulation import METHODS, TuningProblem

    if args.method not in METHODS:
        raise InputError("--method", args.method, f"one of {', '.join(METHODS)}")
    for name in ("duration", "valve_bandwidth"):
        v = getattr(args, name)
        if v is not None and not (math.isfinite(v) and v > 0):
            unit = "s" if name == "duration" else "Hz"
            raise InputError(f"--{name.replace('_', '-')}", v, f"a finite number > 0 {unit}")
    if args.max_iter is not None and args.max_iter < 1:
        raise InputError("--max-iter", args.max_iter, "a whole number >= 1")
    controller, start = _controller_and_gains(args.controller, args.gains)
    params = load_params(args.params)
    wv = None if args.valve_bandwidth is None else 2 * math.pi * args.valve_bandwidth
    problem = TuningProblem.create(
        controller.name, scenarios=tuple(args.scenario or ("low-speed", "high-speed")),
        bound=args.bound, objective=args.objective, vary=args.vary, start=start,
        plant=params.plant, rig=params.rig, valve_bandwidth=wv, duration=args.duration,
    )
    _check_budget(problem)
    return problem


def _check_budget(problem) -> None:
    """Every fine-grid run within the simulators' step and memory budgets, and at least one
    controller sample long (checked before anything is compiled)."""
    from ..runplan import check_scenario_fits, plan_run

    step = max(problem.dt, problem.rig.control_period(problem.dt))
    for sc in problem.scenarios:
        check_scenario_fits(problem.plant, sc)
        duration = problem.duration or sc.duration
        if duration < step:
            raise InputError("--duration", duration,
                             f"at least one controller sample ({step:g} s)")
        plan_run(dt=problem.dt, duration=duration, n_signals=80, dt_field="dt",
                 force_option=None)


def run_command(args) -> int:
    from ..progress import Progress
    from .run import Infeasible, tune

    problem = _problem(args)
    out = check_output_dir(args.out) if args.out is not None else None
    bar = Progress(1.0, f"tune/{args.method}")
    opts = {} if args.max_iter is None else {"max_iter": args.max_iter}

    def progress(k, total):
        bar.update(min(k / max(total, 1), 1.0))

    try:
        outcome = tune(problem, args.method, progress=progress, solver_options=opts)
        code, message = 0, None
    except Infeasible as exc:
        outcome, code, message = exc.outcome, EXIT_INFEASIBLE, str(exc)
    bar.close()
    data = outcome.to_json()
    data["provenance"] = provenance(plant=problem.plant, gains=outcome.gains,
                                    controller=problem.controller)
    if out is not None:
        write_outputs(out, outcome, data)
    if args.json:
        print(dumps_json(data))
    else:
        _summary(outcome)
    if message:
        print(f"ehopt tune: {message}", file=sys.stderr)
    return code


def _summary(outcome) -> None:
    for b, a in zip(outcome.before, outcome.after):
        print(f"{a.scenario}: max |e1| {1e6 * b.max_abs_error_m:.4g} -> "
              f"{1e6 * a.max_abs_error_m:.4g} um, activity {b.activity:.4g} -> "
              f"{a.activity:.4g} V/s, max |u| {b.max_abs_u:.3g} -> {a.max_abs_u:.3g} V")
    cb = outcome.certified_bound_m
    print(f"certified |e1| bound {'none' if cb is None else f'{1e6 * cb:.4g} um'} "
          f"(limit {1e6 * outcome.problem.bound:.4g} um); gains "
          + ", ".join(f"{n} = {getattr(outcome.gains, n):.4g}" for n in outcome.problem.names)
          + f"; {outcome.wall_s:.3g} s")


def write_outputs(out: Path, outcome, data: dict) -> None:
    """tuning.json and tuning.png always, gains.toml only when feasible, the step-1 claims and
    their certificates in claims/ (``ehopt verify DIR/claims``); one result set."""
    from ..plotting import save_figure
    from .certify import write_claims
    from .plot import plot_iterations

    with ResultFolder(out, "tune") as tmp:
        write_json(tmp / "tuning.json", data)
        save_figure(plot_iterations(outcome), tmp / "tuning.png")
        if outcome.feasible:
            outcome.gains.to_toml(tmp / "gains.toml")
        if outcome.certified_after:  # the claims behind certified_bound_m, re-provable
            write_claims(tmp / "claims", outcome.certified_after)
