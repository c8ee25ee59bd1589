"""Compile and load the batched step kernel (see :mod:`ehopt.sim.cemit`), the C engine.

The kernel advances ``N`` closed loops (one parameter vector each, structure of arrays) through
``n_samples`` output samples of ``n_sub`` fixed steps, and records selected outputs after each
sample. It is built from the closed loop's split right-hand side and time signals, the same
Functions the CasADi chunk of :mod:`ehopt.sim.chunks` is built from, so a batched run and a
single run integrate the same equations with the same steps. A single run
(:class:`ehopt.sim.single.Simulator`) is a batch of one: the same source with one lane, built as a
plain scalar loop (``lanes=False``).
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from ..errors import CompileError
from ..jit import build_library
from .cemit import MATH_SIMD, lane_body

__all__ = ["Kernel", "build_kernel", "aligned_empty", "step_functions", "time_function",
           "KERNEL_FLAGS",
           "LANE_MULTIPLE"]

KERNEL_FLAGS = ("-O3", "-march=native", "-fopenmp-simd", "-fno-math-errno",
                "-fno-trapping-math", "-mprefer-vector-width=512", "-fPIC", "-shared")
"""No -ffast-math: it would let the compiler assume finite numbers and reorder sums. 512-bit
vectors where the CPU has AVX-512 (8 samples per instruction; about 15 % less CPU time than 256-bit
on this machine for rbfsmeso-corrected, measured by CPU time). ``-fno-trapping-math``: nothing
reads the floating-point exception flags, and with trapping math GCC will not evaluate both sides
of the law's selects (``c ? a : 0``) without masked vectors, so on AVX2 CPUs (no AVX-512) the
sample loop stayed scalar (seen 2026-12-21, AMD EPYC: 1.03x the CPU of one run per sample); the
values are IEEE either way (no reassociation, no finite-math assumption)."""

SINGLE_FLAGS = ("-O3", "-march=native", "-ffp-contract=off", "-fno-math-errno", "-fPIC",
                "-shared")
"""The one-lane kernel of a single run: no vector loop, and no fused multiply-adds, so that it
computes what CasADi's own compiled code of the same expressions computes, to the last bit (the
statements are CasADi's, in CasADi's order; libm's scalar functions)."""

LANE_MULTIPLE = 8
"""Batches are padded to a multiple of 8 samples (the widest vector, AVX-512), so every sample
goes through the vector loop and gets the same numbers whatever its position in the batch."""

_PTR = ctypes.POINTER(ctypes.c_double)


def aligned_empty(shape) -> np.ndarray:
    """A C-contiguous float array starting on a 64-byte boundary (the kernel's vector loads)."""
    n = int(np.prod(shape))
    raw = np.empty(n + 8)
    off = (-raw.ctypes.data % 64) // 8
    return raw[off:off + n].reshape(shape)


def _stage_times(method) -> list[float]:
    """The distinct stage offsets c of a fixed-step method (signals are needed at t + c h)."""
    seen: list[float] = []
    x = ca.SX.sym("x")

    def f(xs, c):
        if c not in seen:
            seen.append(c)
        return xs

    method.step(f, x, ca.SX.sym("h"))
    return seen


