"""``ehopt identify``: plant and valve parameters from rig logs (registered by ehopt/cli.py)."""

from __future__ import annotations

import math
import sys
from pathlib import Path

from ..errors import InputError
from ..outputs import dumps_json

__all__ = ["identify_args", "cmd_identify"]


def identify_args(sub) -> None:
    from ..cli_help import add_subcommand

    p = add_subcommand(
        sub,
        "identify",
        "fit plant and valve parameters to rig logs (grey-box least squares, IPOPT), with "
        "their covariance; or design an excitation command",
        example="ehopt identify run/pid-high-speed.csv --params rig --out identified",
        exit_codes={0: "fitted (or the excitation written and checked)",
                    1: "the solver did not converge (results written, status in "
                       "identify.json), or the excitation left the limits"},
        details="Log format (t [s], u [V], y [m], optional p1, p2 [Pa], v [m/s], F_load [N]; "
                "or what 'ehopt simulate --out' writes), the formulation and the files written: "
                "docs/identify.md.",
    )
    p.add_argument("logs", nargs="*", metavar="LOG", help="log files (.csv with a header row, "
                   "or .npz), fitted jointly")
    p.add_argument("--params", metavar="FILE|rig",
                   help="start values and the valve's structure: TOML with [plant] and [rig], "
                        "or the preset 'rig' (default: the paper's plant, ideal valve)")
    p.add_argument("--fit", metavar="FIELDS",
                   help="comma-separated fields to fit (default: bulk_modulus, leakage, mass, "
                        "viscous_damping, friction_amplitude, spool_gain, supply_pressure, and "
                        "valve_bandwidth, valve_damping with a rig valve)")
    p.add_argument("--out", metavar="DIR", type=Path,
                   help="write params.toml, spread.toml, identify.json, identify.png "
                        "(--design-input: excitation.csv, excitation.json, excitation.png)")
    p.add_argument("--json", action="store_true", help="print identify.json's content")
    p.add_argument("--segment", type=int, default=50, metavar="K",
                   help="log rows per shooting segment")
    p.add_argument("--max-iter", type=int, default=100, metavar="N",
                   help="IPOPT iterations per pass")
    p.add_argument("--design-input", action="store_true",
                   help="write an excitation command instead of fitting (needs --duration, "
                        "--out)")
    p.add_argument("--duration", type=float, metavar="S", help="--design-input: length [s]")
    p.add_argument("--signal", default="multisine", metavar="KIND",
                   help="--design-input: multisine | prbs")
    p.add_argument("--rate", type=float, default=1000.0, metavar="HZ",
                   help="--design-input: command sample rate [Hz]")
    p.add_argument("--seed", type=int, default=0, metavar="K",
                   help="--design-input: seed of the phases / sequence")
    p.add_argument("--force", action="store_true",
                   help="run even when the estimate is above the budget (1 h, 2 GB): a fit's "
                        "bound is every pass at --max-iter iterations (docs/identify.md)")
    p.set_defaults(func=cmd_identify)


