"""Exact proof that an SX expression is identically zero (used for the controller reductions).

Used to *prove* the controller systems' reductions (docs/verification.md, "Systems"): the
difference between a hand-reduced right-hand side and the one automatic differentiation derives
from the controller's own expressions is walked instruction by instruction as a Laurent
polynomial with :class:`fractions.Fraction` coefficients over *atoms*: the inputs, every
non-rational subexpression such as ``atan(K s1)`` or ``sqrt(ps - p1)`` (opaque, keyed by its
operation and the canonical form of its arguments), and the inverse ``1/P`` of every polynomial P
that is not a monomial (a monomial's inverse has negative exponents). Nothing is sampled and
nothing is rounded: if the expression expands to the zero polynomial, it is 0 at every point
where every inverted polynomial is nonzero and every atom is defined, whatever values the atoms
take there. The converse does not hold (atoms are treated as independent; ``P * (1/P)`` is
cancelled only where an operand contains P literally), so a failure proves nothing either way.
"""

from __future__ import annotations

from fractions import Fraction

import casadi as ca
import numpy as np

from .eliminate import _BINARY, _TooLarge

__all__ = ["is_identically_zero", "are_identically_zero", "IdentityProof"]

_MAX_POW = 16


class IdentityProof:
    """Outcome of :func:`is_identically_zero`: ``proven`` and, if not, ``reason``; the number
    of atoms and of distinct denominator factors of the proof."""

    def __init__(self, proven: bool, reason: str = "", atoms: int = 0, factors: int = 0):
        self.proven, self.reason, self.atoms, self.factors = proven, reason, atoms, factors

    def __bool__(self):
        return self.proven

    def __repr__(self):
        return f"IdentityProof({self.proven}, {self.reason!r}, atoms={self.atoms})"


def _normalise(p: dict):
    """(c, q) with p = c q and q's first monomial (in sorted order) of coefficient 1."""
    first = min(p)
    c = p[first]
    return c, {m: v / c for m, v in p.items()}


def _key(p: dict):
    return frozenset(p.items())


def _mono(a: tuple, b: tuple) -> tuple:
    """Product of Laurent monomials (exponents may be negative; zero exponents dropped)."""
    if not a:
        return b
    if not b:
        return a
    if len(b) > len(a):
        a, b = b, a
    d = dict(a)
    for k, e in b:
        v = d.get(k, 0) + e
        if v:
            d[k] = v
        else:
            del d[k]
    return tuple(sorted(d.items()))


def is_identically_zero(expr: ca.SX, max_terms: int = 50_000) -> IdentityProof:
    """Prove ``expr`` (a scalar SX over any symbols) identically zero, exactly.

    Values are Laurent polynomials over atoms: the inverse of a single monomial is a monomial
    with negative exponents (``m * (x / m) = x``); the inverse of any other polynomial P is an
    atom ``1/P``, and multiplying by an operand that is literally P (up to a constant) removes
    one power of that atom (``g * (b / g) = b``). Both are identities wherever P is nonzero.

    Returns
    -------
    IdentityProof
        ``proven`` True when the expression expands to the zero polynomial.
    """
    return _walk([expr], max_terms)[0]


def are_identically_zero(exprs: list, max_terms: int = 50_000) -> list[IdentityProof]:
    """:func:`is_identically_zero` of each of ``exprs``, in one walk of their shared graph.

    The expressions of a controller's reductions share large subexpressions (s2, the RBF
    basis, the gains): one multi-output walk expands each shared node once instead of once per
    expression. Each output is proven exactly as by :func:`is_identically_zero` (same rules,
    same atoms for the same subexpressions); an output whose walk exceeds ``max_terms``, or
    that divides by zero, is retried alone so the others keep their proofs.
    """
    if not exprs:
        return []
    proofs = _walk(exprs, max_terms)
    return [p if p.proven or p.reason != _SHARED else _walk([e], max_terms)[0]
            for p, e in zip(proofs, exprs)]


_SHARED = "shared walk failed"


class _NonFinite(Exception):
    pass


