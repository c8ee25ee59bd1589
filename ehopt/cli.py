"""Command-line interface: ``ehopt simulate | derive | reproduce | verify | report | tune |
montecarlo | identify``.

Exit codes (every subcommand lists its own in ``ehopt NAME --help``): 0 success (for
``verify``: certified), 1 a run failed (``verify``: refuted), 2 bad input (one line on stderr,
no traceback, checked before any computation, output folders included), 3 ``verify`` undecided,
130 interrupted. Results are written as one set through :class:`ehopt.outputs.ResultFolder`.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .cli_help import HelpFormatter, add_subcommand, names_help, normalise_argv
from .errors import EhoptError, InputError
from .outputs import ResultFolder, check_output_dir, dumps_json, provenance, write_json

__all__ = ["main"]


class _UsageError(Exception):
    """A command line argparse rejected (unknown option, value of the wrong type)."""


class _Parser(argparse.ArgumentParser):
    """ArgumentParser whose errors are one line and exit with code 2 (no usage dump), with the
    house help format (defaults shown, :func:`~ehopt.cli_help.names_help` texts) by default."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str):
        raise _UsageError(f"{self.prog}: {message}")


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())


def _controller_and_gains(name: str, gains_file: str | None):
    """:func:`ehopt.controllers.gainsfile.controller_and_gains` (imported when a command runs)."""
    from .controllers.gainsfile import controller_and_gains

    return controller_and_gains(name, gains_file)


_CONTROLLERS = ("ehopt.controllers", "controller_names")
_SCENARIOS = ("ehopt.scenarios", "scenario_names")


def _simulate_args(sub) -> None:
    p = add_subcommand(
        sub,
        "simulate",
        "simulate one scenario with one controller and print its tracking figures",
        example="ehopt simulate --scenario high-speed --controller rbfsmeso-corrected --out run",
        exit_codes={
            0: "the run completed",
            1: "the run stopped early (a state not finite, a pressure outside [p_r, p_s]); "
            "the part before is still written",
        },
    )
    p.add_argument(
        "--scenario",
        default="low-speed",
        help=names_help(*_SCENARIOS, " or a scenario .toml file"),
    )
    p.add_argument("--controller", default="pid", help=names_help(*_CONTROLLERS))
    p.add_argument("--params", metavar="FILE|rig",
                   help="plant parameters and rig effects: TOML with [plant] and optional [rig] "
                   "and [nominal] (the controller's model, if it differs) tables, or the preset "
                   "name 'rig' (docs/rig.md)")
    p.add_argument("--gains", metavar="FILE", help="controller gains, TOML with a [gains] table")
    p.add_argument(
        "--duration",
        type=float,
        metavar="S",
        help="simulated time [s] (default: the scenario's, 20 s)",
    )
    p.add_argument(
        "--dt",
        type=float,
        metavar="S",
        help="integration step [s], <= --duration and >= 1e-9 (default: the controller's "
        "recommended step; for cvodes the largest step, 1e-3)",
    )
    p.add_argument("--method", default="rk4", help=names_help("ehopt.integrators", "method_names"))
    p.add_argument("--out", metavar="DIR", type=Path,
                   help="write trajectory (.npz, .csv), plot(s) and summary (.json) here")
    p.add_argument("--json", action="store_true", help="print one JSON object with the results")
    p.add_argument("--force", action="store_true",
                   help="run even above the step (1e8) and output-memory (2 GB) budgets")
    p.set_defaults(func=_cmd_simulate)


