"""Command-line interface: ``ehopt simulate | derive | reproduce | verify | report | tune``.

Exit codes: 0 success (for ``verify``: certified), 1 a run failed (``verify``: refuted),
2 bad input (one line on stderr, no traceback), 3 ``verify`` undecided.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .errors import EhoptError, InputError

__all__ = ["main"]


class _UsageError(Exception):
    """A command line argparse rejected (unknown option, value of the wrong type)."""


class _Parser(argparse.ArgumentParser):
    """ArgumentParser whose errors are one line and exit with code 2 (no usage dump)."""

    def error(self, message: str):
        raise _UsageError(f"{self.prog}: {message}")


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())


def _read_record(kind, path: str | None, default):
    if path is None:
        return default
    return kind.from_toml(path, defaults=default)


def _controller_and_gains(name: str, gains_file: str | None):
    """The controller (with an RBF layout from the file's [rbf] table, if any) and its gains."""
    from .controllers import get_controller
    from .controllers.rbf import RBFLayout
    from .records import read_toml

    controller = get_controller(name)
    if gains_file is None:
        return controller, controller.default_gains()
    data = read_toml(gains_file)
    allowed = {"gains", "rbf"} if hasattr(controller, "layout") else {"gains"}
    for key in data:
        if key not in allowed:
            raise InputError(
                f"{gains_file}: {key}",
                data[key],
                f"only the tables {', '.join(f'[{a}]' for a in sorted(allowed))}",
            )
    if "rbf" in data:
        controller = type(controller)(layout=RBFLayout.from_dict(data["rbf"]))
    gains = controller.gains_type.from_dict(
        data.get("gains", {}), defaults=controller.default_gains()
    )
    return controller, gains


def _simulate_args(sub) -> None:
    from .controllers import controller_names
    from .integrators import method_names
    from .scenarios import scenario_names

    p = sub.add_parser("simulate", help="simulate one scenario with one controller")
    p.add_argument(
        "--scenario",
        default="low-speed",
        help=f"{' | '.join(scenario_names())} or a scenario .toml file",
    )
    p.add_argument("--controller", default="pid", help=" | ".join(controller_names()))
    p.add_argument("--params", metavar="FILE|rig",
                   help="plant parameters and rig effects: TOML with [plant] and optional [rig] "
                   "tables, or the preset name 'rig' (docs/rig.md)")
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
        help="integration step [s] (default: the controller's recommended step)",
    )
    p.add_argument("--method", default="rk4", help=" | ".join(method_names()))
    p.add_argument("--out", metavar="DIR", type=Path, help="write trajectory (.npz, .csv) and plot")
    p.add_argument("--json", action="store_true", help="print one JSON object with the results")
    p.set_defaults(func=_cmd_simulate)


def _cmd_simulate(args) -> int:
    from .plotting import plot_eso, plot_tracking, save_figure
    from .records import atomic_write_text
    from .reproduce import eso_metrics
    from .rig import load_params
    from .scenarios import load_scenario
    from .simulate import Simulator

    controller, gains = _controller_and_gains(args.controller, args.gains)
    scenario = load_scenario(args.scenario)
    params = load_params(args.params)
    if args.dt is not None:
        dt = args.dt
    else:  # for CVODES dt is the largest step, not the step
        dt = 1e-3 if args.method == "cvodes" else controller.recommended_dt
    sim = Simulator(controller, dt=dt, method=args.method, rig=params.rig)
    result = sim.run(params.plant, gains, scenario, duration=args.duration, progress=True)
    result.metrics.update(eso_metrics(result, scenario.load_step_start, scenario.load_sine_start))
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
        "status": result.status,
        "message": result.message,
        "gains": gains.to_dict(),
        "params": params.source,
        "rig": params.rig.to_dict(),
    }
    if args.out is not None:
        stem = f"{controller.name}-{scenario.name}"
        result.save_npz(args.out / f"{stem}.npz")
        result.save_csv(args.out / f"{stem}.csv")
        save_figure(plot_tracking(result), args.out / f"{stem}.png")
        if "eso_error_N" in result.output_names:
            save_figure(plot_eso(result), args.out / f"{stem}-eso.png")
        atomic_write_text(args.out / f"{stem}.json", json.dumps(summary, indent=2) + "\n")
    if args.json:
        print(json.dumps(summary))
    else:
        print(
            f"{controller.name} / {scenario.name}: max |e| = "
            f"{1e3 * result.metrics['max_abs_error_m']:.4g} mm, rms e = "
            f"{1e3 * result.metrics['rms_error_m']:.4g} mm, max |u| = "
            f"{result.metrics['max_abs_u']:.3g} V ({result.info['steps']} steps of "
            f"{result.info['dt']:g} s in {result.info['wall_s']:.3g} s, compile "
            f"{result.info['compile_s']:.3g} s)"
        )
    if not result.ok:
        print(f"ehopt simulate: {result.message}", file=sys.stderr)
        return 1
    return 0


def _derive_args(sub) -> None:
    from .controllers import controller_names
    from .derive import FORMATS

    p = sub.add_parser("derive", help="print or export the derived control law")
    p.add_argument("--controller", default="rbfsmeso", help=" | ".join(controller_names()))
    p.add_argument("--format", default="text", help=" | ".join(FORMATS))
    p.add_argument("--out", metavar="DIR", type=Path, help="write files instead of printing")
    p.set_defaults(func=_cmd_derive)


