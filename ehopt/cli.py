"""Command-line interface: ``ehopt simulate | derive | reproduce | verify | report``.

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


def _simulate_args(sub) -> None:
    from .controllers import controller_names
    from .integrators import method_names
    from .scenarios import scenario_names

    p = sub.add_parser("simulate", help="simulate one scenario with one controller")
    p.add_argument("--scenario", default="low-speed",
                   help=f"{' | '.join(scenario_names())} or a scenario .toml file")
    p.add_argument("--controller", default="pid", help=" | ".join(controller_names()))
    p.add_argument("--params", metavar="FILE", help="plant parameters, TOML with a [plant] table")
    p.add_argument("--gains", metavar="FILE", help="controller gains, TOML with a [gains] table")
    p.add_argument("--duration", type=float, metavar="S", help="simulated time [s] (default: the "
                   "scenario's, 20 s)")
    p.add_argument("--dt", type=float, metavar="S", help="integration step [s] (default: the "
                   "controller's recommended step)")
    p.add_argument("--method", default="rk4", help=" | ".join(method_names()))
    p.add_argument("--out", metavar="DIR", type=Path, help="write trajectory (.npz, .csv) and plot")
    p.add_argument("--json", action="store_true", help="print one JSON object with the results")
    p.set_defaults(func=_cmd_simulate)


def _cmd_simulate(args) -> int:
    from .controllers import get_controller
    from .params import PlantParams
    from .plotting import plot_tracking, save_figure
    from .records import atomic_write_text
    from .scenarios import load_scenario
    from .simulate import Simulator

    controller = get_controller(args.controller)
    scenario = load_scenario(args.scenario)
    plant = _read_record(PlantParams, args.params, PlantParams())
    gains = _read_record(controller.gains_type, args.gains, controller.default_gains())
    dt = controller.recommended_dt if args.dt is None else args.dt
    sim = Simulator(controller.name, dt=dt, method=args.method)
    result = sim.run(plant, gains, scenario, duration=args.duration, progress=True)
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
    }
    if args.out is not None:
        stem = f"{controller.name}-{scenario.name}"
        result.save_npz(args.out / f"{stem}.npz")
        result.save_csv(args.out / f"{stem}.csv")
        save_figure(plot_tracking(result), args.out / f"{stem}.png")
        atomic_write_text(args.out / f"{stem}.json", json.dumps(summary, indent=2) + "\n")
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"{controller.name} / {scenario.name}: max |e| = "
              f"{1e3 * result.metrics['max_abs_error_m']:.4g} mm, rms e = "
              f"{1e3 * result.metrics['rms_error_m']:.4g} mm, max |u| = "
              f"{result.metrics['max_abs_u']:.3g} V ({result.info['steps']} steps of "
              f"{result.info['dt']:g} s in {result.info['wall_s']:.3g} s, compile "
              f"{result.info['compile_s']:.3g} s)")
    if not result.ok:
        print(f"ehopt simulate: {result.message}", file=sys.stderr)
        return 1
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="ehopt", description="Electro-hydraulic actuator control workbench.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    _simulate_args(sub)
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
