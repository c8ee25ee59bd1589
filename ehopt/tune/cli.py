"""``ehopt tune``: arguments, validation before any computation, and the output folder.

Registered from :mod:`ehopt.cli` by :func:`add_parser`. Outputs go to a temporary folder beside
``--out`` and are moved in file by file (each move atomic), ``gains.toml`` last and only when the
result is feasible.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import sys
import tempfile
from pathlib import Path

from ..errors import InputError

__all__ = ["add_parser", "check_out_dir", "write_outputs"]

EXIT_INFEASIBLE = 1


def add_parser(sub) -> None:
    from ..controllers import controller_names
    from ..scenarios import scenario_names
    from .formulation import METHODS, OBJECTIVES

    p = sub.add_parser("tune", help="optimise controller gains under bounded-error constraints")
    p.add_argument("--controller", default="rbfsmeso-corrected",
                   help=" | ".join(controller_names()))
    p.add_argument("--scenario", action="append", metavar="NAME",
                   help=f"{' | '.join(scenario_names())} or FILE.toml (repeat; default: both)")
    p.add_argument("--bound", type=float, required=True, metavar="E_MAX",
                   help="bound on the simulated and the certified max |e1| [m]")
    p.add_argument("--objective", default="activity", help=" | ".join(OBJECTIVES))
    p.add_argument("--method", default="lmi", help=" | ".join(METHODS))
    p.add_argument("--vary", metavar="LIST", help="gains to tune, e.g. k1,c_e1=1:50,omega_e")
    p.add_argument("--params", metavar="FILE|rig",
                   help="plant (and rig) parameters: TOML with [plant] and [rig], or the "
                        "preset rig")
    p.add_argument("--gains", metavar="FILE", help="start gains, TOML with a [gains] table")
    p.add_argument("--valve-bandwidth", type=float, metavar="HZ",
                   help="servo-valve bandwidth [Hz]: loop crossover <= half of it "
                        "(default: the rig's valve; none for an ideal valve)")
    p.add_argument("--duration", type=float, metavar="S", help="simulated time per scenario [s]")
    p.add_argument("--max-iter", type=int, default=None, metavar="N", help="solver iterations")
    p.add_argument("--out", type=Path, metavar="DIR", help="write gains.toml, tuning.json, PNG")
    p.add_argument("--json", action="store_true", help="print tuning.json's content")
    p.set_defaults(func=run_command)


def check_out_dir(path: Path | None) -> None:
    """Fail before computing if ``path`` cannot become an output folder."""
    if path is None:
        return
    if path.exists() and not path.is_dir():
        raise InputError("--out", str(path), "a folder (this is a file)")
    parent = path.resolve().parent
    while not parent.exists():
        parent = parent.parent
    if not os.access(parent, os.W_OK):
        raise InputError("--out", str(path), "a folder in a writable place")


def _problem(args):
    from ..cli import _controller_and_gains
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
    return TuningProblem.create(
        controller.name, scenarios=tuple(args.scenario or ("low-speed", "high-speed")),
        bound=args.bound, objective=args.objective, vary=args.vary, start=start,
        plant=params.plant, rig=params.rig, valve_bandwidth=wv, duration=args.duration,
    )


def run_command(args) -> int:
    from ..progress import Progress
    from .run import Infeasible, tune

    problem = _problem(args)
    check_out_dir(args.out)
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
    if args.out is not None:
        write_outputs(args.out, outcome, data)
    if args.json:
        print(json.dumps(_finite(data)))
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


def _finite(obj):
    """JSON without NaN/inf (None instead)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k): _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    if hasattr(obj, "item"):
        return _finite(obj.item())
    return obj


def write_outputs(out: Path, outcome, data: dict) -> None:
    """tuning.json and tuning.png always, gains.toml only when feasible; never half-written."""
    from ..plotting import save_figure
    from .plot import plot_iterations

    out.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".tune-", dir=out))
    try:
        (tmp / "tuning.json").write_text(json.dumps(_finite(data), indent=2, allow_nan=False)
                                         + "\n")
        save_figure(plot_iterations(outcome), tmp / "tuning.png")
        names = ["tuning.json", "tuning.png"]
        if outcome.feasible:
            outcome.gains.to_toml(tmp / "gains.toml")
            names.append("gains.toml")
        elif (out / "gains.toml").exists() and (out / "tuning.json").exists():
            (out / "gains.toml").unlink()  # a previous tune's gains must not outlive this result
        for name in names:
            os.replace(tmp / name, out / name)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
