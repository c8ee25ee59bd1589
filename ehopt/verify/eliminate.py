"""Eliminating states from V' (the adaptive-law cancellation of the weight errors W~).

A Lyapunov function with weight errors, ``L2 = s2^2/2 + W~' W~ / (2 gamma)``, has a derivative
``L2' = a(s2, ...) + b(s2, ...)' W~``; the adaptive laws are chosen so that ``b = 0``. Then the
claim does not depend on W~ at all and W~ can be dropped from the box: a branch-and-bound in
1 + 2N dimensions becomes one in 1. :func:`eliminate` drops them only on a *proof* that the
condition does not depend on them (never on random points or a tolerance):

1. **structurally**: the condition of the claim's exact form (:mod:`ehopt.verify.sound`, every
   constant a symbol with its exact rational value) is expanded into a polynomial with
   :class:`fractions.Fraction` coefficients over atoms (the variables, and every non-polynomial
   subexpression such as ``atan(K s2)`` as an opaque atom keyed by its own canonical form); the
   targets must not occur in any atom, and every monomial containing a target must have a zero
   coefficient. This is exact real arithmetic: no rounding, no sampling.
2. **by enclosure**: if the targets occur only polynomially and at most linearly (so the
   condition is affine in them), the coefficient ``b`` is enclosed over the box of the other
   variables by the sound interval evaluator; an enclosure that is exactly ``{0}`` proves it.

Otherwise the targets matter (or we cannot tell): counterexamples are sought on the line
``W~ = c b(z)`` (and at ``W~ = +-1``), each confirmed in exact arithmetic
(:func:`ehopt.verify.exact.confirm`), and the claim is refuted; without one the result is
undecided (``info["undecided"]``).
"""

from __future__ import annotations

from fractions import Fraction

import casadi as ca
import numpy as np

from ..errors import InputError

__all__ = ["eliminate", "canonical_polynomial"]

_MAX_TERMS = 20000
_MAX_INT_POW = 16


class _TooLarge(Exception):
    pass


def _accumulate(out: dict, terms) -> dict:
    """Add (monomial, coefficient) pairs into ``out``, dropping exact zeros."""
    for m, c in terms:
        v = out.get(m, 0) + c
        if v:
            out[m] = v
        else:
            out.pop(m, None)
    if len(out) > _MAX_TERMS:
        raise _TooLarge
    return out


def _pmul(a: dict, b: dict) -> dict:
    if len(a) * len(b) > 4 * _MAX_TERMS:  # refuse before the work, not after it
        raise _TooLarge
    return _accumulate({}, ((_mono_mul(ma, mb), ca_ * cb) for ma, ca_ in a.items()
                            for mb, cb in b.items()))


def _mono_mul(a: tuple, b: tuple) -> tuple:
    if not a:
        return b
    if not b:
        return a
    d = dict(a)
    for k, e in b:
        d[k] = d.get(k, 0) + e
    return tuple(sorted(d.items()))


def _padd(a: dict, b: dict, sign: int = 1) -> dict:
    return _accumulate(dict(a), ((m, sign * c) for m, c in b.items()))


def _const(p: dict):
    """The Fraction value of a constant polynomial, or None."""
    if not p:
        return Fraction(0)
    if len(p) == 1 and () in p:
        return p[()]
    return None