def step_functions(loop, method, outputs: tuple[str, ...], finite_row: bool = False):
    """SX Functions of one step and of the recorded outputs, with the time signals as inputs.

    Returns ``(step, out, signals, signals_all, stages, pre)``: ``step(x, s_c..., h, p, q) ->
    x_next`` with one signal vector per stage offset in ``stages`` and ``q = pre(h, p)`` (the
    step's subexpressions of the parameters and the step only); ``out(x, s, p) -> y`` (the rows
    named in ``outputs``); ``signals(t, p)`` and ``signals_all(t, p)``, the scenario's signals
    used by the dynamics and by the outputs.
    """
    F, S = loop.symbols["rhs_split"], loop.symbols["signals"]
    Yf, Sall = loop.symbols["outputs_split"], loop.symbols["signals_all"]
    nx, npar, ns = loop.n_states, loop.rhs.size1_in(2), S.size1_out(0)
    stages = _stage_times(method)
    x, h, p = ca.SX.sym("x", nx), ca.SX.sym("h"), ca.SX.sym("p", npar)
    s = {c: ca.SX.sym(f"s{k}", ns) for k, c in enumerate(stages)}
    x_next = method.step(lambda xs, c: F(xs, s[c], p), x, h)
    # what depends on the parameters and the step only (sqrt(rho), 1/m, ...) is computed once
    # per call and lane, not in every step: the same operations on the same numbers
    if hasattr(ca, "extract_parametric"):
        x_next, q_sym, q_expr = ca.extract_parametric(x_next, ca.vertcat(p, h))
        q_sym, q_expr = ca.vertcat(*q_sym), ca.vertcat(*q_expr)
    if not hasattr(ca, "extract_parametric") or q_sym.numel() == 0:
        q_sym, q_expr = ca.SX.sym("q", 1), ca.SX(1, 1)
    step = ca.Function("step", [x, *s.values(), h, p, q_sym], [x_next])
    pre = ca.Function("pre", [h, p], [q_expr])
    unknown = [n for n in outputs if n not in loop.output_names and n not in loop.state_names]
    if unknown:
        raise ValueError(f"no such output: {', '.join(unknown)}")
    s_all = ca.SX.sym("s_all", Sall.size1_out(0))
    y = Yf(x, s_all, p)
    rows = [y[loop.output_names.index(n)] if n in loop.output_names else x[loop.index(n)]
            for n in outputs]
    if finite_row:  # sum of all states: not finite as soon as one state is not
        rows.append(ca.sum1(x))
    rows = ca.vertcat(*rows)
    # only the signals the recorded rows use: the reference's higher derivatives in signals_all
    # cost as much as an integration step per output sample (the PID's: 271 operations, 55 used)
    used = [i for i in range(s_all.numel()) if ca.depends_on(rows, s_all[i])] or [0]
    s_out = ca.SX.sym("s_out", len(used))
    rows = ca.substitute(rows, ca.vertcat(*[s_all[i] for i in used]), s_out)
    out = ca.Function("out", [x, s_out, p], [rows])
    tt, pp = ca.SX.sym("t"), ca.SX.sym("p", npar)
    sig = ca.Function("sig", [tt, pp], [S(tt, pp)])
    sig_all = ca.Function("sig_all", [tt, pp], [Sall(tt, pp)[used]])
    return step, out, sig, sig_all, stages, pre


def time_function(name: str, body: str) -> str:
    """C of a function of time shared by all lanes: ``name(t, P0, S)``, ``body`` from
    :func:`lane_body` with inputs ``TS`` (the time) and ``P0`` and output ``S``."""
    return (f"static void {name}(const double t, const double* restrict P0, "
            f"double* restrict S) {{\n  const long N = 1, i = 0;\n  const double TS[1] = {{t}};\n"
            f"  (void) N; (void) i;\n{body}\n}}\n")


def simd_declarations() -> str:
    """Declare the libm functions with vector variants, so loops calling them vectorise."""
    decl = "\n".join(
        f"#pragma omp declare simd notinbranch\nextern double {name}(double);"
        for name in MATH_SIMD
        if name not in ("pow", "atan2")
    )
    return decl + "\n#pragma omp declare simd notinbranch\nextern double pow(double, double);"


