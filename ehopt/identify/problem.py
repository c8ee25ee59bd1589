"""The least-squares problem: multiple shooting over each log's segments, solved by IPOPT.

Decision variables ``w = [theta, S_1, S_2, ...]``: the log factors of the fitted fields
(:mod:`ehopt.identify.model`) and, for each log, the model state at the start of every
shooting segment of ``K`` rows (divided by :data:`~ehopt.identify.model.STATE_SCALE`). The
objective is ``0.5 |r|^2`` with the weighted output errors ``r = (measured - model) / sigma`` of
every channel and row; the constraints are the continuity of the state from each segment's end
to the next segment's start, so the solution is one trajectory per log and each log's first node
is its fitted initial state.

**Exact derivatives, compact code.** One row of the model (:func:`~ehopt.identify.model.row_step`)
is differentiated by CasADi's AD once, in SX: ``row_acc`` advances the state, its sensitivity
``Sx = dx/d[S_i, theta]`` (``Sx' = A Sx + [0 B]``, the exact derivative of the discrete RK4
model), and accumulates the segment's Gauss-Newton blocks ``J'J``, ``J'r`` from the row's
residual. These two small row functions are compiled once per model structure (cached by
:func:`ehopt.jit.compile_functions`, whatever the log's length); segments are a ``fold`` of
them and the logs a ``map`` of segments, so no Python loop runs per row. The global gradient
``J'r``, the constraint Jacobian and the Gauss-Newton Hessian ``J'J`` (constrained Gauss-Newton:
the constraints' curvature left out, the standard method for multiple-shooting least squares)
are assembled from the blocks and given to IPOPT through CasADi callbacks. The same blocks give
the Fisher information of :mod:`ehopt.identify.covariance`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ..jit import compile_functions
from ..nlpsol import IterationCallback
from .logs import Log
from .model import CHANNELS, ModelSpec, row_step

__all__ = ["Problem", "Solution", "segment_rows", "CONTINUITY"]

THREADS = 2
"""Threads that evaluate a log's segments (CasADi ``map`` with ``thread`` parallelisation)."""

CONTINUITY = ("no-position", "all", "none")
"""Which states are continuous from segment to segment: all but the position (default: the
position restarts at each node, see docs/identify.md), all, or none (independent segments)."""


def segment_rows(n_rows: int, target: int = 50) -> tuple[int, int]:
    """Segments and rows per segment for a log of ``n_rows`` rows (about ``target`` each)."""
    steps = n_rows - 1
    n_seg = max(1, math.ceil(steps / target))
    return n_seg, math.ceil(steps / n_seg)


def row_functions(spec: ModelSpec) -> list[ca.Function]:
    """``row_val`` (state, residual) and ``row_acc`` (state, sensitivity, J'J, J'r) of one row."""
    nx, nth = spec.nx, len(spec.fit)
    nz, nc = nx + nth, len(CHANNELS)
    row = row_step(spec)
    x, th = ca.SX.sym("x", nx), ca.SX.sym("theta", nth)
    base, u = ca.SX.sym("base", spec.n_base), ca.SX.sym("u", spec.parts)
    f0, f1, h = ca.SX.sym("f0"), ca.SX.sym("f1"), ca.SX.sym("h")
    ym, wt = ca.SX.sym("ym", nc), ca.SX.sym("wt", nc)
    data = [th, base, u, f0, f1, h, ym, wt]
    names = ["theta", "base", "u", "f0", "f1", "h", "ym", "wt"]
    xn = row(x, th, base, u, f0, f1, h)
    e = wt * (ym - x[:nc])  # the residual of the state before the step: the row's measurement
    val = ca.Function("id_row_val", [x, *data], [xn, e], ["x", *names], ["x_next", "e"])
    Sx = ca.SX.sym("Sx", nx, nz)
    M, b = ca.SX.sym("M", nz, nz), ca.SX.sym("b", nz)
    A, B = ca.jacobian(xn, x), ca.jacobian(xn, th)
    Jr = -ca.mtimes(ca.diag(wt), Sx[:nc, :])
    z = ca.vertcat(x, ca.vec(Sx), ca.vec(M), b)
    zn = ca.vertcat(xn, ca.vec(ca.mtimes(A, Sx) + ca.horzcat(ca.SX(nx, nx), B)),
                    ca.vec(M + ca.mtimes(Jr.T, Jr)), b + ca.mtimes(Jr.T, e))
    acc = ca.Function("id_row_acc", [z, *data], [zn], ["z", *names], ["z_next"])
    return [val, acc]


