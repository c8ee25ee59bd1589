"""Fast, unsound levels: Sobol sampling and worst-case search with IPOPT.

Both can only *refute* a claim (by a point that violates it in floating point); finding nothing
is not a proof, and the checker reports such a claim as undecided.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .sobol import sobol

__all__ = ["SearchOutcome", "sample", "worst_case_search"]


@dataclass
class SearchOutcome:
    """Result of a sampling or search level.

    Attributes
    ----------
    counterexample : ndarray or None
        The most violating point found.
    worst : float
        Largest condition value found outside the neighbourhood.
    evaluations : int
        Points evaluated (sampling) or IPOPT starts (search).
    wall_s : float
        Seconds spent.
    best_points : ndarray
        The points with the largest condition values (seeds for the search).
    """

    counterexample: np.ndarray | None
    worst: float
    evaluations: int
    wall_s: float
    best_points: np.ndarray


def _evaluate(problem, Z: np.ndarray, chunk: int = 8192):
    conds, neighs = [], []
    fn = problem.check.map(chunk, "serial")
    from .budget import check

    for k in range(0, Z.shape[1], chunk):
        check("sampling")
        block = Z[:, k : k + chunk]
        m = block.shape[1]
        f = fn
        if m < chunk:  # a short last chunk (2^14 points and the corners): padded to 2^j only
            size = 1 << max(0, (m - 1).bit_length())
            f = fn if size >= chunk else problem.check.map(size, "serial")
            block = np.hstack([block, np.repeat(block[:, :1], (chunk if f is fn else size) - m,
                                                axis=1)])
        c, nb = f(block)
        conds.append(np.asarray(c).ravel()[:m])
        neighs.append(np.asarray(nb).ravel()[:m])
    return np.concatenate(conds), np.concatenate(neighs)


def sample(problem, n_points: int = 2**16, seed: int = 0) -> SearchOutcome:
    """Evaluate the claim at scrambled Sobol points of the box and at its corners."""
    start = time.perf_counter()
    lo, hi = problem.lo, problem.hi
    d = len(lo)
    m = max(1, int(np.ceil(np.log2(max(n_points, 2)))))
    pts = sobol(d, 2**m, seed) if d else np.zeros((1, 0))
    # lo (1 - u) + hi u does not overflow for boxes wider than the largest double; clipped, since
    # a point one rounding outside the box is no counterexample
    Z = np.clip(lo[:, None] * (1 - pts.T) + hi[:, None] * pts.T, lo[:, None], hi[:, None])
    if d <= 12:  # corners, where many false claims fail first
        corners = np.array(np.meshgrid(*[[a, b] for a, b in zip(lo, hi)], indexing="ij"))
        Z = np.hstack([Z, corners.reshape(d, -1)])
    cond, neigh = _evaluate(problem, Z)
    outside = neigh > problem.level
    score = np.where(outside & np.isfinite(cond), cond, -np.inf)
    order = np.argsort(score)[::-1][:16]
    bad = problem.violates(cond, neigh, Z)
    cex = Z[:, int(np.argmax(np.where(bad, cond, -np.inf)))].copy() if bad.any() else None
    worst = float(score.max()) if np.isfinite(score).any() else float("-inf")
    return SearchOutcome(cex, worst, Z.shape[1], time.perf_counter() - start, Z[:, order])


def worst_case_search(
    problem, starts: np.ndarray | None = None, n_starts: int = 16, seed: int = 1
) -> SearchOutcome:
    """Maximise the condition over the box (outside the neighbourhood) with IPOPT, multistart."""
    start = time.perf_counter()
    lo, hi = problem.lo, problem.hi
    d = len(lo)
    rng = np.random.default_rng(seed)
    seeds = [] if starts is None else [starts[:, k] for k in range(starts.shape[1])]
    while len(seeds) < n_starts:
        u = rng.random(d)
        seeds.append(np.clip(lo * (1 - u) + hi * u, lo, hi))
    z = problem.z
    cond, neigh = problem.condition, problem.neighbourhood
    width = np.where(hi > lo, hi - lo, 1.0)
    # scaled variables in [0, 1] keep IPOPT well conditioned across units (m, N, N/s)
    y = ca.SX.sym("y", d)
    zy = ca.DM(lo) + ca.DM(width) * y
    fy = ca.substitute(cond, z, zy)
    ny = ca.substitute(neigh, z, zy)
    c0 = float(np.max(np.abs(_evaluate(problem, np.array(seeds).T)[0]))) or 1.0
    nlp = {"x": y, "f": -fy / c0}
    lbg = ubg = None
    if problem.strict and ca.jacobian(ny, y).nnz() > 0:
        nlp["g"] = ny
        lbg, ubg = problem.level, ca.inf
    if problem.region is not None:  # stay in {V <= region}
        vy = ca.substitute(problem.region_fn(z), z, zy)
        nlp["g"] = ca.vertcat(nlp["g"], vy) if "g" in nlp else vy
        lbg = [problem.level, -ca.inf] if lbg is not None else -ca.inf
        ubg = [ca.inf, problem.region] if ubg is not None else problem.region
    opts = {
        "ipopt.print_level": 0,
        "print_time": False,
        "ipopt.max_iter": 200,
        "ipopt.tol": 1e-10,
        "ipopt.sb": "yes",
    }
    solver = ca.nlpsol("worst_case", "ipopt", nlp, opts)
    fixed = hi == lo
    best_z, best_c = None, -np.inf
    found = []
    for s in seeds:
        y0 = np.where(fixed, 0.0, (s - lo) / width)
        args = {
            "x0": np.clip(y0, 0, 1),
            "lbx": np.where(fixed, 0.0, 0.0),
            "ubx": np.where(fixed, 0.0, 1.0),
        }
        if lbg is not None:
            args.update(lbg=lbg, ubg=ubg)
        try:
            sol = solver(**args)
        except RuntimeError:
            continue
        zz = lo + width * np.clip(np.asarray(sol["x"]).ravel(), 0, 1)
        # lo + (hi - lo) can round above hi: a point outside the box is no counterexample
        zz = np.clip(np.where(fixed, lo, zz), lo, hi)
        found.append(zz)
    if found:
        Z = np.array(found).T
        c, nb = _evaluate(problem, Z)
        outside = nb > problem.level
        score = np.where(outside, c, -np.inf)
        k = int(np.argmax(score))
        best_c, best_z = float(score[k]), Z[:, k]
        bad = problem.violates(c, nb, Z)
        cex = Z[:, int(np.argmax(np.where(bad, c, -np.inf)))].copy() if bad.any() else None
    else:
        cex = None
    return SearchOutcome(
        cex,
        best_c,
        len(seeds),
        time.perf_counter() - start,
        best_z[:, None] if best_z is not None else np.zeros((d, 0)),
    )