def _source(step, out, sig, sig_all, stages, pre, lanes: bool = True) -> str:
    decl = simd_declarations()
    # one lane (a single run): a plain scalar loop, no promise of aligned vectors
    simd_x = "#pragma omp simd aligned(X, P, XN, Q: 64)" if lanes else ""
    simd_y = "#pragma omp simd aligned(X, P, Y: 64)" if lanes else ""
    simd_q = "#pragma omp simd aligned(P, Q: 64)" if lanes else ""
    k = len(stages)
    s_names = [f"S{j}" for j in range(k)]
    step_body = lane_body(step, ["X", *s_names, "HS", "P", "Q"], ["XN"],
                          [True, *([False] * k), False, True, True])
    pre_body = lane_body(pre, ["HS", "P"], ["Q"], [False, True])
    nq = pre.size1_out(0)
    out_body = lane_body(out, ["X", "SO", "P"], ["Y"], [True, False, True])
    sig_body = lane_body(sig, ["TS", "P0"], ["S"], [False, False], out_lanes=False)
    sig_all_body = lane_body(sig_all, ["TS", "P0"], ["S"], [False, False], out_lanes=False)
    ns, ns_all = sig.size1_out(0), sig_all.size1_out(0)
    s_args = ", ".join(f"const double* restrict S{j}" for j in range(k))
    if stages[0] != 0.0:
        raise ValueError("a method's first stage is at the step's start")
    # as ehopt.simulate's chunk: the signals at t + h of a step are the next step's at its start
    stage_calls = "\n".join(
        f"      signals(t + {c!r} * h, P0, SG + {j * ns});" for j, c in enumerate(stages) if j
    )
    end = (f"memcpy(SN, SG + {stages.index(1.0) * ns}, sizeof SN);" if 1.0 in stages
           else "signals(t + h, P0, SN);")
    stage_ptrs = ", ".join(f"SG + {j * ns}" for j in range(k))
    return f"""/* generated by ehopt.sim.kernel: batched closed-loop steps */
#include <math.h>
#include <stdlib.h>
#include <string.h>
typedef double casadi_real;
{decl}

/* the scenario's time signals: shared by all samples, evaluated once per stage time */
{time_function("signals", sig_body)}
{time_function("signals_all", sig_all_body)}

static void pre_all(const long N, const double h, const double* restrict P,
                    double* restrict Q) {{
  const double HS[1] = {{h}};
  {simd_q}
  for (long i = 0; i < N; ++i) {{
{pre_body}
  }}
}}

static void step_all(const long N, {s_args}, const double h,
                     const double* restrict X, const double* restrict P,
                     const double* restrict Q, double* restrict XN) {{
  const double HS[1] = {{h}};
  {simd_x}
  for (long i = 0; i < N; ++i) {{
{step_body}
  }}
}}

static void out_all(const long N, const double* restrict SO, const double* restrict X,
                    const double* restrict P, double* restrict Y) {{
  {simd_y}
  for (long i = 0; i < N; ++i) {{
{out_body}
  }}
}}

/* X (nx*N) is advanced in place; W is scratch of the same size; T holds the start time of each
   output sample (the signals at its start are evaluated afresh every `restart` samples, else
   carried from the previous step's end, as the single run's CasADi chunk does); P0 is the
   parameter vector of any sample (its scenario block is shared); Y
   receives ny*N values per sample. */
int ehopt_batch(long N, long nx, long ny, long n_samples, long n_sub, long restart,
                const double* T, double h, double* X, double* W, const double* P,
                const double* P0, double* Y) {{
  double* a = X;
  double* b = W;
  double SG[{max(1, k * ns)}];
  double SN[{max(1, ns)}];
  double SO[{max(1, ns_all)}];
  double* Q = aligned_alloc(64, (sizeof(double) * {nq} * N + 63) / 64 * 64);
  if (!Q) return 1;
  pre_all(N, h, P, Q);
  for (long k = 0; k < n_samples; ++k) {{
    for (long j = 0; j < n_sub; ++j) {{
      const double t = T[k] + h * (double) j;
      if (j == 0 && k % restart == 0) signals(t, P0, SG);  /* fresh every restart samples */
      else memcpy(SG, SN, sizeof SN);
{stage_calls}
      {end}
      step_all(N, {stage_ptrs}, h, a, P, Q, b);
      double* tmp = a; a = b; b = tmp;
    }}
    signals_all(T[k] + h * (double) n_sub, P0, SO);
    out_all(N, SO, a, P, Y + k * ny * N);
  }}
  if (a != X) memcpy(X, a, sizeof(double) * nx * N);
  free(Q);
  return 0;
}}
"""