@dataclass
class _LogLayout:
    log: Log
    n_seg: int
    k: int
    w_offset: int
    val: ca.Function = None
    acc: ca.Function = None
    inputs: list = None

    @property
    def steps(self) -> int:
        return self.n_seg * self.k

    @property
    def rows(self) -> int:  # measurement rows, padding included
        return self.steps + 1


@dataclass
class Solution:
    """What IPOPT returned."""

    w: np.ndarray
    theta: np.ndarray
    states: list
    """Per log: the node states (nx, segments), unscaled."""
    status: str
    success: bool
    iterations: int
    objective: float
    solve_s: float
    stats: dict = field(default_factory=dict)


class Problem:
    """The least-squares problem of some logs for one model structure.

    Parameters
    ----------
    spec : ModelSpec
        Fitted fields, valve order, command parts per row and RK4 steps per part.
    logs : list of Log
        The logs (each with ``spec.parts`` commands per row).
    segment : int
        Rows per shooting segment (about).
    backend : str
        ``auto`` (compiled C, cached) or ``vm``.
    """

    def __init__(self, spec: ModelSpec, logs: list[Log], *, segment: int = 50,
                 backend: str = "auto", continuity: str = "no-position"):
        t0 = time.perf_counter()
        if continuity not in CONTINUITY:
            raise ValueError(f"continuity must be one of {CONTINUITY}, not {continuity!r}")
        self.continuity = continuity
        self.spec, self.logs = spec, list(logs)
        self.nth, self.nx = len(spec.fit), spec.nx
        self.nz = self.nx + self.nth
        compiled = compile_functions(row_functions(spec), name="identify", backend=backend)
        self.compile_s, self.backend_detail = compiled.compile_s, compiled.describe()
        val, acc = compiled.functions["id_row_val"], compiled.functions["id_row_acc"]
        self.layouts = []
        off = self.nth
        for log in self.logs:
            n_seg, k = segment_rows(log.n, segment)
            lay = _LogLayout(log, n_seg, k, off)
            # segments are independent: two threads (the machine's cores) share them
            lay.val = val.mapaccum("id_seg_val", k, 1).map(n_seg, "thread", THREADS)
            lay.acc = acc.fold(k).map(n_seg, "thread", THREADS)
            self.layouts.append(lay)
            off += self.nx * n_seg
        self.n_w = off
        self.joined = {"all": np.arange(self.nx), "no-position": np.arange(1, self.nx),
                       "none": np.zeros(0, dtype=int)}[continuity]
        nj = len(self.joined)
        self.n_g = sum(nj * (lay.n_seg - 1) for lay in self.layouts)
        self._base = None
        self._cache_val: tuple | None = None
        self._cache_acc: tuple | None = None
        self._patterns()
        self.build_s = time.perf_counter() - t0

    # -- data ----------------------------------------------------------------------------------
    def set_data(self, base: np.ndarray, sigma: dict[str, float]) -> None:
        """Start values of every field and the noise levels that weigh each channel."""
        self._base = np.asarray(base, dtype=float)
        self.sigma = dict(sigma)
        nc = len(CHANNELS)
        for lay in self.layouts:
            log, steps, rows, n = lay.log, lay.steps, lay.rows, lay.log.n
            U = np.repeat(log.u[-1][:, None], steps, axis=1)
            U[:, :n - 1] = log.u.T
            F = np.full(rows, log.force[-1])
            F[:n] = log.force
            H = np.full(steps, log.step)
            H[:n - 1] = np.diff(log.t)
            Y, W = np.zeros((nc, rows)), np.zeros((nc, rows))
            for c, name in enumerate(CHANNELS):
                if name in log.channels and sigma.get(name):
                    Y[c, :n] = log.channels[name]
                    W[c, :n] = 1.0 / sigma[name]
            lay.inputs = [U, F[None, :steps], F[None, 1:], H[None, :], Y, W]
        self._cache_val = self._cache_acc = None

    # -- evaluation ----------------------------------------------------------------------------
    def _theta_states(self, w):
        scale = self.spec.scale()[:, None]
        theta = np.asarray(w[:self.nth], dtype=float)
        states = [w[lay.w_offset:lay.w_offset + self.nx * lay.n_seg].reshape(
            (self.nx, lay.n_seg), order="F") * scale for lay in self.layouts]
        return theta, states

    def values(self, w: np.ndarray):
        """Per log: the states at every row (nx, rows) and the weighted residuals (nc, rows)."""
        w = np.asarray(w, dtype=float).ravel()
        if self._cache_val is not None and np.array_equal(self._cache_val[0], w):
            return self._cache_val[1]
        theta, states = self._theta_states(w)
        out = []
        for lay, S in zip(self.layouts, states):
            U, F0, F1, H, Y, W = lay.inputs
            X, E = lay.val(S, theta, self._base, U, F0, F1, H, Y[:, :-1], W[:, :-1])
            X, E = np.asarray(X), np.asarray(E)
            # the rows' states: each segment's node, then its steps; the last row ends the log
            nodes = X.reshape((self.nx, lay.k, lay.n_seg), order="F")
            traj = np.concatenate([S[:, None, :], nodes[:, :-1, :]], axis=1).reshape(
                (self.nx, lay.steps), order="F")
            traj = np.hstack([traj, X[:, -1:]])
            e_last = W[:, -1] * (Y[:, -1] - X[:len(CHANNELS), -1])
            E = np.hstack([E, e_last[:, None]])
            out.append((traj, E, nodes[:, -1, :]))
        self._cache_val = (w.copy(), out)
        return out

    def _blocks(self, w: np.ndarray):
        """Per log: the segments' end states, end sensitivities, J'J and J'r blocks."""
        w = np.asarray(w, dtype=float).ravel()
        if self._cache_acc is not None and np.array_equal(self._cache_acc[0], w):
            return self._cache_acc[1]
        theta, states = self._theta_states(w)
        nx, nz, nc = self.nx, self.nz, len(CHANNELS)
        scale = self.spec.scale()
        out = []
        for lay, S in zip(self.layouts, states):
            U, F0, F1, H, Y, W = lay.inputs
            Z0 = np.zeros((nx + nx * nz + nz * nz + nz, lay.n_seg))
            Z0[:nx] = S
            S0 = np.zeros((nx, nz))
            S0[:, :nx] = np.diag(scale)  # d x / d (scaled node state)
            Z0[nx:nx + nx * nz] = S0.ravel(order="F")[:, None]
            Z = np.asarray(lay.acc(Z0, theta, self._base, U, F0, F1, H, Y[:, :-1], W[:, :-1]))
            xe = Z[:nx]
            Se = Z[nx:nx + nx * nz].reshape((nx, nz, lay.n_seg), order="F")
            M = Z[nx + nx * nz:nx + nx * nz + nz * nz].reshape((nz, nz, lay.n_seg), order="F")
            b = Z[nx + nx * nz + nz * nz:]
            # the log's last row is measured on the last segment's end state
            wl = W[:, -1]
            Jl = -wl[:, None] * Se[:nc, :, -1]
            el = wl * (Y[:, -1] - xe[:nc, -1])
            M[:, :, -1] += Jl.T @ Jl
            b[:, -1] += Jl.T @ el
            out.append((xe, Se, M, b))
        self._cache_acc = (w.copy(), out)
        return out

    def objective(self, w) -> float:
        return 0.5 * sum(float(np.sum(E**2)) for _, E, _ in self.values(w))

    def constraints(self, w) -> np.ndarray:
        _, states = self._theta_states(np.asarray(w, dtype=float).ravel())
        j = self.joined
        scale = self.spec.scale()[j, None]
        parts = []
        for (_, _, ends), S in zip(self.values(w), states):
            parts.append(((ends[j, :-1] - S[j, 1:]) / scale).ravel(order="F"))
        return np.concatenate(parts) if parts else np.zeros(0)

    def gradient(self, w) -> np.ndarray:
        grad = np.zeros(self.n_w)
        for lay, (_, _, _, b) in zip(self.layouts, self._blocks(w)):
            grad[:self.nth] += b[self.nx:].sum(axis=1)
            grad[lay.w_offset:lay.w_offset + self.nx * lay.n_seg] += b[:self.nx].ravel(order="F")
        return grad

    def _seg_index(self, lay, i):
        return np.concatenate([lay.w_offset + i * self.nx + np.arange(self.nx),
                               np.arange(self.nth)])

    def _patterns(self) -> None:
        """Fixed sparsity of the Gauss-Newton Hessian (upper triangle) and of the constraints'
        Jacobian, with the position of every block entry among the nonzeros."""
        rows, cols = [], []
        for lay in self.layouts:
            for i in range(lay.n_seg):
                idx = self._seg_index(lay, i)
                rr, cc = np.meshgrid(idx, idx, indexing="ij")
                rows.append(rr.ravel(order="F"))
                cols.append(cc.ravel(order="F"))
        r, c = np.concatenate(rows), np.concatenate(cols)
        self._h_keep = r <= c
        self._h = _Pattern(r[self._h_keep], c[self._h_keep], (self.n_w, self.n_w))
        grow, gcol = [], []
        k = 0
        nj = len(self.joined)
        for lay in self.layouts if nj else ():
            for i in range(lay.n_seg - 1):
                rr, cc = np.meshgrid(k + np.arange(nj), self._seg_index(lay, i), indexing="ij")
                grow += [rr.ravel(order="F"), k + np.arange(nj)]
                gcol += [cc.ravel(order="F"), lay.w_offset + (i + 1) * self.nx + self.joined]
                k += nj
        empty = np.zeros(0, dtype=int)
        self._g = _Pattern(np.concatenate(grow) if grow else empty,
                           np.concatenate(gcol) if gcol else empty, (self.n_g, self.n_w))
        self.hess_sparsity, self.jac_sparsity = self._h.casadi, self._g.casadi

    def hessian(self, w, lam_f: float = 1.0):
        """Upper triangle of ``lam_f J'J`` (scipy CSC, the fixed pattern)."""
        vals = []
        for (_, _, M, _) in self._blocks(w):
            vals.append(M.reshape((self.nz * self.nz, -1), order="F").T.ravel())
        return self._h.matrix(np.concatenate(vals)[self._h_keep] * lam_f)

    def gauss_newton(self, w):
        """The full (symmetric) ``J'J`` (scipy CSC)."""
        H = self.hessian(w)
        return (H + H.T - _diag(H)).tocsc()

    def jacobian_g(self, w):
        """Jacobian of the continuity constraints (scipy CSC, the fixed pattern)."""
        j = self.joined
        scale = self.spec.scale()[j]
        vals = []
        for lay, (_, Se, _, _) in zip(self.layouts, self._blocks(w)):
            for i in range(lay.n_seg - 1 if len(j) else 0):
                vals.append((Se[j, :, i] / scale[:, None]).ravel(order="F"))
                vals.append(-np.ones(len(j)))
        return self._g.matrix(np.concatenate(vals) if vals else np.zeros(0))

    # -- solving -------------------------------------------------------------------------------
    def pack(self, theta: np.ndarray, states: list[np.ndarray]) -> np.ndarray:
        scale = self.spec.scale()[:, None]
        return np.concatenate([np.asarray(theta, float)]
                              + [(S / scale).ravel(order="F") for S in states])

    def unpack(self, w: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
        return self._theta_states(np.asarray(w, dtype=float).ravel())

    def initial_states(self) -> list[np.ndarray]:
        """Node states guessed from the measurements (velocity by differences of y)."""
        out = []
        for lay in self.layouts:
            log = lay.log
            idx = np.minimum(np.arange(lay.n_seg) * lay.k, log.n - 1)
            y = log.channels["y"]
            v = log.channels["v"] if "v" in log.channels else np.gradient(_smooth(y, 9), log.t)
            S = np.zeros((self.nx, lay.n_seg))
            S[0], S[1] = y[idx], v[idx]
            for c, name in ((2, "p1"), (3, "p2")):
                S[c] = _smooth(log.channels[name], 9)[idx] if name in log.channels else np.nan
            if self.nx > 4:
                S[4] = log.u[np.minimum(idx, log.n - 2), 0]
            out.append(S)
        return out

    def solve(self, w0: np.ndarray, bounds: tuple[np.ndarray, np.ndarray], *,
              max_iter: int = 100, tol: float = 1e-8, obj_change: float = 1e-8,
              verbose: bool = False, progress=None) -> Solution:
        """Run IPOPT from ``w0``; ``bounds`` are the log-parameter bounds (fixed: lo == hi).
        ``progress(objective)`` is called after every IPOPT iteration (status lines)."""
        lo = np.full(self.n_w, -np.inf)
        hi = np.full(self.n_w, np.inf)
        lo[:self.nth], hi[:self.nth] = bounds
        cbs = _callbacks(self)
        opts = {
            "grad_f": cbs["grad_f"], "jac_g": cbs["jac_g"], "hess_lag": cbs["hess_lag"],
            "print_time": False, "calc_lam_p": False, "calc_lam_x": False,
            # a trial step can leave the model's domain (NaN): IPOPT backtracks, no need to warn
            "show_eval_warnings": False,
            "ipopt": {"print_level": 5 if verbose else 0, "sb": "yes", "max_iter": max_iter,
                      # Gauss-Newton's linear tail: stop once the objective (chi^2 / 2) stops
                      # moving (relative 1e-8: on a 20 s log 3e-4, where a change of 1 is one
                      # standard deviation)
                      "tol": tol, "acceptable_tol": 1e10, "acceptable_iter": 2,
                      "acceptable_obj_change_tol": obj_change,
                      "acceptable_constr_viol_tol": 1e-8,
                      "mu_strategy": "adaptive", "fixed_variable_treatment": "make_constraint",
                      "nlp_scaling_method": "none"},
        }
        if progress is not None:
            opts["iteration_callback"] = IterationCallback(lambda k, f: progress(f), self.n_w,
                                                          self.n_g, "id_iteration")
        solver = ca.nlpsol("identify", "ipopt", cbs["nlp"], opts)
        t0 = time.perf_counter()
        sol = solver(x0=w0, lbx=lo, ubx=hi, lbg=0.0, ubg=0.0)
        solve_s = time.perf_counter() - t0
        stats = solver.stats()
        w = np.asarray(sol["x"]).ravel()
        theta, states = self.unpack(w)
        return Solution(w, theta, states, str(stats.get("return_status")),
                        bool(stats.get("success")), int(stats.get("iter_count", 0)),
                        float(sol["f"]), solve_s,
                        {"return_status": str(stats.get("return_status")),
                         "iter_count": int(stats.get("iter_count", 0)),
                         "success": bool(stats.get("success"))})


class _Pattern:
    """A fixed CSC pattern and where each (row, col) entry of a list lands among its nonzeros."""

    def __init__(self, rows, cols, shape):
        n_rows = shape[0]
        key = cols.astype(np.int64) * n_rows + rows
        uniq = np.unique(key)
        self.pos = np.searchsorted(uniq, key)
        self.indices = (uniq % n_rows).astype(np.int64)
        col = uniq // n_rows
        self.indptr = np.searchsorted(col, np.arange(shape[1] + 1)).astype(np.int64)
        self.shape = shape
        self.casadi = ca.Sparsity(shape[0], shape[1], self.indptr.tolist(), self.indices.tolist())

    def matrix(self, values):
        import scipy.sparse as sp

        data = np.bincount(self.pos, weights=values, minlength=len(self.indices))
        return sp.csc_matrix((data, self.indices, self.indptr), shape=self.shape)


def _diag(H):
    import scipy.sparse as sp

    return sp.diags(H.diagonal())


class _Callback(ca.Callback):
    """A CasADi Function evaluated by Python (IPOPT's view of the problem)."""

    def __init__(self, name, ins, outs, fn, reverse=None):
        ca.Callback.__init__(self)
        self._ins, self._outs, self._fn, self._reverse = ins, outs, fn, reverse
        self.construct(name, {"enable_fd": False})

    def get_n_in(self):
        return len(self._ins)

    def get_n_out(self):
        return len(self._outs)

    def get_name_in(self, i):
        return self._ins[i][0]

    def get_name_out(self, i):
        return self._outs[i][0]

    def get_sparsity_in(self, i):
        return self._ins[i][1]

    def get_sparsity_out(self, i):
        return self._outs[i][1]

    def eval(self, arg):
        return self._fn(*[a.full() for a in arg])  # DM.full(): no element-wise conversion

    # IPOPT's interface builds the Lagrangian's gradient from a reverse derivative of the nlp
    def has_reverse(self, nadj):
        return self._reverse is not None and nadj == 1

    def get_reverse(self, nadj, name, inames, onames, opts):
        ins = [(n, self._ins[i][1]) for i, n in enumerate(inames[:len(self._ins)])]
        ins += [(n, self._outs[i][1]) for i, n in enumerate(inames[len(self._ins):
                                                              len(self._ins) + len(self._outs)])]
        ins += [(n, self._outs[i][1]) for i, n in enumerate(inames[len(self._ins)
                                                                   + len(self._outs):])]
        outs = [(n, self._ins[i][1]) for i, n in enumerate(onames)]
        cb = _Callback(name, ins, outs, self._reverse)
        self._keep = cb
        return cb


def _dm(m, sparsity):
    return ca.DM(sparsity, m.data)


def _callbacks(pb: Problem) -> dict:
    nw, ng = pb.n_w, pb.n_g
    dense = ca.Sparsity.dense
    x_in, p_in = ("x", dense(nw, 1)), ("p", dense(0, 1))

    def nlp(x, p):
        return [pb.objective(x.ravel()), pb.constraints(x.ravel())]

    def grad(x, p):
        return [pb.objective(x.ravel()), pb.gradient(x.ravel())]

    def jac(x, p):
        return [pb.constraints(x.ravel()), _dm(pb.jacobian_g(x.ravel()), pb.jac_sparsity)]

    def hess(x, p, lam_f, lam_g):
        return [_dm(pb.hessian(x.ravel(), float(np.ravel(lam_f)[0])), pb.hess_sparsity)]

    def nlp_adjoint(x, p, f, g, adj_f, adj_g):
        x = x.ravel()
        out = float(np.ravel(adj_f)[0]) * pb.gradient(x)
        if ng:
            out = out + pb.jacobian_g(x).T @ adj_g.ravel()
        return [out, np.zeros(0)]

    cbs = {
        "nlp": _Callback("id_nlp", [x_in, p_in], [("f", dense(1, 1)), ("g", dense(ng, 1))], nlp,
                         nlp_adjoint),
        "grad_f": _Callback("id_grad_f", [x_in, p_in],
                            [("f", dense(1, 1)), ("grad_f_x", dense(nw, 1))], grad),
        "jac_g": _Callback("id_jac_g", [x_in, p_in],
                           [("g", dense(ng, 1)), ("jac_g_x", pb.jac_sparsity)], jac),
        "hess_lag": _Callback("id_hess_lag",
                              [x_in, p_in, ("lam_f", dense(1, 1)), ("lam_g", dense(ng, 1))],
                              [("triu_hess_gamma_x_x", pb.hess_sparsity)], hess),
    }
    pb._callbacks = cbs  # keep them alive as long as the problem
    return cbs


def _smooth(x: np.ndarray, width: int = 5) -> np.ndarray:
    """Moving average (edges padded): for initial guesses only."""
    if len(x) < width:
        return x.copy()
    pad = width // 2
    xp = np.concatenate([np.full(pad, x[0]), x, np.full(pad, x[-1])])
    return np.convolve(xp, np.ones(width) / width, mode="valid")
