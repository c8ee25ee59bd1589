"""``ehopt tune``: arguments, validation before any computation, and the output folder.

Registered from :mod:`ehopt.cli` by :func:`add_parser`. The output folder is checked before any
computation and the outputs are written as one result set (``tune``) through
:class:`ehopt.outputs.ResultFolder`: ``gains.toml`` only when the result is feasible, so an
infeasible run also removes a previous run's gains (they belong to the same set).
"""

from __future__ import annotations

import importlib
import math
import os
import sys
from pathlib import Path

from ..errors import InputError
from ..outputs import ResultFolder, check_output_dir, dumps_json, provenance, write_json

__all__ = ["add_parser", "write_outputs"]

EXIT_INFEASIBLE = 1
ROBUST_DEFAULTS = {"samples": 128, "seed": 0, "rounds": 6, "validate": 1000}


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
                    "(a previous run's is removed); a robust tune also writes worst-plant.toml "
                    "and worst-plant-gains.toml, which ehopt simulate re-runs"},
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
    p.add_argument("--input-limit", type=float, metavar="F", default=None,
                   help="max |u| <= F u_max on every run, 0 < F <= 1 (default 0.8; the API's "
                        "InputLimit)")
    p.add_argument("--duration", type=float, metavar="S",
                   help="simulated time per scenario [s] (default: the scenario's own)")
    p.add_argument("--max-iter", type=int, default=None, metavar="N",
                   help="solver iterations per solve (default: 30)")
    p.add_argument("--spread", type=float, metavar="S",
                   help="robust tune: relative spread S (uniform +-S) of the seven default plant "
                        "parameters (as ehopt montecarlo)")
    p.add_argument("--spread-file", metavar="FILE",
                   help="robust tune: TOML [spread] table (plant and rig fields, as ehopt "
                        "montecarlo; replaces --spread for the parameters it names)")
    p.add_argument("--samples", type=int, metavar="N",
                   help="robust tune: plants of each round's batched Monte Carlo (default 128)")
    p.add_argument("--seed", type=int, metavar="K",
                   help="robust tune: seed of the tuning samples (validation uses another)")
    p.add_argument("--rounds", type=int, metavar="R",
                   help="robust tune: outer rounds (tune on the set, search the box) at most")
    p.add_argument("--validate", type=int, metavar="N",
                   help="robust tune: fresh plants of the validation (default 1000)")
    p.add_argument("--workers", type=int, metavar="W",
                   help="robust tune: Monte Carlo worker processes (default: one per core)")
    p.add_argument("--certified-bound", type=float, metavar="E",
                   help="limit of the certified |e1| bound [m] (default: --bound)")
    p.add_argument("--no-certificate", action="store_true",
                   help="do not require the certified bound (laws the step-1 claim does not "
                        "cover, e.g. rbfsmeso-adaptive)")
    p.add_argument("--out", type=Path, metavar="DIR", help="write gains.toml, tuning.json, PNG")
    p.add_argument("--json", action="store_true", help="print tuning.json's content")
    p.add_argument("--force", action="store_true",
                   help="run a job estimated above the budget (1 h, 2 GB) anyway")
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
    f = args.input_limit
    if f is not None and not (math.isfinite(f) and 0 < f <= 1):
        raise InputError("--input-limit", f, "a fraction of u_max in (0, 1]")
    if args.max_iter is not None and args.max_iter < 1:
        raise InputError("--max-iter", args.max_iter, "a whole number >= 1")
    controller, start = _controller_and_gains(args.controller, args.gains)
    params = load_params(args.params)
    wv = None if args.valve_bandwidth is None else 2 * math.pi * args.valve_bandwidth
    if args.certified_bound is not None and args.method != "lmi":
        raise InputError("--certified-bound", args.certified_bound, "only with --method lmi")
    problem = TuningProblem.create(
        controller.name, scenarios=tuple(args.scenario or ("low-speed", "high-speed")),
        bound=args.bound, objective=args.objective, vary=args.vary, start=start,
        plant=params.plant, rig=params.rig, valve_bandwidth=wv, duration=args.duration,
        certified_max=args.certified_bound, require_certificate=not args.no_certificate,
        **({} if f is None else {"u_margin": f}),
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


FINE_EVALUATIONS = 4
"""Fine-grid evaluations of every scenario in a nominal tune's estimate: the start and up to
three outer runs' results (:func:`ehopt.tune.run.tune`; the NLP's windows are not counted)."""


BYTES_PER_PLANT = 400
"""Memory kept per batched plant of a robust tune [bytes]: its figures, sampled parameters and
status (as ``ehopt montecarlo``'s per-sample estimate)."""


def estimate(problem, unc, *, force: bool = False):
    """Run time and memory of the tune (:func:`ehopt.runplan.plan_job`), before anything is built.

    Counted: :data:`FINE_EVALUATIONS` single fine-grid runs per scenario; for a robust tune also,
    per scenario, every round's batched analysis (at most :func:`ehopt.tune.robust.candidates_max`
    plants: samples, corners, refined and flipped ones),
    the working set's single runs (one plant more each round) and the batched validation. Solver
    and certificate times are not counted, so the estimate is a lower bound.

    Raises
    ------
    InputError
        The job is above the budget and ``force`` is not set (one line with the estimate).
    """
    from ..runplan import plan_job, run_seconds

    rig = not problem.rig.is_ideal
    n_scen = len(problem.scenarios)
    steps = sum(math.ceil((problem.duration or sc.duration) / problem.dt - 1e-9)
                for sc in problem.scenarios) // max(n_scen, 1)
    single = run_seconds(problem.controller, rig, "single", steps)
    batch = run_seconds(problem.controller, rig, "batch", steps)
    runs_single = FINE_EVALUATIONS * n_scen
    runs_batch, workers, field, value = 0, 1, "--bound", problem.bound
    if unc is not None:
        from .robust import candidates_max

        analysis = unc.rounds * candidates_max(unc, n_scen) * n_scen
        validation = unc.validate * n_scen
        runs_single += sum(range(2, unc.rounds + 2)) * n_scen  # the working set grows by one
        runs_batch = analysis + validation
        workers = unc.workers or os.cpu_count() or 1
        field, value = (("--validate", unc.validate) if validation >= analysis
                        else ("--samples", unc.samples))
    runs = runs_single + runs_batch
    # the single runs go one after the other (fixed_s); the batches share the workers
    return plan_job(runs=runs, steps=runs * steps, step_seconds=runs_batch * batch,
                    workers=workers, fixed_s=runs_single * single,
                    bytes_estimate=runs_batch * BYTES_PER_PLANT, force=force, field=field,
                    value=value)


def _uncertainty(args, problem):
    """The robust request (None without --spread/--spread-file), checked before any work."""
    from ..robust.spreads import SpreadSet
    from .robust import Uncertainty

    if args.spread is None and args.spread_file is None:
        for name in ("samples", "seed", "rounds", "validate", "workers"):
            if getattr(args, name) is not None:
                raise InputError(f"--{name}", getattr(args, name), "a robust tune (--spread or "
                                 "--spread-file)")
        return None
    if args.method != "lmi":
        raise InputError("--method", args.method, "lmi for a robust tune (the NLP route tunes "
                         "on one plant)")
    values = {}
    for name, lo in (("samples", 8), ("seed", 0), ("rounds", 1), ("validate", 1)):
        v = getattr(args, name)
        v = ROBUST_DEFAULTS[name] if v is None else v
        if v < lo:
            raise InputError(f"--{name}", v, f"a whole number >= {lo}")
        values[name] = v
    if args.workers is not None and args.workers < 1:
        raise InputError("--workers", args.workers, "a whole number >= 1")
    spreads = SpreadSet()
    if args.spread is not None:
        spreads = SpreadSet.uniform(args.spread)
    if args.spread_file is not None:
        spreads = spreads.merged(SpreadSet.from_toml(args.spread_file))
    if not spreads.spreads:
        raise InputError("--spread-file", args.spread_file, "a [spread] table naming at least "
                         "one parameter")
    spreads.check(problem.model, problem.rig)
    return Uncertainty(spreads, workers=args.workers, **values)


def run_command(args) -> int:
    from ..progress import Progress
    from .run import Infeasible, tune
    from .start import stabilising_start

    problem = _problem(args)
    unc = _uncertainty(args, problem)
    out = check_output_dir(args.out) if args.out is not None else None
    plan = estimate(problem, unc, force=args.force)
    if plan.seconds > 60:  # said before the work starts (montecarlo does the same)
        rounds = "" if unc is None else f" if all {unc.rounds} rounds run"
        print(f"ehopt tune: estimated {plan.describe()}{rounds} (solver and certificate "
              "time not counted)", file=sys.stderr, flush=True)
    opts = {} if args.max_iter is None else {"max_iter": args.max_iter}
    if unc is not None:
        from .outer import robust_problem

        problem = robust_problem(problem, unc)  # the slowest valve's limit, for the start too
    problem, start = stabilising_start(problem)
    if start.changed or start.factor != 1.0 or start.message.startswith("start: no"):
        print(f"ehopt tune: {start.message}", file=sys.stderr)
    if unc is not None:
        from .robust_output import run_robust

        return run_robust(args, problem, unc, start, out, opts)
    bar = Progress(1.0, f"tune/{args.method}")

    def progress(k, total):
        bar.update(min(k / max(total, 1), 1.0))

    try:
        outcome = tune(problem, args.method, progress=progress, solver_options=opts)
        code, message = 0, None
    except Infeasible as exc:
        outcome, code, message = exc.outcome, EXIT_INFEASIBLE, str(exc)
    bar.close()
    data = outcome.to_json()
    data["start"] = start.to_dict()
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
        if outcome.certified_after and outcome.problem.require_certificate:  # re-provable
            write_claims(tmp / "claims", outcome.certified_after)