def canonical_polynomial(f: ca.Function, exact: dict | None = None):
    """Canonical form of the scalar output of an SX Function, in exact rational arithmetic.

    Parameters
    ----------
    f : casadi.Function
        An SX Function with one scalar output.
    exact : dict, optional
        ``{(input index, nonzero): Fraction}``: inputs with known exact rational values (the
        claim's constants); the others are variables.

    Returns
    -------
    poly : dict
        Monomial (sorted tuple of ``(atom, power)``) to nonzero Fraction coefficient.
    atoms : dict
        Atom id to ``(key, inputs)``: ``inputs`` is the set of ``(input index, nonzero)`` the
        atom depends on (a variable atom depends on itself).
    None, None when the expansion exceeds its size limit.
    """
    exact = exact or {}
    ids: dict = {}
    deps: dict = {}
    w: list = [None] * f.sz_w()
    wdeps: list = [frozenset()] * f.sz_w()

    def atom(key, dep):
        if key not in ids:
            ids[key] = len(ids)
            deps[ids[key]] = (key, dep)
        return {((ids[key], 1),): Fraction(1)}

    def key_of(p):
        return frozenset(p.items())

    from .budget import check as budget_check  # the time budget covers the expansion

    try:
        for k in range(f.n_instructions()):
            budget_check("expanding V' for the elimination")
            op, ins, o = f.instruction_id(k), f.instruction_input(k), f.instruction_output(k)
            o0 = o[0]
            if op == ca.OP_CONST:
                c = float(f.instruction_constant(k))
                if not np.isfinite(c):
                    return None, None
                w[o0], wdeps[o0] = ({(): Fraction(c)} if c else {}), frozenset()
                continue
            if op == ca.OP_INPUT:
                where = (ins[0], ins[1])
                if where in exact:
                    q = exact[where]
                    w[o0], wdeps[o0] = ({(): q} if q else {}), frozenset()
                else:
                    w[o0], wdeps[o0] = atom(("in", where), frozenset([where])), frozenset([where])
                continue
            if op == ca.OP_OUTPUT:
                return w[ins[0]], deps
            a = w[ins[0]]
            da = wdeps[ins[0]]
            binary = op in _BINARY
            b = w[ins[1]] if binary else None
            db = wdeps[ins[1]] if binary else frozenset()
            dep = da | db
            if op == ca.OP_ASSIGN:
                r = a
            elif op == ca.OP_ADD:
                r = _padd(a, b)
            elif op == ca.OP_SUB:
                r = _padd(a, b, -1)
            elif op == ca.OP_NEG:
                r = {m: -c for m, c in a.items()}
            elif op == ca.OP_TWICE:
                r = {m: 2 * c for m, c in a.items()}
            elif op == ca.OP_MUL:
                r = _pmul(a, b)
            elif op == ca.OP_SQ:
                r = _pmul(a, a)
            elif op in (ca.OP_DIV, ca.OP_INV):
                num, den = (a, b) if op == ca.OP_DIV else ({(): Fraction(1)}, a)
                dd = db if op == ca.OP_DIV else da
                cden = _const(den)
                if cden is not None and cden != 0:
                    r = {m: c / cden for m, c in num.items()}
                else:
                    r = _pmul(num, atom(("inv", key_of(den)), dd))
            elif op in (ca.OP_POW, ca.OP_CONSTPOW) and _const(b) is not None and (
                _const(b).denominator == 1 and 0 <= _const(b) <= _MAX_INT_POW
            ):
                r = {(): Fraction(1)}
                for _ in range(int(_const(b))):
                    r = _pmul(r, a)
            else:
                key = (op, key_of(a)) if b is None else (op, key_of(a), key_of(b))
                r = atom(key, dep)
            w[o0], wdeps[o0] = r, dep
    except _TooLarge:
        return None, None
    return None, None


_BINARY = {getattr(ca, n) for n in (
    "OP_ADD", "OP_SUB", "OP_MUL", "OP_DIV", "OP_POW", "OP_CONSTPOW", "OP_ATAN2", "OP_HYPOT",
    "OP_COPYSIGN", "OP_FMIN", "OP_FMAX", "OP_LT", "OP_LE", "OP_EQ", "OP_NE", "OP_AND", "OP_OR",
    "OP_IF_ELSE_ZERO", "OP_FMOD", "OP_REMAINDER") if hasattr(ca, n)}


def _structural(sound, cond, xt_idx: set[int]):
    """'independent', 'affine' (targets only in degree-1 monomials) or 'unknown'."""
    inputs = [sound.x, sound.w, sound.p]
    f = ca.Function("canon", inputs, [cond])
    exact = {(2, k): c.exact for k, c in enumerate(sound.constants) if c.exact is not None}
    poly, atoms = canonical_polynomial(f, exact)
    if poly is None:
        return "too large to expand exactly"
    targets = {(0, i) for i in xt_idx}
    target_atoms = set()
    for aid, (key, dep) in atoms.items():
        if key[0] == "in" and key[1] in targets:
            target_atoms.add(aid)
        elif dep & targets:
            # a target inside a non-polynomial subexpression (sign(W~), ...)
            return "they occur inside a non-polynomial subexpression"
    degree = max((sum(e for aid, e in m if aid in target_atoms) for m in poly), default=0)
    return "independent" if degree == 0 else "affine" if degree == 1 else \
        f"V' is of degree {degree} in them"


