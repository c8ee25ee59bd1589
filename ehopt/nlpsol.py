"""What ehopt's IPOPT solves share: the iteration callback that drives their progress lines."""

from __future__ import annotations

import casadi as ca

__all__ = ["IterationCallback"]


class IterationCallback(ca.Callback):
    """IPOPT's ``iteration_callback``: calls ``fn(k, f)`` after iteration ``k`` (from 1) with
    the objective ``f`` (a counter and a clock on the caller's side: free next to an iteration).

    Keep a reference to it for as long as the solver lives (CasADi holds it by pointer).
    """

    def __init__(self, fn, nx: int, ng: int, name: str):
        ca.Callback.__init__(self)
        self.fn, self.nx, self.ng, self.k = fn, nx, ng, 0
        self.construct(name, {})

    def get_n_in(self):
        return ca.nlpsol_n_out()

    def get_n_out(self):
        return 1

    def get_name_in(self, i):
        return ca.nlpsol_out(i)

    def get_sparsity_in(self, i):
        n = ca.nlpsol_out(i)
        if n == "f":
            return ca.Sparsity.dense(1)
        if n in ("x", "lam_x"):
            return ca.Sparsity.dense(self.nx)
        if n in ("g", "lam_g"):
            return ca.Sparsity.dense(self.ng)
        return ca.Sparsity(0, 0)

    def eval(self, arg):
        self.k += 1
        self.fn(self.k, float(arg[ca.nlpsol_out().index("f")]))
        return [0]