@dataclass
class Kernel:
    """A loaded batched kernel.

    Attributes
    ----------
    nx, ny, npar : int
        States, recorded outputs and parameters per sample.
    library : Path
        The shared library.
    compile_s : float
        Seconds spent compiling now (0 when found in the cache).
    lanes : bool
        Vectorised across lanes (False: the one-lane kernel of a single run).
    """

    nx: int
    ny: int
    npar: int
    library: Path
    compile_s: float
    _fn: object = None
    rig: bool = False
    lanes: bool = True

    def run(self, X: np.ndarray, P: np.ndarray, T: np.ndarray, h: float, n_sub: int,
            Y: np.ndarray | None = None, restart: int | None = None) -> np.ndarray:
        """Advance ``X`` (nx, N; C-contiguous, modified in place) through ``len(T)`` samples.

        Returns the outputs, shape (len(T), ny, N): written into ``Y`` if given (C-contiguous,
        that shape; 64-byte aligned for a kernel with lanes). The time signals at a step's
        start are those computed at the previous step's end, except at every ``restart``-th
        sample (from the first; by default the first only), where they are evaluated afresh.
        """
        N = _check(self, X, P)
        if not self.lanes and N != 1:
            raise ValueError("a one-lane kernel runs N = 1")
        T = np.ascontiguousarray(T, dtype=float)
        W = aligned_empty(X.shape)
        if Y is None:
            Y = aligned_empty((len(T), self.ny, N))
        elif Y.shape != (len(T), self.ny, N) or not Y.flags.c_contiguous or (
                self.lanes and Y.ctypes.data % 64):
            raise ValueError("Y must be a C-contiguous (samples, ny, N) array")
        P0 = np.ascontiguousarray(P[:, 0])
        restart = len(T) if restart is None else int(restart)
        rc = self._fn(N, self.nx, self.ny, len(T), int(n_sub), max(1, restart),
                      T.ctypes.data_as(_PTR), float(h), X.ctypes.data_as(_PTR),
                      W.ctypes.data_as(_PTR), P.ctypes.data_as(_PTR),
                      P0.ctypes.data_as(_PTR), Y.ctypes.data_as(_PTR))
        if rc:
            raise MemoryError("batched kernel: no memory for its parameter block")
        return Y

    def run_rig(self, X, P, TQ, TO, h: float, per_output: int, NZ) -> np.ndarray:
        """See :func:`run_rig` (rig kernels only)."""
        return run_rig(self, X, P, TQ, TO, h, per_output, NZ)


def _check(kernel, X, P):
    N = X.shape[1]
    if X.shape != (kernel.nx, N) or P.shape != (kernel.npar, N) or (N % LANE_MULTIPLE and N != 1):
        raise ValueError("X must be (nx, N) and P (npar, N) with N = 1 (a single run) or a "
                         "multiple of 8")
    for a in (X, P):
        if not a.flags.c_contiguous or a.ctypes.data % 64:
            raise ValueError("X and P must be C-contiguous from a 64-byte boundary "
                             "(use aligned_empty)")
    return N


def run_rig(kernel, X, P, TQ, TO, h: float, per_output: int, NZ) -> np.ndarray:
    """Advance a rig kernel through ``len(TO)`` output samples of ``per_output`` controller
    samples each (start times ``TQ``; noise ``NZ`` of shape (len(TQ), 3, N), aligned)."""
    N = _check(kernel, X, P)
    TQ = np.ascontiguousarray(TQ, dtype=float)
    TO = np.ascontiguousarray(TO, dtype=float)
    if NZ.shape != (len(TQ), 3, N) or NZ.ctypes.data % 64 or len(TQ) != per_output * len(TO):
        raise ValueError("noise must be (controller samples, 3, N), aligned")
    W = aligned_empty(X.shape)
    Y = aligned_empty((len(TO), kernel.ny, N))
    P0 = np.ascontiguousarray(P[:, 0])
    kernel._fn(N, kernel.nx, kernel.ny, len(TO), int(per_output), TQ.ctypes.data_as(_PTR),
               TO.ctypes.data_as(_PTR), float(h), X.ctypes.data_as(_PTR), W.ctypes.data_as(_PTR),
               P.ctypes.data_as(_PTR), P0.ctypes.data_as(_PTR), NZ.ctypes.data_as(_PTR),
               Y.ctypes.data_as(_PTR))
    return Y


