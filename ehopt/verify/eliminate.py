"""Eliminating states from V' (the adaptive-law cancellation of the weight errors W~).

A Lyapunov function with weight errors, ``L2 = s2^2/2 + W~' W~ / (2 gamma)``, has a derivative
``L2' = a(s2, ...) + b(s2, ...)' W~``; the adaptive laws are chosen so that ``b = 0``. Then the
claim does not depend on W~ at all and W~ can be dropped from the box: a branch-and-bound in 1 + 2N
dimensions becomes one in 1. :func:`eliminate` does exactly this, and only after checking it is
valid:

1. the condition is affine in the eliminated states (structurally: its Hessian in them is zero);
2. the neighbourhood does not depend on them;
3. the coefficient ``b`` vanishes at random points of the box, relative to the size of the terms
   it is the sum of (so the cancellation, not a small ``h``, makes it zero).

If ``b`` does not vanish, the claim is false for unbounded W~ and a counterexample is constructed
on the line ``W~ = c b``; it is returned for the checker to report as a refutation.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..errors import InputError

__all__ = ["eliminate"]

POINTS = 64
TOLERANCE = 1e-10


def eliminate(system, condition: ca.SX, neighbourhood: ca.SX, targets: list[str], claim) -> tuple:
    """Drop ``targets`` from ``condition`` if it provably does not depend on them.

    Returns
    -------
    condition : casadi.SX
        The condition with the targets set to 0 (identical, when elimination is valid).
    info : dict
        What was checked; ``failed`` with a ``counterexample`` if the targets do matter.
    """
    idx = [system.states.index(s) for s in targets]
    xt = ca.vertcat(*[system.x[i] for i in idx])
    if ca.depends_on(neighbourhood, xt):
        raise InputError("claim.eliminate", targets, "states the neighbourhood does not use")
    grad = ca.gradient(condition, xt)
    hess = ca.jacobian(grad, xt)
    if hess.nnz() > 0:  # structurally affine, or not eliminable
        raise InputError("claim.eliminate", targets, "states the condition is affine in")
    # the terms grad(V)_i f_i of V' separately, to measure the size of what cancels
    zero = ca.DM.zeros(xt.numel())
    rest = [s for s in system.states if s not in targets]
    rest_sym = [system.x[system.states.index(s)] for s in rest] + [
        system.w[i] for i in range(system.w.numel())
    ]
    rest_names = rest + list(system.inputs)
    parts = ca.vertcat(*[ca.gradient(term, xt) for term in _terms(condition)])
    f = ca.Function(
        "elim",
        [ca.vertcat(*rest_sym)],
        [
            ca.substitute(grad, xt, zero),
            ca.substitute(parts, xt, zero),
            ca.substitute(condition, xt, zero),
            neighbourhood,
        ],
    )
    lo, hi = _box(claim, rest_names)
    rng = np.random.default_rng(7)
    worst, scale_seen = 0.0, 0.0
    level = float(claim.table.get("level", 0.0))
    for _ in range(POINTS):
        z = lo + (hi - lo) * rng.random(len(lo))
        b, p, a, nb = (np.asarray(v, dtype=float).ravel() for v in f(z))
        scale = float(np.max(np.abs(p))) if p.size else 0.0
        scale_seen = max(scale_seen, scale)
        size = float(np.max(np.abs(b)))
        if size > TOLERANCE * max(scale, 1e-300) and nb[0] > level:
            c = (abs(a[0]) + 1.0) / float(b @ b)
            values = dict(zip(targets, (c * b).tolist()))
            return condition, {
                "targets": targets,
                "failed": True,
                "points": POINTS,
                "max_coefficient": size,
                "term_scale": scale,
                "counterexample": {"z": z.tolist(), "names": rest_names, "eliminated": values},
                "counterexample_values": values,
            }
        worst = max(worst, size / max(scale, 1e-300))
    return ca.substitute(condition, xt, zero), {
        "targets": targets,
        "failed": False,
        "points": POINTS,
        "max_relative_coefficient": worst,
        "term_scale": scale_seen,
        "method": "affine in the targets (structural), coefficient zero at random points",
    }


def _terms(expr: ca.SX) -> list[ca.SX]:
    """The summands of a sum expression (top-level + and -), for measuring cancellation."""
    out, stack = [], [(expr, 1.0)]
    while stack:
        e, sign = stack.pop()
        if e.is_op(ca.OP_ADD):
            stack += [(e.dep(0), sign), (e.dep(1), sign)]
        elif e.is_op(ca.OP_SUB):
            stack += [(e.dep(0), sign), (e.dep(1), -sign)]
        else:
            out.append(sign * e)
    return out


def _box(claim, names):
    lo, hi = [], []
    for n in names:
        box = claim.states.get(n) or claim.inputs.get(n)
        if box is None:
            raise InputError(f"states.{n}", None, "a box for every state that is not eliminated")
        lo.append(box[0])
        hi.append(box[1])
    return np.array(lo), np.array(hi)