def _walk(exprs: list, max_terms: int) -> list[IdentityProof]:
    exprs = [ca.SX(e) for e in exprs]
    syms = ca.symvar(ca.vertcat(*exprs))
    f = ca.Function("identity", syms, exprs)
    out: list = [None] * len(exprs)
    ids: dict = {}
    inv_of: dict = {}  # key of a normalised polynomial -> id of its inverse atom
    inv_poly: dict = {}  # id of an inverse atom -> its normalised polynomial
    w: list = [None] * f.sz_w()

    def atom(key):
        if key not in ids:
            ids[key] = len(ids)
        return {((ids[key], 1),): Fraction(1)}

    def check(p):
        if len(p) > max_terms:
            raise _TooLarge
        return p

    def padd(a, b, sign=1):
        out = dict(a)
        for m, c in b.items():
            v = out.get(m, 0) + sign * c
            if v:
                out[m] = v
            else:
                out.pop(m, None)
        return check(out)

    def plain_mul(a, b):
        if len(a) * len(b) > 4 * max_terms:
            raise _TooLarge
        if len(b) > len(a):
            a, b = b, a
        if len(b) == 1:  # a monomial times a: monomials are a group, so no two terms merge
            (mb, cb), = b.items()
            if cb == 1:
                return check({_mono(m, mb): c for m, c in a.items()})
            return check({_mono(m, mb): c * cb for m, c in a.items()})
        out: dict = {}
        for ma, ca_ in a.items():
            for mb, cb in b.items():
                m = _mono(ma, mb)
                v = out.get(m, 0) + ca_ * cb
                if v:
                    out[m] = v
                else:
                    out.pop(m, None)
        return check(out)

    def cancel(a, b):
        """a * b where a contains c P (P a polynomial whose inverse atom occurs in b): the part
        c P times b loses one power of 1/P, the rest R of a = c P + R multiplies normally."""
        present = {k for m in b for k, _ in m if k in inv_poly}
        for aid in present:
            q = inv_poly[aid]
            first = min(q)
            if first not in a:
                continue
            c = a[first]  # q's first coefficient is 1
            if any(a.get(m) != c * v for m, v in q.items()):
                continue
            rest_a = {m: v for m, v in a.items() if m not in q}
            with_inv = {m: v for m, v in b.items() if any(k == aid for k, _ in m)}
            rest_b = {m: v for m, v in b.items() if m not in with_inv}
            out = {_mono(m, ((aid, -1),)): c * v for m, v in with_inv.items()}
            if rest_b:  # c P times the terms of b without 1/P
                out = padd(out, plain_mul({m: c * v for m, v in q.items()}, rest_b))
            return padd(out, mul(rest_a, b)) if rest_a else check(out)
        return None

    def mul(a, b):
        if not a or not b:
            return {}
        for x, y in ((a, b), (b, a)):
            r = cancel(x, y)
            if r is not None:
                return r
        return plain_mul(a, b)

    def inv(a):
        if not a:
            raise ZeroDivisionError
        if len(a) == 1:  # a monomial: negate its exponents
            (m, c), = a.items()
            return {tuple((k, -e) for k, e in m): 1 / c}
        c, q = _normalise(a)
        k = _key(q)
        if k not in inv_of:
            inv_of[k] = len(ids)
            inv_poly[len(ids)] = q
            ids[("inv", k)] = len(ids)
        return {((inv_of[k], 1),): 1 / c}

    try:
        for k in range(f.n_instructions()):
            op, ins, o = f.instruction_id(k), f.instruction_input(k), f.instruction_output(k)
            if op == ca.OP_CONST:
                c = float(f.instruction_constant(k))
                if not np.isfinite(c):
                    raise _NonFinite
                w[o[0]] = {(): Fraction(c)} if c else {}
                continue
            if op == ca.OP_INPUT:
                w[o[0]] = atom(("in", ins[0], ins[1]))
                continue
            if op == ca.OP_OUTPUT:
                num = w[ins[0]]
                out[o[0]] = (IdentityProof(False, f"{len(num)} terms do not cancel", len(ids),
                                           len(inv_of)) if num
                             else IdentityProof(True, "", len(ids), len(inv_of)))
                continue
            a = w[ins[0]]
            b = w[ins[1]] if op in _BINARY else None
            if op == ca.OP_ASSIGN:
                r = a
            elif op == ca.OP_ADD:
                r = padd(a, b)
            elif op == ca.OP_SUB:
                r = padd(a, b, -1)
            elif op == ca.OP_NEG:
                r = {m: -c for m, c in a.items()}
            elif op == ca.OP_TWICE:
                r = {m: 2 * c for m, c in a.items()}
            elif op == ca.OP_MUL:
                r = mul(a, b)
            elif op == ca.OP_SQ:
                r = mul(a, a)
            elif op == ca.OP_DIV:
                r = mul(a, inv(b))
            elif op == ca.OP_INV:
                r = inv(a)
            elif (op in (ca.OP_POW, ca.OP_CONSTPOW) and set(b) <= {()}
                  and b.get((), Fraction(0)).denominator == 1
                  and abs(b.get((), Fraction(0))) <= _MAX_POW):
                n = int(b.get((), Fraction(0)))
                r = {(): Fraction(1)}
                for _ in range(abs(n)):
                    r = mul(r, a)
                if n < 0:
                    r = inv(r)
            else:
                key = (op, _key(a)) if b is None else (op, _key(a), _key(b))
                r = atom(key)
            w[o[0]] = r
    except (_TooLarge, ZeroDivisionError, _NonFinite) as exc:
        if len(exprs) > 1:  # which output failed is not known: each is retried alone
            return [p if p is not None and p.proven else IdentityProof(False, _SHARED)
                    for p in out]
        if isinstance(exc, _TooLarge):
            return [IdentityProof(False, "too large to expand exactly", len(ids), len(inv_of))]
        if isinstance(exc, _NonFinite):
            return [IdentityProof(False, "a constant is not finite")]
        return [IdentityProof(False, "a division by an expression that is identically zero")]
    return [p if p is not None else IdentityProof(False, "no output") for p in out]
