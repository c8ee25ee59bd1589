"""The exact form of a claim, for the sound level: constants as symbols, domain conditions.

CasADi folds operations on constants in floating point, while building expressions and while
differentiating them (``c1*(c2*x)`` differentiates to ``c1*c2`` rounded). The sound level must
not rest on such roundings, so :func:`lift_constants` rebuilds the claim's expressions (V, f, the
neighbourhood, rate, offset and the domain conditions) with every constant other than
``0, +-1, +-2, +-0.5`` replaced by a symbol *before* V' is formed: CasADi cannot fold symbols,
and the interval evaluator gives each symbol its exact double as a point interval (or, for the
parser's constants that are not doubles, their outward rounded enclosure). The same symbols carry
the exact values into :mod:`ehopt.verify.exact`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from fractions import Fraction

import casadi as ca
import numpy as np
from mpmath import iv

from .constants import _KEEP, Collector, Constant
from .dini import dini, has_kinks
from .exact import ExactFunction

__all__ = ["SoundForm", "lift_constants", "ELIMINATED"]

ELIMINATED = ca.SX.sym("eliminated")
"""Stands for every eliminated state in V, for V's continuity flags (given the interval [-1, 1];
:func:`ehopt.verify.eliminate.eliminate` proves V polynomial in them, so flags over [-1, 1] hold
for all values)."""


def _point_constant(sym: ca.SX, c: float) -> Constant:
    return Constant(sym, repr(c), c, c, c, Fraction(c), lambda: iv.mpf(c))


def lift_constants(inputs: list[ca.SX], exprs: list[ca.SX], start: int = 0):
    """Rebuild ``exprs`` (over the symbols ``inputs``) with their constants as fresh symbols.

    Returns
    -------
    new_exprs : list of casadi.SX
    constants : list of Constant
        One per distinct lifted value (point intervals, exact rational values).
    """
    f = ca.Function("lift", inputs, exprs)
    elems = [ca.vertsplit(v) if v.numel() else [] for v in inputs]
    w: list = [None] * f.sz_w()
    outs = [[None] * f.nnz_out(j) for j in range(f.n_out())]
    made: dict[float, Constant] = {}
    for k in range(f.n_instructions()):
        op, ins, o = f.instruction_id(k), f.instruction_input(k), f.instruction_output(k)
        if op == ca.OP_CONST:
            c = float(f.instruction_constant(k))
            if c in _KEEP or not np.isfinite(c):
                w[o[0]] = ca.SX(c)
            else:
                if c not in made:
                    made[c] = _point_constant(ca.SX.sym(f"lift_{start + len(made)}"), c)
                w[o[0]] = made[c].symbol
        elif op == ca.OP_INPUT:
            w[o[0]] = elems[ins[0]][ins[1]]
        elif op == ca.OP_OUTPUT:
            outs[o[0]][o[1]] = w[ins[0]]
        elif op == ca.OP_CONSTPOW:
            base, expo = w[ins[0]], w[ins[1]]
            w[o[0]] = ca.SX.binary(ca.OP_POW if expo.is_symbolic() else op, base, expo)
        elif op in _BINARY_OPS:
            w[o[0]] = ca.SX.binary(op, w[ins[0]], w[ins[1]])
        else:
            w[o[0]] = ca.SX.unary(op, w[ins[0]])
    new = []
    for j, e in enumerate(exprs):
        sp = e.sparsity()
        vals = [v if v is not None else ca.SX(0) for v in outs[j]]
        new.append(ca.SX(sp, ca.vertcat(*vals)) if vals else ca.SX(sp))
    return new, list(made.values())


from .eliminate import _BINARY as _BINARY_OPS  # noqa: E402


@dataclass
class SoundForm:
    """A claim's condition, neighbourhood and domain over (z, p), p = constants as symbols.

    Attributes
    ----------
    p : casadi.SX
        Constant symbols; ``p_lo``/``p_hi`` their double enclosures.
    constants : list of Constant
        Their exact values (``Constant.interval``).
    condition, neighbourhood : casadi.SX
        Over (z, p), after elimination.
    domain : list of casadi.SX
        Domain conditions over (z, p); ``domain_info`` holds ``(strict, what)`` for each.
    full_condition : casadi.SX
        The condition over (x, w, p) before elimination (for exact confirmation).
    """

    x: ca.SX
    w: ca.SX
    p: ca.SX
    p_lo: np.ndarray
    p_hi: np.ndarray
    constants: list
    V: ca.SX
    f: ca.SX
    full_condition: ca.SX
    full_neighbourhood: ca.SX
    full_domain: list
    domain_info: list
    condition: ca.SX | None = None
    neighbourhood: ca.SX | None = None
    domain: list = field(default_factory=list)
    z: ca.SX | None = None
    lyapunov: ca.SX | None = None
    full_condition_iv: ca.SX | None = None
    kappas: list = field(default_factory=list)
    condition_iv: ca.SX | None = None
    _exact: ExactFunction | None = None

    @classmethod
    def build(cls, system, collector: Collector, V, neighbourhood, rate, offset, strict: bool):
        """Lift the constants of V, f, neighbourhood/rate/offset and the domain; form V'."""
        x, w, p0 = system.x, system.w, collector.symbols
        dom = [d.expr for d in collector.domain]
        info = [(d.strict, d.what) for d in collector.domain]
        exprs = [V, system.f, neighbourhood, rate, offset, *dom]
        new, lifted = lift_constants([x, w, p0], exprs, 0)
        Vs, fs, ns, rs, os_, *doms = new
        consts = list(collector.constants) + lifted
        p = ca.vertcat(p0, *[c.symbol for c in lifted]) if lifted else p0
        kappas: list = []
        if has_kinks(Vs, [x, w, p]):
            # abs/min/max in V: the upper Dini derivative along the flow (issue 14 point 1),
            # exact at points, and an interval form sound on boxes that meet a kink or a tie
            Vdot, Vdot_iv, kappas = dini(Vs, [x, w, p], x, fs)
        else:
            Vdot = Vdot_iv = ca.mtimes(ca.jacobian(Vs, x), fs)
        cond = Vdot if strict else Vdot + rs * Vs - os_
        cond_iv = Vdot_iv if strict else Vdot_iv + rs * Vs - os_
        lo = np.array([c.lo for c in consts], dtype=float)
        hi = np.array([c.hi for c in consts], dtype=float)
        return cls(x, w, p, lo, hi, consts, Vs, fs, cond, ns, doms, info,
                   full_condition_iv=cond_iv, kappas=kappas)

    @property
    def domain_strict(self) -> np.ndarray:
        return np.array([s for s, _ in self.domain_info] or [True], dtype=bool)

    def reduce(self, z: ca.SX, targets: ca.SX | None, values, condition=None):
        """Restrict to the variables z: set the eliminated states ``targets`` to ``values`` (0, or
        a counterexample's values); ``condition`` is the proven reduced condition, if any."""
        cond = self.full_condition if condition is None else condition
        cond_iv = self.full_condition_iv if condition is None else condition
        neigh, dom, V = self.full_neighbourhood, list(self.full_domain), self.V
        if targets is not None and targets.numel():
            vals = ca.DM(values)
            neigh = ca.substitute(neigh, targets, vals)
            dom = [ca.substitute(d, targets, vals) for d in dom]
            if condition is None:
                cond = ca.substitute(cond, targets, vals)
                cond_iv = ca.substitute(cond_iv, targets, vals)
            # V keeps the eliminated states as one symbol ranging over [-1, 1] (see
            # check_function): substituting 0 would let CasADi erase W~ * sign(...) and with it
            # the jump of a coefficient that the continuity flags must see
            V = ca.substitute(V, targets, ca.repmat(ELIMINATED, targets.numel(), 1))
        self.z, self.condition, self.neighbourhood, self.domain = z, cond, neigh, dom
        self.condition_iv = cond_iv
        self.lyapunov = V

    def check_function(self) -> ca.Function:
        """(z, p, t) -> (condition, neighbourhood, domain vector, V) for the interval evaluator.

        t = (the eliminated states in V, the kink symbols of the interval form of the Dini
        derivative), each to be enclosed by [-1, 1]; the condition is that interval form.

        V is there for its continuity flags only: a box is proven only where V is proven
        continuous (a derivative of a V that jumps says nothing about V along trajectories).
        """
        return ca.Function("sound", [self.z, self.p, ca.vertcat(ELIMINATED, *self.kappas)],
                           self._check_outputs())

    def _check_outputs(self) -> list:
        dom = ca.vertcat(*self.domain) if self.domain else ca.SX(1.0)
        return [self.condition_iv, self.neighbourhood, dom, self.lyapunov]

    def domain_point_function(self) -> ca.Function:
        """z -> domain margins in floating point (constants at their nearest doubles)."""
        dom = ca.vertcat(*self.domain) if self.domain else ca.SX(1.0)
        nearest = ca.DM([c.nearest for c in self.constants]) if self.constants else ca.DM(0, 1)
        return ca.Function("domain_point", [self.z], [ca.substitute(dom, self.p, nearest)])

    def gradient_function(self) -> ca.Function:
        return ca.Function("sound_grad", [self.z, self.p],
                           [ca.gradient(self.condition, self.z)])

    def check_gradient_function(self) -> ca.Function:
        """:meth:`check_function`'s outputs and then :meth:`gradient_function`'s, in one
        Function: the two share most of their nodes, and one interval walk of both costs a
        small batch one call's overhead instead of two (each output's enclosure is the same as
        from its own Function: an interval depends only on its node's operands)."""
        return ca.Function("sound_and_grad",
                           [self.z, self.p, ca.vertcat(ELIMINATED, *self.kappas)],
                           [*self._check_outputs(), ca.gradient(self.condition, self.z)])

    @property
    def exact_fn(self) -> ExactFunction:
        """(x, w, p) -> (condition, neighbourhood, *domain) before elimination, exactly."""
        if self._exact is None:
            f = ca.Function("exact", [self.x, self.w, self.p],
                            [self.full_condition, self.full_neighbourhood, *self.full_domain])
            self._exact = ExactFunction(f)
        return self._exact