def _cmd_derive(args) -> int:
    from .derive import FORMATS, derive, export_derivation

    if args.format not in FORMATS:
        raise InputError("--format", args.format, f"one of {', '.join(FORMATS)}")
    result = export_derivation(derive(args.controller), args.format, args.out)
    if "text" in result:
        sys.stdout.write(result["text"])
    else:
        for path in result["files"]:
            print(path)
    return 0


def _add_out(p) -> None:
    p.add_argument("--out", metavar="DIR", type=Path, default=Path("results"),
                   help="output folder (default: results)")


def _add_duration(p, what: str) -> None:
    p.add_argument("--duration", type=float, metavar="S",
                   help=f"simulated time of {what} [s] (default 20; shorter only for quick checks)")


def _reproduce_args(sub) -> None:
    p = sub.add_parser("reproduce", help="reproduce the paper's results (table and Figs. 5-10)")
    _add_out(p)
    p.add_argument("--json", action="store_true", help="print the table as JSON")
    p.add_argument("--stiff", action="store_true",
                   help="simulate the paper-faithful law with CVODES (slow, minutes)")
    _add_duration(p, "each run")
    p.set_defaults(func=_cmd_reproduce)


def _cmd_reproduce(args) -> int:
    from .reproduce import default_runs, reproduce
    from .simulate import _positive

    if args.duration is not None:
        _positive("--duration", args.duration)
    repro = reproduce(
        args.out, runs=default_runs(stiff=args.stiff), duration=args.duration, progress=True
    )
    if args.json:
        print(json.dumps(repro.to_json()))
    else:
        sys.stdout.write(repro.table_markdown())
        print(f"written to {args.out}/ ({len(repro.files)} files, {repro.wall_s:.1f} s)")
    failed = [r for r in repro.rows if r["status"] != "ok"]
    for r in failed:
        print(
            f"ehopt reproduce: {r['controller']} / {r['scenario']}: {r['message']}", file=sys.stderr
        )
    return 1 if failed else 0


def _claim_files(path: Path) -> list[Path]:
    if path.is_dir():
        files = sorted(p for p in path.glob("*.toml"))
        if not files:
            raise InputError("claims", str(path), "a folder with claim .toml files")
        return files
    if not path.exists():
        raise InputError("claim", str(path), "an existing claim .toml file or folder")
    return [path]


def _verify_args(sub) -> None:
    from .verify.check import LEVELS

    p = sub.add_parser(
        "verify", help="check Lyapunov claims (exit 0 certified, 1 refuted, 3 undecided)"
    )
    p.add_argument("claims", type=Path, help="a claim .toml file or a folder of them")
    p.add_argument("--level", default="sound", help=" | ".join(LEVELS))
    p.add_argument("--json", action="store_true", help="print one JSON object per claim")
    p.add_argument("--max-seconds", type=float, metavar="S", help="budget of the sound level")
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
    p = sub.add_parser("report", help="stability-certificate report (Markdown, HTML) with the "
                       "reproduction table")
    _add_out(p)
    p.add_argument("--proofs", metavar="DIR", type=Path, default=Path("proofs"),
                   help="folder of claims (default: proofs)")
    _add_duration(p, "the reproduction")
    p.set_defaults(func=_cmd_report)


def _cmd_report(args) -> int:
    from .report import write_report
    from .reproduce import reproduce
    from .simulate import _positive
    from .verify.bounds import e1_bound
    from .verify.check import verify_claim
    from .verify.claims import load_claim
    from .verify.command import writable

    if args.duration is not None:
        _positive("--duration", args.duration)
    claims = [load_claim(f) for f in _claim_files(args.proofs)]
    seen = {}
    for claim in claims:  # output paths are checked before any work, and never shared
        if claim.name in seen:
            raise InputError(f"{claim.path}: claim.name", claim.name,
                             f"a name no other claim has ({seen[claim.name]} has it)")
        seen[claim.name] = claim.path
        writable(args.out / "certificates" / f"{claim.name}.cert.json")
    results = []
    for claim in claims:
        res = verify_claim(claim, "sound")
        res.write_certificate(args.out / "certificates" / f"{claim.name}.cert.json")
        results.append(res)
        print(f"{claim.name}: {res.status}", file=sys.stderr)
    repro = reproduce(args.out, duration=args.duration, progress=True)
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
        for s in [scen] if scen else sorted(simulated):
            e1_rows.append(
                {
                    "scenario": s,
                    "claim": res.claim.name,
                    "bound_m": bound,
                    "simulated": simulated.get(s, {}),
                }
            )
    files = write_report(args.out, results, repro, e1_rows)
    for f in files:
        print(f)
    return _outcome_code(results)


def _tune_args(sub) -> None:
    from .tune.cli import add_parser  # ehopt tune lives in its own subpackage

    add_parser(sub)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="ehopt", description="Electro-hydraulic actuator control workbench.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    _simulate_args(sub)
    _derive_args(sub)
    _reproduce_args(sub)
    _verify_args(sub)
    _report_args(sub)
    _tune_args(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``ehopt`` command."""
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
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
    except KeyboardInterrupt:
        print("ehopt: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