def _cmd_simulate(args) -> int:
    from .integrators import get_method
    from .reproduce import eso_metrics
    from .rig import load_params
    from .runplan import check_scenario_fits, plan_run
    from .scenarios import load_scenario
    from .simulate import Simulator

    # every input, output folder and budget first: nothing is built or computed before
    out = check_output_dir(args.out) if args.out is not None else None
    get_method(args.method)
    controller, gains = _controller_and_gains(args.controller, args.gains)
    scenario = load_scenario(args.scenario)
    params = load_params(args.params)
    plant = params.plant
    check_scenario_fits(plant, scenario)
    duration = scenario.duration if args.duration is None else args.duration
    if args.dt is not None:
        dt = args.dt
    else:  # for CVODES dt is the largest step, not the step
        dt = 1e-3 if args.method == "cvodes" else controller.recommended_dt
        if isinstance(duration, (int, float)) and 0 < duration < dt:
            dt = duration
    # states + outputs per sample, for the memory estimate: 61 + 15 for the RBF laws
    plan_run(dt=dt, duration=duration, n_signals=80, force=args.force)
    sim = Simulator(controller, dt=dt, method=args.method, rig=params.rig)
    result = sim.run(plant, gains, scenario, duration=duration, nominal=params.nominal,
                     progress=True)
    result.metrics.update(eso_metrics(result, scenario.load_step_start, scenario.load_sine_start))
    prov = provenance(plant=plant, scenario=scenario, gains=gains, controller=controller.name,
                      rig=params.rig.to_dict(), params=params.source, method=args.method,
                      dt=result.info["dt"], duration=duration, backend=result.info["backend"])
    result.info["provenance"] = prov
    summary = {
        "scenario": scenario.name,
        "controller": controller.name,
        **result.metrics,
        "dt": result.info["dt"],
        "method": result.info["method"],
        "steps": result.info["steps"],
        "duration": result.info["duration"],
        "wall_s": result.info["wall_s"],
        "compile_s": result.info["compile_s"],
        "backend": result.info["backend"],
        "backend_detail": result.info["backend_detail"],
        "status": result.status,
        "message": result.message,
        "gains": gains.to_dict(),
        "params": params.source,
        "rig": params.rig.to_dict(),
        "provenance": prov,
    }
    if out is not None:
        stem = f"{controller.name}-{scenario.name}"
        from .plotting import plot_eso, plot_tracking, save_figure  # matplotlib: 0.3 s

        with ResultFolder(out, stem) as tmp:
            result.save_npz(tmp / f"{stem}.npz")
            result.save_csv(tmp / f"{stem}.csv")
            save_figure(plot_tracking(result), tmp / f"{stem}.png")
            if "eso_error_N" in result.output_names:
                save_figure(plot_eso(result), tmp / f"{stem}-eso.png")
            write_json(tmp / f"{stem}.json", summary)
    if args.json:
        print(dumps_json(summary))
    else:
        print(
            f"{controller.name} / {scenario.name}: max |e| = "
            f"{_length(result.metrics['max_abs_error_m'])}, rms e = "
            f"{_length(result.metrics['rms_error_m'])}, max |u| = "
            f"{result.metrics['max_abs_u']:.3g} V ({result.info['steps']} steps of "
            f"{result.info['dt']:g} s in {result.info['wall_s']:.3g} s; backend: "
            f"{result.info['backend_detail']})"
        )
    if not result.ok:
        print(f"ehopt simulate: {result.message}", file=sys.stderr)
        return 1
    return 0


def _length(metres: float) -> str:
    """A length in mm, or in um when sub-millimetre ('n/a' when not a number)."""
    import math

    if metres is None or not math.isfinite(metres):
        return "n/a"
    return f"{1e3 * metres:.4g} mm" if abs(metres) >= 1e-3 else f"{1e6 * metres:.4g} um"


def _derive_args(sub) -> None:
    p = add_subcommand(
        sub,
        "derive",
        "print or export the derived control law (alpha, alpha-dot, u, adaptive laws, ESO)",
        example="ehopt derive --controller rbfsmeso-corrected --format latex --out derivation",
        exit_codes={0: "printed or written", 1: "the derivation failed"},
    )
    p.add_argument("--controller", default="rbfsmeso", help=names_help(*_CONTROLLERS))
    p.add_argument("--format", default="text", help=names_help("ehopt.derive", "FORMATS"))
    p.add_argument("--out", metavar="DIR", type=Path, help="write files instead of printing")
    p.set_defaults(func=_cmd_derive)


def _cmd_derive(args) -> int:
    from .controllers import get_controller
    from .derive import FORMATS, derive, export_derivation

    if args.format not in FORMATS:
        raise InputError("--format", args.format, f"one of {', '.join(FORMATS)}")
    out = check_output_dir(args.out) if args.out is not None else None
    get_controller(args.controller)
    derivation = derive(args.controller)
    if out is None:
        sys.stdout.write(export_derivation(derivation, args.format, None)["text"])
        return 0
    with ResultFolder(out, f"derive-{args.controller}-{args.format}") as tmp:
        files = export_derivation(derivation, args.format, tmp)["files"]
    for path in files:
        print(out / Path(path).name)
    return 0


