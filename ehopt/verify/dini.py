"""The derivative of V along the flow where V has kinks: the upper Dini derivative.

CasADi differentiates ``abs(u)`` as ``sign(u) u'`` (0 at u = 0) and ``max(a, b)`` as the mean of
the two sides at a tie, so on a box where a state is fixed at a kink, or whose face lies on one,
``grad(V) . f`` says V does not change where it really grows (``V = abs(x - 2)`` at x = 2 with
x' = 1 grows at the rate 1). The decrease condition is about the upper Dini derivative
``D+V(x) = limsup_{h -> 0+} (V(x(h)) - V(x)) / h`` along the trajectory; for a V built from
smooth functions and ``abs``, ``min``, ``max`` (locally Lipschitz and directionally
differentiable), it is the directional derivative ``V'(x; f(x))``, and directional derivatives
obey the chain rule. :func:`dini` builds it by forward mode over V's instructions, in two forms:

* the **point form**, exact at every point (floating point and exact confirmation): at a kink
  ``abs(u)' = |u'|`` and at a tie ``max(a, b)' = max(a', b')`` (``min``: ``min(a', b')``), chosen
  by comparisons of the values (``if_else(u == 0, |u'|, sign(u) u')``);
* the **interval form**, whose interval enclosure over a box contains the point form at every
  point of the closed box: ``abs(u)' = s u'`` with ``s = sign(u)`` where u is proven nonzero and
  ``s`` any number in [-1, 1] (a symbol kappa_k the evaluator gives the interval [-1, 1]) where
  ``u = 0`` is possible, so it covers ``|u'| = sign(u') u'``; ``max(a, b) = (a + b + |a - b|)/2``
  and ``min(a, b) = (a + b - |a - b|)/2`` reduce to it. That is the maximum over the pieces that
  may be active, enclosed.

A V without kinks keeps CasADi's ``jacobian(V, x) f`` (unchanged: the proofs' certificates).
"""

from __future__ import annotations

import casadi as ca

__all__ = ["KINKS", "has_kinks", "dini"]

KINKS = frozenset({ca.OP_FABS, ca.OP_FMIN, ca.OP_FMAX})
_BINARY = frozenset({ca.OP_ADD, ca.OP_SUB, ca.OP_MUL, ca.OP_DIV, ca.OP_POW, ca.OP_CONSTPOW,
                     ca.OP_ATAN2, ca.OP_HYPOT, ca.OP_COPYSIGN, ca.OP_FMIN, ca.OP_FMAX, ca.OP_LT,
                     ca.OP_LE, ca.OP_EQ, ca.OP_NE, ca.OP_AND, ca.OP_OR, ca.OP_IF_ELSE_ZERO,
                     ca.OP_FMOD})


def has_kinks(expr: ca.SX, inputs: list[ca.SX]) -> bool:
    """Whether ``expr`` (over ``inputs``) contains ``abs``, ``min`` or ``max``."""
    f = ca.Function("kinks", inputs, [expr])
    return any(f.instruction_id(k) in KINKS for k in range(f.n_instructions()))


_PARTIALS: dict = {}


def _partials(op: int, binary: bool):
    """d op(a, b)/da and /db as expressions of symbols a, b (CasADi's own rules)."""
    key = (op, binary)
    if key not in _PARTIALS:
        a, b = ca.SX.sym("a"), ca.SX.sym("b")
        r = ca.SX.binary(op, a, b) if binary else ca.SX.unary(op, a)
        _PARTIALS[key] = (a, b, ca.jacobian(r, a), ca.jacobian(r, b) if binary else None)
    return _PARTIALS[key]


def _is_zero(e: ca.SX) -> bool:
    return e.is_zero()


def dini(expr: ca.SX, inputs: list[ca.SX], x: ca.SX, f: ca.SX, *, interval: bool = True):
    """The directional derivative of ``expr`` along ``x' = f``.

    Parameters
    ----------
    expr : casadi.SX
        V, a scalar over the symbol vectors ``inputs`` (one of which is ``x``).
    x, f : casadi.SX
        The states and their rates.
    interval : bool
        Also build the interval form.

    Returns
    -------
    point : casadi.SX
        The point form (exact directional derivative at every point).
    interval : casadi.SX or None
        The interval form, over ``inputs`` and the symbols ``kappas``.
    kappas : list of casadi.SX
        One symbol per kink, to be enclosed by [-1, 1].
    """
    fn = ca.Function("dini", inputs, [expr])
    elems = [ca.vertsplit(v) if v.numel() else [] for v in inputs]
    x_index = next(i for i, v in enumerate(inputs) if v.numel() and ca.is_equal(v, x))
    seeds = ca.vertsplit(f)
    n = fn.sz_w()
    val: list = [None] * n
    tp: list = [None] * n  # point-form tangents
    ti: list = [None] * n  # interval-form tangents
    kappas: list = []
    zero = ca.SX(0)
    out_p = out_i = zero

    def sigma(u):
        k = ca.SX.sym(f"kappa_{len(kappas)}")
        kappas.append(k)
        return ca.fmin(1, ca.fmax(-1, ca.if_else(u == 0, k, ca.sign(u))))

    for k in range(fn.n_instructions()):
        op, ins, o = fn.instruction_id(k), fn.instruction_input(k), fn.instruction_output(k)
        if op == ca.OP_CONST:
            val[o[0]], tp[o[0]], ti[o[0]] = ca.SX(fn.instruction_constant(k)), zero, zero
            continue
        if op == ca.OP_INPUT:
            val[o[0]] = elems[ins[0]][ins[1]]
            t = seeds[ins[1]] if ins[0] == x_index else zero
            tp[o[0]] = ti[o[0]] = t
            continue
        if op == ca.OP_OUTPUT:
            out_p, out_i = tp[ins[0]], ti[ins[0]]
            continue
        binary = op in _BINARY
        a = val[ins[0]]
        b = val[ins[1]] if binary else None
        r = ca.SX.binary(op, a, b) if binary else ca.SX.unary(op, a)
        ta, tb = tp[ins[0]], (tp[ins[1]] if binary else zero)
        ia, ib = ti[ins[0]], (ti[ins[1]] if binary else zero)
        if op == ca.OP_FABS:
            p = ca.if_else(a == 0, ca.fabs(ta), ca.sign(a) * ta)
            i = sigma(a) * ia if interval and not _is_zero(ia) else zero
        elif op in (ca.OP_FMAX, ca.OP_FMIN):
            big = ca.fmax if op == ca.OP_FMAX else ca.fmin
            first = (a > b) if op == ca.OP_FMAX else (a < b)
            p = ca.if_else(a == b, big(ta, tb), ca.if_else(first, ta, tb))
            i = zero
            if interval and not (_is_zero(ia) and _is_zero(ib)):
                sgn = 1 if op == ca.OP_FMAX else -1
                i = 0.5 * (ia + ib + sgn * sigma(a - b) * (ia - ib))
        else:
            sa, sb, da, db = _partials(op, binary)
            subs_from = [sa, sb] if binary else [sa]
            subs_to = [a, b] if binary else [a]
            p, i = zero, zero
            for d, tpx, tix in ((da, ta, ia), (db, tb, ib)):
                if d is None or (_is_zero(tpx) and _is_zero(tix)):
                    continue
                dv = ca.substitute([d], subs_from, subs_to)[0]
                if not _is_zero(tpx):
                    p = p + dv * tpx
                if interval and not _is_zero(tix):
                    i = i + dv * tix
        val[o[0]], tp[o[0]], ti[o[0]] = r, p, i
    return out_p, (out_i if interval else None), kappas