def _design(args) -> int:
    from ..outputs import check_output_dir
    from ..rig import load_params
    from .cost import check_design
    from .excitation import SIGNALS, design_input, write_design

    if args.logs:
        raise InputError("LOG", args.logs[0], "no log with --design-input")
    if args.duration is None:
        raise InputError("--duration", None, "a length in seconds with --design-input")
    if not (math.isfinite(args.duration) and args.duration > 0):
        raise InputError("--duration", args.duration, "a finite number > 0 s")
    if args.out is None:
        raise InputError("--out", None, "a folder for excitation.csv with --design-input")
    if args.signal not in SIGNALS:
        raise InputError("--signal", args.signal, f"one of {', '.join(SIGNALS)}")
    if not (math.isfinite(args.rate) and args.rate > 0):
        raise InputError("--rate", args.rate, "a finite number > 0 Hz")
    if args.seed < 0:
        raise InputError("--seed", args.seed, "a whole number >= 0")
    out = check_output_dir(args.out)
    check_design(args.duration, args.rate, force=args.force)
    params = load_params(args.params)
    design = design_input(args.duration, params, signal=args.signal, rate=args.rate,
                          seed=args.seed)
    data = write_design(design, out)
    if args.json:
        print(dumps_json(data))
    else:
        c = design.check
        print(f"{design.signal}: {args.duration:g} s at {args.rate:g} Hz, amplitude "
              f"{design.amplitude:.3g} V; nominal plant: max |y| {1e3 * c['max_abs_y']:.3g} mm "
              f"(limit {1e3 * c['stroke_limit']:.3g}), pressures "
              f"[{1e-6 * c['min_p']:.3g}, {1e-6 * c['max_p']:.3g}] MPa (limits "
              f"[{1e-6 * c['p_low']:.3g}, {1e-6 * c['p_high']:.3g}]); written to {out}/")
    if not design.ok:
        print(f"ehopt identify: the excitation leaves the limits: {design.message}",
              file=sys.stderr)
        return 1
    return 0


def cmd_identify(args) -> int:
    if args.design_input:
        return _design(args)
    from ..outputs import check_output_dir
    from ..rig import load_params
    from .cost import FitStatus, check_files, check_logs
    from .fit import identify
    from .logs import load_log
    from .model import resolve_fields
    from .output import channel_rms, write_result

    # every input first: nothing is built before the logs, fields and folder are known good
    if not args.logs:
        raise InputError("LOG", "none", "one or more log files (.csv or .npz), or "
                         "--design-input")
    if args.duration is not None:
        raise InputError("--duration", args.duration, "only with --design-input")
    for name, value in (("--segment", args.segment), ("--max-iter", args.max_iter)):
        if value < (2 if name == "--segment" else 1):
            raise InputError(name, value, f"a whole number >= {2 if name == '--segment' else 1}")
    out = check_output_dir(args.out) if args.out is not None else None
    params = load_params(args.params)
    fields = resolve_fields(args.fit, params.rig.valve_order)
    budget = {"segment": args.segment, "max_iter": args.max_iter, "force": args.force}
    check_files(args.logs, **budget)  # from the files' sizes: before parsing a huge log
    bandwidth = params.rig.valve_bandwidth if params.rig.valve_order else None
    logs = [load_log(path, params.plant, bandwidth) for path in args.logs]
    cost = check_logs(logs, args.logs, **budget)  # exact, before the problem is compiled
    if cost.seconds > 60 or args.force:
        print(f"ehopt identify: estimated {cost.describe()}", file=sys.stderr, flush=True)
    status = FitStatus(cost)
    try:
        res = identify(logs, params, fields, segment=args.segment, max_iter=args.max_iter,
                       status=status)
    finally:
        status.close()
    if out is not None:
        data = write_result(res, out, command_args={"logs": list(args.logs),
                                                    "fit": list(fields)})
    else:
        data = res.to_json()
    for line in res.warnings:
        print(f"ehopt identify: warning: {line}", file=sys.stderr)
    if args.json:
        print(dumps_json(data))
    else:
        print(f"identified {len(fields)} fields from {len(logs)} log(s) in {res.wall_s:.3g} s "
              f"({res.iterations} IPOPT iterations, {res.status}; {res.backend})")
        for name, e in res.estimates.items():
            print(f"  {name:20s} {e['value']:.6g} +- {e['std']:.3g} {e['unit']} "
                  f"(start {e['start']:.6g})")
        rms = channel_rms(res)
        print("  residual RMS: " + ", ".join(f"{k} {v:.3g}" for k, v in rms.items())
              + "; noise: " + ", ".join(f"{k} {v:.3g}" for k, v in res.noise.items()))
        if out is not None:
            print(f"  written to {out}/")
    if not res.success:
        print(f"ehopt identify: the solver stopped with {res.status}", file=sys.stderr)
        return 1
    return 0