def _add_out(p) -> None:
    p.add_argument("--out", metavar="DIR", type=Path, default=Path("results"),
                   help="output folder, replaced as one set (default: results)")


def _add_duration(p, what: str) -> None:
    p.add_argument("--duration", type=float, metavar="S",
                   help=f"simulated time of {what} [s] (default: the scenarios' 20 s; shorter "
                   "runs are marked shortened and not compared with the paper)")


def _reproduce_args(sub) -> None:
    p = add_subcommand(
        sub,
        "reproduce",
        "reproduce the paper's results (table and Figs. 5-10) for PID and both RBFSMESO laws",
        example="ehopt reproduce --out results",
        exit_codes={0: "every run completed", 1: "a run stopped early (named on stderr)"},
    )
    _add_out(p)
    p.add_argument("--json", action="store_true", help="print the table as JSON")
    p.add_argument("--stiff", action="store_true",
                   help="simulate the paper-faithful law with CVODES (slow, minutes)")
    _add_duration(p, "each run")
    _add_force(p)
    p.set_defaults(func=_cmd_reproduce)


def _check_runs(duration, force: bool, stiff: bool = False, fixed_s: float = 0.0) -> None:
    """``--duration`` of reproduce/report: positive, at least every run's step, in budget.

    Every run is checked by :func:`~ehopt.runplan.plan_run`; the whole job (every run on both
    scenarios, and again at half the step for the convergence column, plus ``fixed_s``: the
    claims' verification budgets for ``report``) by :func:`~ehopt.runplan.plan_job`.
    """
    from .reproduce import default_runs
    from .runplan import plan_job, plan_run, run_seconds
    from .sim.checks import positive

    if duration is None:
        duration = 20.0
    positive("--duration", duration)
    runs = default_runs(stiff=stiff)
    largest = max(r.dt for r in runs)
    if duration < largest:
        raise InputError("--duration", duration, f"at least the runs' largest step {largest:g} s")
    seconds, steps_all, n_runs, memory = 0.0, 0, 0, 0.0
    for r in runs:  # halving doubles the steps of the fixed-step runs
        steps_dt = r.dt / 2 if r.method != "cvodes" else r.dt
        plan = plan_run(dt=steps_dt, duration=duration, n_signals=70, force=force,
                        dt_field=f"step of {r.controller}")
        # on 2 scenarios: the run at dt and at dt/2 (CVODES: once)
        each = [plan.steps] if r.method == "cvodes" else [plan.steps // 2, plan.steps]
        seconds += 2 * sum(run_seconds(r.controller, False, "single", n) for n in each)
        steps_all += 2 * sum(each)
        n_runs += 2 * len(each)
        memory += 2 * len(each) * plan.bytes_estimate  # every result is kept for the figures
    plan_job(runs=n_runs, steps=steps_all, step_seconds=seconds, fixed_s=fixed_s, force=force,
             bytes_estimate=memory, field="--duration", value=duration)


def _add_force(p) -> None:
    p.add_argument("--force", action="store_true",
                   help="run even above the step (1e8 per run), output-memory (2 GB) and "
                   "estimated run-time (1 h) budgets")


def _cmd_reproduce(args) -> int:
    from .reproduce import default_runs, reproduce

    out = check_output_dir(args.out)
    _check_runs(args.duration, args.force, args.stiff)
    repro = reproduce(out, runs=default_runs(stiff=args.stiff), duration=args.duration,
                      progress=True)
    if args.json:
        print(dumps_json(repro.to_json()))
    else:
        sys.stdout.write(repro.table_markdown())
        backends = sorted({r.get("backend", "?").split(" (")[0] for r in repro.rows})
        print(f"written to {out}/ ({len(repro.files)} files, {repro.wall_s:.1f} s; backend: "
              f"{', '.join(backends)})")
    failed = [r for r in repro.rows if r["status"] != "ok"]
    for r in failed:
        print(
            f"ehopt reproduce: {r['controller']} / {r['scenario']}: {r['message']}", file=sys.stderr
        )
    return 1 if failed else 0


def _claim_files(path: Path, field: str = "claims") -> list[Path]:
    hint = (
        " (the default 'proofs' is relative to the current folder: run in the ehopt "
        "repository or pass --proofs DIR)"
        if field == "--proofs"
        else ""
    )
    if path.is_dir():
        files = sorted(p for p in path.glob("*.toml"))
        if not files:
            raise InputError(field, str(path), f"a folder with claim .toml files{hint}")
        return files
    if not path.exists():
        raise InputError(field, str(path), f"an existing claim .toml file or folder{hint}")
    return [path]


LEVELS = ("sample", "search", "sound")
"""Verification levels (``ehopt.verify.check.LEVELS``; a test keeps the two equal). Listed here
so that building the parser does not import the verifier (0.7 s for every command)."""


def _verify_args(sub) -> None:
    p = add_subcommand(
        sub,
        "verify",
        "check Lyapunov claims by sampling, worst-case search or sound branch-and-bound",
        example="ehopt verify proofs/step1-paper-eq25.toml --level sound",
        exit_codes={
            0: "certified (for a folder: every claim ended as its 'expect' says)",
            1: "refuted (for a folder: a claim ended otherwise than expected)",
            2: "bad input (for a folder: a file that cannot be read or built; the other "
            "claims still run, and the folder's code is the worst: 0 < 3 < 1 < 2)",
            3: "undecided (budget exhausted, nothing proven or refuted)",
        },
        details="At level sound a certificate NAME.cert.json is written beside each claim.",
    )
    p.add_argument("claims", type=Path, help="a claim .toml file or a folder of them")
    p.add_argument("--level", default="sound", help=" | ".join(LEVELS))
    p.add_argument("--json", action="store_true", help="print one JSON object per claim")
    p.add_argument("--max-seconds", type=float, metavar="S",
                   help="budget of the sound level (default: the claim's own budget)")
    p.add_argument(
        "--no-write",
        action="store_true",
        help="do not write certificates (written beside each claim at level sound)",
    )
    p.add_argument("--maximize-region", action="store_true",
                   help="largest C with the claim certified on {V <= C} (one claim file)")
    p.add_argument("--region-tol", type=float, default=0.01, metavar="R",
                   help="relative width of the region bracket to stop at (default 0.01)")
    p.set_defaults(func=_cmd_verify)


def _outcome_code(results) -> int:
    """The worst of the claims' codes (see :mod:`ehopt.verify.command`)."""
    from .verify.command import claim_code, worst

    return worst(claim_code(r.status, r.claim.expect) for r in results)


def _cmd_verify(args) -> int:
    from .verify.command import run_verify

    return run_verify(args, _claim_files)


def _report_args(sub) -> None:
    p = add_subcommand(
        sub,
        "report",
        "verify every claim and write the stability-certificate report (Markdown, HTML) with "
        "the reproduction",
        example="ehopt report --out report",
        exit_codes={
            0: "every claim ended as its 'expect' says",
            1: "a claim ended otherwise (refuted where certified was expected, ...)",
            3: "a claim stayed undecided",
        },
    )
    _add_out(p)
    p.add_argument("--proofs", metavar="DIR", type=Path, default=Path("proofs"),
                   help="folder of claims, relative to the current folder (default: proofs)")
    _add_duration(p, "the reproduction")
    _add_force(p)
    p.set_defaults(func=_cmd_report)


def _cmd_report(args) -> int:
    from .report import write_report
    from .reproduce import reproduce
    from .verify.bounds import e1_bound
    from .verify.check import verify_claim
    from .verify.claims import load_claim

    out = check_output_dir(args.out)
    claims = [load_claim(f) for f in _claim_files(args.proofs, field="--proofs")]
    # the whole job: the reproduction and every claim's verification budget
    _check_runs(args.duration, args.force,
                fixed_s=sum(float(c.budget["max_seconds"]) for c in claims))
    seen = {}
    for claim in claims:  # certificates/NAME.cert.json must not be shared
        if claim.name in seen:
            raise InputError(f"{claim.path}: claim.name", claim.name,
                             f"a name no other claim has ({seen[claim.name]} has it)")
        seen[claim.name] = claim.path
    results = []
    for claim in claims:
        res = verify_claim(claim, "sound")
        results.append(res)
        print(f"{claim.name}: {res.status}", file=sys.stderr)
    repro = reproduce(None, duration=args.duration, progress=True)
    simulated = {}
    for row in repro.rows:
        if row["controller"] != "pid":
            simulated.setdefault(row["scenario"], {})[row["controller"]] = row["max_abs_error_m"]
    e1_rows = []
    for res in results:
        bound = e1_bound(res)
        if bound is None:
            continue
        scen = next((s for s in simulated if s in res.claim.name), None)
        # the reproduction runs the default gains on the paper's plant: a claim with its own
        # gains, plant or rig (a tune's DIR/claims) is not compared with those runs
        own = any(k in res.claim.data for k in ("gains", "plant", "rig"))
        for s in [scen] if scen else sorted(simulated):
            e1_rows.append(
                {
                    "scenario": s,
                    "claim": res.claim.name,
                    "bound_m": bound,
                    "simulated": {} if own else simulated.get(s, {}),
                    "shortened": repro.shortened,
                }
            )
    with ResultFolder(out, "report") as tmp:
        for res in results:
            res.write_certificate(tmp / "certificates" / f"{res.claim.name}.cert.json")
        figures = repro.write(tmp)
        files = write_report(tmp, results, repro, e1_rows, figures=figures)
    for f in files:
        print(out / Path(f).name)
    return _outcome_code(results)


def _tune_args(sub) -> None:
    from .tune.cli import add_parser  # ehopt tune lives in its own subpackage

    add_parser(sub)


class _VersionAction(argparse.Action):
    """``--version``: ehopt's version with CasADi's and Python's."""

    def __init__(self, option_strings, dest, **kwargs):
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, **kwargs)

    def __call__(self, parser, namespace, values, option_string=None):
        from . import __version__

        # sys.version starts with what platform.python_version() says (platform: 10-30 ms)
        print(f"ehopt {__version__} (CasADi {_installed_version('casadi')}, Python "
              f"{sys.version.split()[0]})")
        parser.exit(0)


