"""The closed loop as CasADi Functions over a chunk of output samples (the symbolic engine).

:func:`ideal_chunk_function` nests two ``mapaccum``s (``n_sub`` integration steps per output
sample, ``chunk`` samples per call) and evaluates the outputs with ``map``. It is the
differentiable form of a run: ``ehopt tune``'s NLP builds its rollout from it (and from
:meth:`ehopt.sim.sampled.SampledChunks.chunk_function` on a rig), and a
:class:`~ehopt.sim.single.Simulator` runs it, compiled by :mod:`ehopt.jit` or on CasADi's virtual
machine, when the C kernel is not used. The C kernel (:mod:`ehopt.sim.kernel`) computes the same
numbers: the time signals are evaluated once per distinct stage time, a step's signals at
``t + h`` are the next step's at its start, and every chunk starts afresh at ``T[0]``.

:func:`cvodes_chunk` is the adaptive alternative (SUNDIALS CVODES on the loop's ODE).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

__all__ = ["ideal_chunk_function", "cvodes_chunk"]


def ideal_chunk_function(loop, method, n_sub: int, chunk: int) -> ca.Function:
    """``chunk(x0, T, h, p) -> X, Y``: ``chunk`` output samples of the continuous loop.

    Parameters
    ----------
    loop : ClosedLoop
        The closed loop (its ``rhs_split``, ``signals`` and ``outputs``).
    method : FixedStep
        Integration method (:func:`ehopt.integrators.get_method`).
    n_sub : int
        Integration steps per output sample.
    chunk : int
        Output samples per call.

    Returns
    -------
    casadi.Function
        Inputs: the state at ``T[0]``, the start times ``T`` (1 x chunk) of the samples [s], the
        step ``h`` [s] and the parameter vector ``p`` (:meth:`ClosedLoop.pack`). Outputs: the
        states ``X`` (nx x chunk) and outputs ``Y`` at ``T + n_sub h``.
    """
    F, S = loop.symbols["rhs_split"], loop.symbols["signals"]
    nx, ns, npar = loop.n_states, S.size1_out(0), loop.rhs.size1_in(2)
    x, s0 = ca.MX.sym("x", nx), ca.MX.sym("s", ns)
    t, h, p = ca.MX.sym("t"), ca.MX.sym("h"), ca.MX.sym("p", npar)
    stages = {0.0: s0}

    def f(xs, c):
        if c not in stages:  # the time signals once per distinct stage time
            stages[c] = S(t + c * h, p)
        return F(xs, stages[c], p)

    x_next = method.step(f, x, h)
    s1 = stages.get(1.0)
    s1 = S(t + h, p) if s1 is None else s1
    step = ca.Function("step", [x, s0, t, h, p], [x_next, s1])
    if n_sub > 1:
        X, Sg = step.mapaccum("substeps", n_sub, 2)(x, s0, t + h * ca.DM(np.arange(n_sub)).T,
                                                  h, p)
        x_end, s_end = X[:, -1], Sg[:, -1]
    else:
        x_end, s_end = step(x, s0, t, h, p)
    macro = ca.Function("macro", [x, s0, t, h, p], [x_end, s_end])
    x0, T = ca.MX.sym("x0", nx), ca.MX.sym("T", 1, chunk)
    X, _ = macro.mapaccum("samples", chunk, 2)(x0, S(T[0], p), T, h, p)
    Y = loop.outputs.map(chunk)(X, T + h * n_sub, p)
    return ca.Function("chunk", [x0, T, h, p], [X, Y], ["x0", "T", "h", "p"], ["X", "Y"])


def cvodes_chunk(loop, output_dt: float, chunk: int, max_step: float, rtol: float,
                 atol: float) -> ca.Function:
    """CVODES over ``chunk`` output samples from a start time given in the parameters.

    Called as ``integrator(x0=x, p=[p, t0])``; ``xf`` holds the states at ``t0 + k output_dt``,
    ``k = 1..chunk``.
    """
    sym = loop.symbols
    s, t0 = ca.SX.sym("s"), ca.SX.sym("t0")
    ode = ca.substitute(sym["xdot"], sym["t"], t0 + s)
    dae = {"x": sym["x"], "t": s, "p": ca.vertcat(sym["p"], t0), "ode": ode}
    grid = output_dt * np.arange(1, chunk + 1)
    opts = {"abstol": atol, "reltol": rtol, "max_step_size": max_step, "max_num_steps": 10**7}
    return ca.integrator("cvodes_chunk", "cvodes", dae, 0.0, grid, opts)
