"""``ehopt montecarlo``: Monte Carlo over uncertain true plants (registered by ehopt/cli.py)."""

from __future__ import annotations

import math
import sys
from pathlib import Path

from ..errors import InputError
from ..outputs import dumps_json

__all__ = ["montecarlo_args", "cmd_montecarlo"]


def montecarlo_args(sub) -> None:
    from ..cli_help import add_subcommand, names_help

    p = add_subcommand(
        sub,
        "montecarlo",
        "Monte Carlo over uncertain true plants (the controller keeps its nominal model): "
        "quantiles, histograms, worst cases",
        example="ehopt montecarlo --controller rbfsmeso-adaptive --n 200 --spread 0.2 --out mc",
        exit_codes={0: "every sample ran (failed runs are counted and listed, not an error)",
                    1: "a run could not be computed at all (e.g. a compiler error)"},
        details="Fields of montecarlo.json and the spread-file format: docs/robust.md.",
    )
    p.add_argument("--scenario", default="high-speed",
                   help=names_help("ehopt.scenarios", "scenario_names",
                                   " or a scenario .toml file"))
    p.add_argument("--controller", default="rbfsmeso-corrected",
                   help=names_help("ehopt.controllers", "controller_names"))
    p.add_argument("--n", type=int, default=200, metavar="N", help="number of sampled plants")
    p.add_argument("--spread", type=float, metavar="S",
                   help="relative spread S (uniform +-S) of bulk modulus, leakage, mass, damping, "
                        "friction, valve gain and supply pressure")
    p.add_argument("--spread-file", metavar="FILE",
                   help="TOML [spread] table: per-parameter spreads and distributions (replaces "
                        "--spread for the parameters it names)")
    p.add_argument("--seed", type=int, default=0, metavar="K", help="sampling seed (default 0)")
    p.add_argument("--workers", type=int, metavar="W",
                   help="local worker processes (default: the number of cores)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="run on this Dask distributed scheduler (tcp://host:8786) instead")
    p.add_argument("--params", metavar="FILE|rig",
                   help="nominal plant ([plant]) and rig effects ([rig]) or the preset 'rig' "
                        "(docs/rig.md); the spreads apply around it")
    p.add_argument("--gains", metavar="FILE", help="controller gains, TOML with a [gains] table")
    p.add_argument("--duration", type=float, metavar="S", help="simulated time per run [s]")
    p.add_argument("--dt", type=float, metavar="S",
                   help="integration step [s] (default: the controller's recommended step)")
    p.add_argument("--batch", type=int, default=64, metavar="B",
                   help="samples per job and compiled call (default 64; figures do not depend "
                        "on it)")
    p.add_argument("--out", metavar="DIR", type=Path, help="write JSON, CSV, histograms and the "
                   "worst cases as plant files")
    p.add_argument("--json", action="store_true", help="print the JSON summary")
    p.add_argument("--force", action="store_true",
                   help="run even when the estimated run time (1 h) or memory (2 GB) is above "
                        "the budget")
    p.set_defaults(func=cmd_montecarlo)


def _spec(args):
    from ..controllers.gainsfile import controller_and_gains as _controller_and_gains
    from ..params import PlantParams
    from ..rig import load_params
    from ..scenarios import load_scenario
    from .montecarlo import MonteCarloSpec
    from .spreads import SpreadSet

    for name, value, lo in (("--n", args.n, 1), ("--seed", args.seed, 0),
                            ("--batch", args.batch, 1)):
        if value < lo:
            raise InputError(name, value, f"a whole number >= {lo}")
    if args.workers is not None and args.workers < 1:
        raise InputError("--workers", args.workers, "a whole number >= 1")
    for name, value in (("--duration", args.duration), ("--dt", args.dt)):
        if value is not None and not (math.isfinite(value) and value > 0):
            raise InputError(name, value, "a finite number > 0 s")
    if args.spread is None and args.spread_file is None:
        raise InputError("--spread", None, "a relative spread (e.g. 0.2) or a --spread-file")
    spreads = SpreadSet()
    if args.spread is not None:
        spreads = SpreadSet.uniform(args.spread)
    if args.spread_file is not None:
        spreads = spreads.merged(SpreadSet.from_toml(args.spread_file))
    controller, gains = _controller_and_gains(args.controller, args.gains)
    layout = controller.layout.to_dict() if hasattr(controller, "layout") else None
    params = load_params(args.params)
    nominal = params.plant if args.params is not None else PlantParams()
    spec = MonteCarloSpec(
        controller=controller.name, gains=gains, scenario=load_scenario(args.scenario),
        nominal=nominal, spreads=spreads, n=args.n, seed=args.seed, layout=layout,
        dt=args.dt, duration=args.duration, batch=args.batch, rig=params.rig,
    )
    from ..runplan import plan_run

    # each run within the simulators' step budget (figures only are kept: no output memory)
    plan_run(dt=args.dt or controller.recommended_dt,
             duration=args.duration or spec.scenario.duration, n_signals=0, force_option=None)
    return spec


def cmd_montecarlo(args) -> int:
    import os

    from .montecarlo import estimate, run_montecarlo
    from .output import check_out_dir, summary, write_result

    spec = _spec(args)  # every input checked before any work
    if args.out is not None:
        check_out_dir(args.out)
    # the cost before anything is built; a scheduler's workers are unknown here: all on one
    workers = 1 if args.scheduler else (args.workers or os.cpu_count() or 1)
    plan = estimate(spec, workers=workers, force=args.force)
    if plan.seconds > 60:
        print(f"ehopt montecarlo: estimated {plan.describe()}", file=sys.stderr, flush=True)
    res = run_montecarlo(spec, workers=args.workers, scheduler=args.scheduler, progress=True)
    if args.out is not None:
        data, _ = write_result(res, args.out, gains_file=args.gains)
    else:
        data = summary(res, gains_file=args.gains)
    if args.json:
        print(dumps_json(data))
    else:
        q = data["quantiles"]
        nom = data["nominal"] or {}

        def mm(v):
            return "-" if v is None else f"{1e3 * v:.4g}"

        print(f"{spec.controller} / {spec.scenario.name}: {spec.n} plants, "
              f"{data['counts']['failed']} failed, {data['wall_s']:.3g} s "
              f"({data['workers']} workers; backend {data['backend']})")
        e = q["max_abs_error_m"]
        print(f"  max |e1| [mm]: median {mm(e['median'])}, 95 % {mm(e['p95'])}, "
              f"99 % {mm(e['p99'])}, max {mm(e['max'])}; nominal plant "
              f"{mm(nom.get('max_abs_error_m'))}")
        for w in data["worst"][:1]:
            if w["command"]:
                print(f"  worst case: {w['command']}")
        if args.out is not None:
            print(f"  written to {args.out}/")
    for f in data["failed"]:
        print(f"ehopt montecarlo: sample {f['index']} failed: {f['message']}", file=sys.stderr)
    return 0