def _installed_version(name: str) -> str:
    """A distribution's version without importing it (CasADi: 0.3-0.5 s) or
    ``importlib.metadata`` (its e-mail parser: 0.05-0.1 s): the name of the
    ``NAME-VERSION.dist-info`` folder beside the package, else the metadata."""
    import importlib.util
    from pathlib import Path

    spec = importlib.util.find_spec(name)
    if spec is not None and spec.origin:
        found = sorted(Path(spec.origin).parent.parent.glob(f"{name}-*.dist-info"))
        if len(found) == 1:
            return found[0].name[len(name) + 1 : -len(".dist-info")]
    from importlib.metadata import version

    return version(name)


def build_parser() -> argparse.ArgumentParser:
    """The whole command line; imports no subcommand's machinery (CasADi, SciPy, cvxpy)."""
    from .cli_help import COMMON_EXIT_CODES

    parser = _Parser(
        prog="ehopt",
        description="Electro-hydraulic actuator control workbench: simulation, derivation, "
        "reproduction of the paper, Lyapunov verification.",
        epilog="example:\n  ehopt reproduce --out results\n\nexit codes: 0 success, 1 a run "
        "failed (verify: refuted), 3 verify undecided, "
        + ", ".join(f"{k} {v.split(' (')[0]}" for k, v in COMMON_EXIT_CODES.items())
        + "; see 'ehopt COMMAND --help' for each command's own.",
        formatter_class=HelpFormatter,
    )
    parser.add_argument("--version", action=_VersionAction, help="print the version and exit")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser,
                                metavar="COMMAND")
    _simulate_args(sub)
    _derive_args(sub)
    _reproduce_args(sub)
    _verify_args(sub)
    _report_args(sub)
    _tune_args(sub)
    from .robust.cli import montecarlo_args  # ehopt montecarlo (ehopt/robust/cli.py)

    montecarlo_args(sub)
    from .identify.cli import identify_args  # ehopt identify (ehopt/identify/cli.py)

    identify_args(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``ehopt`` command."""
    try:
        parser = build_parser()
        argv = sys.argv[1:] if argv is None else list(argv)
        args = parser.parse_args(normalise_argv(argv, parser))
        return args.func(args)
    except _UsageError as exc:
        print(_one_line(exc), file=sys.stderr)
        return 2
    except InputError as exc:
        print(f"ehopt: {_one_line(exc)}", file=sys.stderr)
        return 2
    except EhoptError as exc:
        print(f"ehopt: {_one_line(exc)}", file=sys.stderr)
        return 1
    except OSError as exc:  # a disk filling up, a folder removed under us: one line, exit 1
        print(f"ehopt: {_one_line(exc)}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("ehopt: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