def eliminate(system, sound, condition: ca.SX, neighbourhood: ca.SX, targets: list[str],
              claim) -> tuple:
    """Drop ``targets`` from ``condition`` if it provably does not depend on them.

    Returns
    -------
    condition : casadi.SX
        The (float) condition with the targets set to 0 (when elimination is proven).
    info : dict
        What was proven and how; ``failed`` with a ``counterexample`` if the targets matter
        (confirmed exactly), ``undecided`` with a ``reason`` if neither could be shown.
    """
    idx = [system.states.index(s) for s in targets]
    xt = ca.vertcat(*[system.x[i] for i in idx])
    if ca.depends_on(neighbourhood, xt) or ca.depends_on(sound.full_neighbourhood, xt):
        raise InputError("claim.eliminate", targets, "states the neighbourhood does not use")
    if any(ca.depends_on(d, xt) for d in sound.full_domain):
        raise InputError("claim.eliminate", targets,
                         "states no square root, logarithm or divisor of the claim involves")
    zero = ca.DM.zeros(xt.numel())
    info = {"targets": targets, "failed": False}
    # V must be polynomial in the targets (with coefficients that are functions of the other
    # variables): then V's continuity flags, evaluated with the targets in [-1, 1], hold for all
    # of their values (sign(W~ - 2) would jump only beyond that interval)
    v_how = _structural(sound, sound.V, set(idx))
    if v_how.startswith(("they occur", "too large")):
        info.update(undecided=True, method="not proven",
                    reason=f"V is not proven polynomial in the eliminated states ({v_how})")
        return ca.substitute(condition, xt, zero), info
    sound_cond = sound.full_condition
    how = _structural(sound, sound_cond, set(idx))
    if how == "independent":
        info["method"] = ("proven: the condition, expanded in exact rational arithmetic, has no "
                          "term in the eliminated states")
        info["sound_condition"] = ca.substitute(sound_cond, xt, zero)
        return ca.substitute(condition, xt, zero), info
    rest = [s for s in system.states if s not in targets]
    rest_sym = ca.vertcat(*[system.x[system.states.index(s)] for s in rest], system.w)
    rest_names = rest + list(system.inputs)
    lo, hi = _box(claim, rest_names)
    if how == "affine":
        b_sound = ca.substitute(ca.gradient(sound_cond, xt), xt, zero)
        from .interval import IntervalFunction

        F = IntervalFunction(ca.Function("b", [rest_sym, sound.p], [b_sound]))
        (blo,), (bhi,) = F([lo, sound.p_lo], [hi, sound.p_hi])
        if np.all(blo == 0) and np.all(bhi == 0):
            info["method"] = ("proven: the condition is affine in the eliminated states and the "
                              "enclosure of their coefficient over the box is exactly {0}")
            info["sound_condition"] = ca.substitute(sound_cond, xt, zero)
            return ca.substitute(condition, xt, zero), info
    cex = _search_counterexample(system, sound, condition, neighbourhood, xt, idx, rest_sym,
                                 rest_names, lo, hi, claim, how == "affine")
    if cex is not None:
        z, values = cex
        info.update(failed=True, counterexample={"z": z.tolist(), "names": rest_names,
                                                 "eliminated": values},
                    counterexample_values=values,
                    method="the eliminated states matter: exact counterexample")
        return condition, info
    info.update(undecided=True, method="not proven",
                reason=("V' is not proven independent of the eliminated states "
                        f"({'affine, coefficient not proven zero' if how == 'affine' else how})"
                        " and no exact counterexample was found"))
    # the checker stops at "undecided" before any evaluation; the placeholder only keeps the
    # problem's Functions free of the eliminated symbols
    return ca.substitute(condition, xt, zero), info


def _search_counterexample(system, sound, condition, neighbourhood, xt, idx, rest_sym,
                           rest_names, lo, hi, claim, affine, n_points=256, tries=24):
    """Points z of the box and W~ on the line c b(z) (or +-1), confirmed exactly."""
    from .exact import confirm
    from .sobol import sobol

    zero = ca.DM.zeros(xt.numel())
    b = ca.substitute(ca.gradient(condition, xt), xt, zero)
    a = ca.substitute(condition, xt, zero)
    fz = ca.Function("elim", [rest_sym, xt], [condition, neighbourhood, a, b])
    d = len(lo)
    pts = sobol(max(d, 1), n_points, seed=7)[:, :d]
    # inside the box (lo (1 - u) + hi u neither overflows nor, once clipped, leaves it)
    Z = [np.clip(lo * (1 - u) + hi * u, lo, hi) for u in pts] + [np.clip(0.5 * lo + 0.5 * hi,
                                                                         lo, hi)]
    if d <= 12:
        Z += [np.array(c) for c in np.array(np.meshgrid(*zip(lo, hi), indexing="ij")).reshape(
            d, -1).T]
    level = float(claim.table.get("level", 0.0))
    strict = claim.condition != "bound"
    cands = []
    n = xt.numel()
    for z in Z:
        _, nb0, a0, b0 = (np.asarray(v, float).ravel() for v in fz(z, np.zeros(n)))
        if not (nb0[0] > level):
            continue
        lines = [np.ones(n), -np.ones(n)]
        bb = float(b0 @ b0)
        if affine and bb > 0 and np.isfinite(bb):
            lines.insert(0, (abs(a0[0]) + 1.0) / bb * b0)
        for wv in lines:
            c, nb = (float(np.asarray(v).ravel()[0]) for v in fz(z, wv)[:2])
            if nb > level and ((c >= 0) if strict else (c > 0)):
                cands.append((c, z, wv))
    # the largest conditions first, at 3 significant digits, then in Sobol order: near-ties
    # differ in the last bits of the host's libm, which must not choose the certificate's point
    cands.sort(key=lambda t: -float(f"{t[0]:.3g}"))
    rest_states = [s for s in system.states if system.states.index(s) not in idx]
    for _, z, wv in cands[:tries]:
        x = np.zeros(len(system.states))
        for i, s in enumerate(rest_states):
            x[system.states.index(s)] = z[i]
        x[idx] = wv
        w = z[len(rest_states):]
        if confirm(sound, x, w, strict=strict, level=level).confirmed:
            return z, dict(zip([system.states[i] for i in idx], wv.tolist()))
    return None


def _box(claim, names):
    lo, hi = [], []
    for n in names:
        box = claim.states.get(n) or claim.inputs.get(n)
        if box is None:
            raise InputError(f"states.{n}", None, "a box for every state that is not eliminated")
        lo.append(box[0])
        hi.append(box[1])
    return np.array(lo), np.array(hi)