def load_library(library: Path, symbol: str, rig: bool = False):
    """The kernel's C entry point, with its argument types."""
    fn = getattr(ctypes.CDLL(str(library)), symbol)
    fn.restype = ctypes.c_int
    if rig:
        fn.argtypes = [ctypes.c_long] * 5 + [_PTR, _PTR, ctypes.c_double] + [_PTR] * 6
    else:
        fn.argtypes = [ctypes.c_long] * 6 + [_PTR, ctypes.c_double, _PTR, _PTR, _PTR, _PTR, _PTR]
    return fn


def compile_source(source: str, name: str, symbol: str = "ehopt_batch",
                   rig: bool = False, flags: tuple[str, ...] = KERNEL_FLAGS,
                   libs: tuple[str, ...] = ("-lmvec", "-lm")) -> tuple[Path, float, object]:
    """Compile kernel C source into a cached shared library and load its entry point.

    Returns ``(path, seconds spent compiling now, entry point)``. The build goes through
    :func:`ehopt.jit.build_library`, so the cache's guarantees hold (checksum written last,
    temporary file and rename, a damaged library recompiled once with a note, an unusable cache
    folder replaced by a private one); the key includes what ``-march=native`` resolves to, so a
    cache shared with another CPU never hands it a library with instructions it lacks.

    Raises
    ------
    CompileError
        Without a working C compiler, libmvec, or a CPU the flags fit (the caller falls back to
        one :class:`ehopt.sim.single.Simulator` run per sample, see
        :func:`ehopt.robust.montecarlo.simulator_for`).
    """
    try:
        lib = build_library(source, lambda path: load_library(path, symbol, rig), name=name,
                            flags=flags, libs=libs)
    except CompileError as exc:
        raise CompileError(f"batched kernel {name}: {exc}") from None
    return lib.library, lib.compile_s, lib.loaded


def build_kernel(loop, method, outputs: tuple[str, ...], *, finite_row: bool = False,
                 name: str = "batch", lanes: bool = True) -> Kernel:
    """Generate, compile (or fetch from the cache) and load the kernel of a closed loop.

    Parameters
    ----------
    loop : ClosedLoop
        The closed loop (its split right-hand side, outputs and time signals are used).
    method : FixedStep
        Integration method (see :mod:`ehopt.integrators`).
    outputs : tuple of str
        Output or state names recorded after each output sample.
    finite_row : bool
        Also record the sum of all states (non-finite as soon as any state is).
    name : str
        Stem of the library's file name.
    lanes : bool
        Vectorise across lanes (batches); False builds the one-lane kernel of a single run, a
        plain scalar loop (N = 1).

    Raises
    ------
    CompileError
        See :func:`compile_source`.
    """
    step, out, sig, sig_all, stages, pre = step_functions(loop, method, outputs, finite_row)
    library, compile_s, fn = compile_source(_source(step, out, sig, sig_all, stages, pre, lanes),
                                            name,
                                            flags=KERNEL_FLAGS if lanes else SINGLE_FLAGS,
                                            libs=("-lmvec", "-lm") if lanes else ("-lm",))
    return Kernel(
        nx=step.size1_in(0),
        ny=out.size1_out(0),
        npar=step.size1_in(step.n_in() - 2),
        library=library,
        compile_s=compile_s,
        _fn=fn,
        lanes=lanes,
    )
