"""Benchmark of the sound verification level: time per claim and dimension scaling.

Measures (best of a few runs, on this machine):

* every claim of ``proofs/`` at the sound level: status, boxes processed, wall time and the
  branch-and-bound throughput in boxes per second;
* regions of attraction (issue 7 §5): ``--maximize-region`` on the reversed Van der Pol
  oscillator ``x1' = -x2, x2' = x1 + (x1^2 - 1) x2`` with ``V = 1.5 x1^2 - x1 x2 + x2^2``: the
  certified and the refuted level, the time, and the true maximal level computed independently
  (SLSQP minimising V on ``{V' = 0}``, many starts); and the time to check one level, the task
  the dReal-based tools (LyZNet and its predecessors) time at about 0.1-0.3 s;
* boxes per second against the size of the interval program (issue 14 point 7), on dense
  quadratic V over n states (``long_claim``): ``boxes/s x instructions`` and the cost of one
  evaluation per box at 1 and at 256 boxes a call; and, on a wider box closed in a few dozen
  boxes, the branch-and-bound with plain bisection against filled splits (same run);
* how the box count and time grow with the state dimension, on stable linear systems
  ``x' = A x`` (``A = -I + S``, S skew with entries 0.5) with V = x' P x from an LMI (cvxpy with
  Clarabel), on ``[-1, 1]^n`` outside ``{V <= 1e-2}``.

Usage::

    python benchmarks/bench_verify.py --out DIR [--short]

Writes ``DIR/verify_benchmark.json`` and ``DIR/verify_benchmark.md`` (atomically) and prints the
Markdown. Timings are measurements, never asserted on.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

from ehopt.records import atomic_write_text
from ehopt.verify.check import verify_claim
from ehopt.verify.claims import claim_from_dict, load_claim

ROOT = Path(__file__).resolve().parents[1]


def _best(fn, repeats: int):
    best, result = float("inf"), None
    for _ in range(repeats):
        start = time.perf_counter()
        result = fn()
        best = min(best, time.perf_counter() - start)
    return best, result


SHORT_PROOFS = ("step1-paper-eq25", "combined-paper", "combined-corrected")
"""The claims the short mode times (the tests' proofs test verifies every claim of proofs/)."""


def bench_proofs(repeats: int, only=None) -> list[dict]:
    rows = []
    for path in sorted((ROOT / "proofs").glob("*.toml")):
        if only is not None and path.stem not in only:
            continue
        claim = load_claim(path)
        wall, res = _best(lambda c=claim: verify_claim(c, "sound"), repeats)
        rows.append({"claim": claim.name, "status": res.status, "expect": claim.expect,
                     "variables": len(res.problem.names), "wall_s": wall,
                     "boxes": res.stats.get("boxes_processed"),
                     "bnb_s": res.stats.get("bnb_s"),
                     "boxes_per_s": res.stats.get("boxes_per_s")})
    return rows


def _lmi(A: np.ndarray) -> np.ndarray:
    import cvxpy as cp

    n = A.shape[0]
    P = cp.Variable((n, n), symmetric=True)
    cp.Problem(cp.Minimize(cp.trace(P)),
               [P >> np.eye(n), A.T @ P + P @ A << -np.eye(n)]).solve(solver=cp.CLARABEL)
    return np.asarray(P.value)


def linear_claim(n: int) -> dict:
    S = np.zeros((n, n))
    for i in range(n - 1):
        S[i, i + 1], S[i + 1, i] = 0.5, -0.5
    A = -np.eye(n) + S
    P = _lmi(A)
    names = [f"x{i + 1}" for i in range(n)]
    V = " + ".join(f"({float(P[i, j])!r})*{a}*{b}" for i, a in enumerate(names)
                   for j, b in enumerate(names))
    return {"claim": {"system": "linear", "matrix": A.tolist(), "lyapunov": V, "level": 1e-2},
            "states": {a: [-1.0, 1.0] for a in names}, "budget": {"max_seconds": 300}}


def bench_dimensions(dims: list[int], repeats: int) -> list[dict]:
    rows = []
    for n in dims:
        claim = claim_from_dict(linear_claim(n), name=f"linear-{n}d")
        wall, res = _best(lambda c=claim: verify_claim(c, "sound"), repeats)
        rows.append({"dimension": n, "status": res.status, "wall_s": wall,
                     "boxes": res.stats.get("boxes_processed"),
                     "boxes_per_s": res.stats.get("boxes_per_s"),
                     "max_depth": res.stats.get("max_depth")})
    return rows


def long_claim(n: int, width: float = 0.1) -> dict:
    """A dense quadratic V over n states (n^2 terms; V' has several hundred for n >= 8) of a
    weakly coupled nonlinear system; x0 in [0.5, 1], the others in [-width, width]: with 0.1
    the condition closes in 1-3 boxes, with 0.12 in a few dozen (issue 14 point 7's case)."""
    names = [f"x{i}" for i in range(n)]
    V = " + ".join(f"{1.0 if i == j else 0.01 * (1 + (7 * i + 3 * j) % 5)!r}*{a}*{b}"
                   for i, a in enumerate(names) for j, b in enumerate(names))
    dyn = {a: f"-{a} + 0.1*{names[(i + 1) % n]} - 0.1*{names[i - 1]} "
              f"+ 0.05*{names[(i + 1) % n]}*{names[i - 1]}" for i, a in enumerate(names)}
    return {"claim": {"system": "expression", "lyapunov": V, "neighbourhood": "x0^2",
                      "level": 0.25},
            "dynamics": dyn,
            "states": {a: ([0.5, 1.0] if i == 0 else [-width, width])
                       for i, a in enumerate(names)}}


def bench_expression_size(sizes: list[int], repeats: int) -> list[dict]:
    """Boxes per second against the size of the interval program (issue 14 point 7): the cost
    of a box should grow no faster than the expression, so ``boxes/s x instructions`` should
    not fall as n grows. Also the cost of one evaluation of the condition per box at 1 and at
    256 boxes a call (a call's overhead is per instruction, shared by the boxes of a batch)."""
    from ehopt.verify.interval import IntervalFunction

    rows = []
    for n in sizes:
        claim = claim_from_dict(long_claim(n), name=f"dense-{n}")
        wall, res = _best(lambda c=claim: verify_claim(c, "sound", samples=2**10), repeats)
        sound = res.problem.sound
        fn = sound.check_function()
        instr = fn.n_instructions() + sound.gradient_function().n_instructions()
        F = IntervalFunction(fn, track_jumps=True)
        p_lo, p_hi = sound.p_lo[:, None], sound.p_hi[:, None]
        t = np.ones(1 + len(sound.kappas))
        per_box = {}
        for B in (1, 256):
            lo = np.repeat(res.problem.lo[:, None], B, axis=1)
            hi = np.repeat(res.problem.hi[:, None], B, axis=1)
            args = ([lo, p_lo, -t], [hi, p_hi, t])
            call, _ = _best(lambda F=F, args=args: F(*args), repeats)
            per_box[B] = call / B
        rate = res.stats.get("boxes_per_s")
        rows.append({"states": n, "status": res.status, "instructions": instr,
                     "boxes": res.stats.get("boxes_processed"), "wall_s": wall,
                     "boxes_per_s": rate,
                     "rate_x_instructions": rate * instr if rate else None,
                     "s_per_box_at_1": per_box[1], "s_per_box_at_256": per_box[256],
                     "us_per_box_instruction_at_256": 1e6 * per_box[256] / fn.n_instructions()})
    return rows


def bench_narrow_frontier(sizes: list[int], repeats: int) -> list[dict]:
    """A claim closed in a few dozen boxes (``long_claim(n, 0.12)``), its branch-and-bound run
    as before issue 14 point 7 (``fill=1, combine_below=0``: plain bisection, each call holds
    the 1, 2, 4, ... boxes of one tree level, and the condition and its gradient are two calls,
    so each level pays the per-instruction overhead of two calls) and with the defaults (filled
    splits: each open box of a small batch bisected up to 6 times, so the next call holds
    about 64 boxes; condition and gradient in one walk for batches up to 256 boxes), in the
    same run."""
    from ehopt.verify.bnb import branch_and_bound

    rows = []
    for n in sizes:
        problem = claim_from_dict(long_claim(n, 0.12), name=f"dense-{n}-wide").build()
        sound = problem.sound
        instr = (sound.check_function().n_instructions()
                 + sound.gradient_function().n_instructions())
        row = {"states": n, "instructions": instr}
        for key, kw in (("plain", {"fill": 1, "combine_below": 0}), ("filled", {})):
            wall, out = _best(lambda kw=kw, p=problem: branch_and_bound(p, max_seconds=300, **kw),
                              repeats)
            row[key] = {"status": out.status, "boxes": out.processed, "bnb_s": wall,
                        "boxes_per_s": out.processed / wall,
                        "rate_x_instructions": out.processed / wall * instr}
        row["speedup"] = row["plain"]["bnb_s"] / row["filled"]["bnb_s"]
        rows.append(row)
    return rows


VDP = {"claim": {"system": "expression", "lyapunov": "1.5*x1^2 - x1*x2 + x2^2", "level": 1e-2},
       "states": {"x1": [-3.0, 3.0], "x2": [-3.0, 3.0]},
       "dynamics": {"x1": "-x2", "x2": "x1 + (x1^2 - 1)*x2"}}


def vdp_true_level(starts: int = 48) -> float:
    """min V over {V' = 0, |x|^2 >= 0.01}: where {V <= C} first touches V' >= 0."""
    from scipy.optimize import minimize

    def V(x):
        return 1.5 * x[0] ** 2 - x[0] * x[1] + x[1] ** 2

    def Vd(x):
        x1, x2 = x
        return (3 * x1 - x2) * (-x2) + (2 * x2 - x1) * (x1 + (x1**2 - 1) * x2)

    best = np.inf
    for a in np.linspace(0, 2 * np.pi, starts, endpoint=False):
        r = minimize(V, [1.5 * np.cos(a), 1.5 * np.sin(a)], method="SLSQP",
                     constraints=[{"type": "eq", "fun": Vd},
                                  {"type": "ineq", "fun": lambda x: x @ x - 1e-2}],
                     options={"ftol": 1e-15, "maxiter": 500})
        if r.success and abs(Vd(r.x)) < 1e-10:
            best = min(best, float(r.fun))
    return best


def bench_region(repeats: int, starts: int = 48) -> dict:
    from ehopt.verify.region import maximize_region

    claim = claim_from_dict(VDP, name="vdp")
    times, res = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        res = maximize_region(claim, rtol=0.01)
        times.append(time.perf_counter() - start)
    true = vdp_true_level(starts)
    one = claim_from_dict({**VDP, "claim": {**VDP["claim"], "region": 2.2}}, name="vdp-2.2")
    wall_one, one_res = _best(lambda: verify_claim(one, "sound"), repeats)
    return {"certified": res.certified, "refuted": res.refuted, "true_level": true,
            "bracket_rel": (res.refuted - res.certified) / true
            if res.certified and res.refuted else None,
            "wall_s": min(times), "first_wall_s": times[0], "checks": len(res.probes),
            "one_level": {"C": 2.2, "status": one_res.status, "wall_s": wall_one,
                          "boxes": one_res.stats.get("boxes_processed")}}


def markdown(data: dict) -> str:
    lines = [f"Sound verification on this machine ({data['machine']['cpu_count']} CPUs, "
             f"{data['mode']} run, {data['date'][:10]}):", "",
             "| claim | status (expected) | variables | wall [s] | boxes | boxes/s |",
             "|---|---|---:|---:|---:|---:|"]
    for r in data["proofs"]:
        rate = f"{r['boxes_per_s']:.0f}" if r["boxes_per_s"] else "-"
        lines.append(f"| {r['claim']} | {r['status']} ({r['expect']}) | {r['variables']} | "
                     f"{r['wall_s']:.3g} | {r['boxes'] if r['boxes'] is not None else '-'} | "
                     f"{rate} |")
    r = data["region"]
    lines += ["", "Region of attraction, reversed Van der Pol, V = 1.5 x1^2 - x1 x2 + x2^2 "
              "(`--maximize-region`, tolerance 1 %):", "",
              "| certified C | refuted C | true C* (SLSQP) | bracket / C* | wall [s] (first run) "
              "| one level (C = 2.2) [s] |", "|---:|---:|---:|---:|---:|---:|",
              f"| {r['certified']:.6g} | {r['refuted']:.6g} | {r['true_level']:.6g} | "
              f"{100 * r['bracket_rel']:.2g} % | {r['wall_s']:.3g} ({r['first_wall_s']:.3g}) | "
              f"{r['one_level']['wall_s']:.3g} ({r['one_level']['status']}) |"]
    lines += ["", "Dimension scaling (stable linear systems, LMI Lyapunov matrix, "
              "[-1, 1]^n outside V <= 1e-2):", "",
              "| n | status | wall [s] | boxes | boxes/s |", "|---:|---|---:|---:|---:|"]
    for r in data["dimensions"]:
        lines.append(f"| {r['dimension']} | {r['status']} | {r['wall_s']:.3g} | {r['boxes']} | "
                     f"{r['boxes_per_s']:.0f} |")
    lines += ["", "Expression size (dense quadratic V over n states; boxes/s x instructions "
              "stays flat when the cost of a box grows no faster than the expression):", "",
              "| n | status | instructions | boxes | wall [s] | boxes/s | boxes/s x instr. "
              "| s/box, 1 box a call | s/box, 256 a call | us/box/instr. (256) |",
              "|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in data["expression_size"]:
        lines.append(f"| {r['states']} | {r['status']} | {r['instructions']} | {r['boxes']} | "
                     f"{r['wall_s']:.3g} | {r['boxes_per_s']:.3g} | "
                     f"{r['rate_x_instructions']:.3g} | {r['s_per_box_at_1']:.3g} | "
                     f"{r['s_per_box_at_256']:.3g} | "
                     f"{r['us_per_box_instruction_at_256']:.3g} |")
    lines += ["", "Narrow frontier (`long_claim(n, 0.12)`, closed in a few dozen boxes): "
              "the branch-and-bound as before (plain: `fill=1, combine_below=0`) and now "
              "(filled splits, condition and gradient in one walk), same run:", "",
              "| n | instructions | plain: boxes | plain [s] | plain boxes/s x instr. "
              "| filled: boxes | filled [s] | filled boxes/s x instr. | speed-up |",
              "|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in data["narrow_frontier"]:
        a, b = r["plain"], r["filled"]
        lines.append(f"| {r['states']} | {r['instructions']} | {a['boxes']} | {a['bnb_s']:.3g} | "
                     f"{a['rate_x_instructions']:.3g} | {b['boxes']} | {b['bnb_s']:.3g} | "
                     f"{b['rate_x_instructions']:.3g} | {r['speedup']:.2g} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--short", action="store_true", help="fewer repeats and dimensions")
    args = ap.parse_args(argv)
    repeats = 1 if args.short else 3
    dims = [1, 2, 3] if args.short else [1, 2, 3, 4, 5]
    data = {"date": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
            "mode": "short" if args.short else "full",
            "machine": {"platform": platform.platform(), "cpu_count": os.cpu_count(),
                        "python": platform.python_version()},
            "proofs": bench_proofs(repeats, SHORT_PROOFS if args.short else None),
            # 24 SLSQP starts give the 48 starts' level to the bit (2026-12-21)
            "region": bench_region(repeats, 24 if args.short else 48),
            "dimensions": bench_dimensions(dims, repeats),
            "expression_size": bench_expression_size([2, 4] if args.short else [2, 4, 8, 12, 16],
                                                     repeats),
            "narrow_frontier": bench_narrow_frontier([4, 8] if args.short else [4, 8, 12, 16],
                                                     1 if args.short else 2)}
    md = markdown(data)
    atomic_write_text(args.out / "verify_benchmark.json", json.dumps(data, indent=2) + "\n")
    atomic_write_text(args.out / "verify_benchmark.md", md)
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
