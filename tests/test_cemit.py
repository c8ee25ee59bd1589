"""The batched C emitter (ehopt.sim.cemit) against CasADi's own evaluation.

Every operation of the emitter's table is compiled into one tiny vectorised kernel (the batched
kernel's flags and libmvec) and evaluated lane by lane on ordinary values, signed zeros,
infinities and NaN; the result must be CasADi's (the SX virtual machine): bit for bit, except for
libmvec's vector functions (within 4 ulp) and the documented differences of fmin/fmax (the
comparison x < y ? x : y returns y for a NaN operand and on a tie). An operation outside the table
is refused by name, and ``ehopt montecarlo`` then falls back to the ordinary Simulator.
``tests/casadi_versions.py`` runs this file against each CasADi version the project allows.
"""

from __future__ import annotations

import ctypes
import itertools
import json

import casadi as ca
import numpy as np
import pytest

from ehopt.jit import build_library
from ehopt.sim import cemit
from ehopt.sim.kernel import KERNEL_FLAGS, simd_declarations

VALUES = [0.0, -0.0, 1.0, -1.0, 0.5, -2.5, 3.7, 0.3, 2.0, -7.25, 1e-300, 1e300, np.inf, -np.inf,
          np.nan]
X, Y = (np.array(v) for v in zip(*itertools.product(VALUES, VALUES)))

UNARY = {
    "NEG": lambda x: -x, "EXP": ca.exp, "LOG": ca.log, "SQRT": ca.sqrt, "SQ": lambda x: x ** 2,
    "TWICE": lambda x: 2 * x, "INV": lambda x: 1 / x, "SIN": ca.sin, "COS": ca.cos,
    "TAN": ca.tan, "ASIN": ca.asin, "ACOS": ca.acos, "ATAN": ca.atan, "SINH": ca.sinh,
    "COSH": ca.cosh, "TANH": ca.tanh, "ASINH": ca.asinh, "ACOSH": ca.acosh, "ATANH": ca.atanh,
    "ERF": ca.erf, "LOG1P": ca.log1p, "EXPM1": ca.expm1, "FLOOR": ca.floor, "CEIL": ca.ceil,
    "FABS": ca.fabs, "SIGN": ca.sign, "NOT": ca.logic_not,
}
BINARY = {
    "ADD": lambda x, y: x + y, "SUB": lambda x, y: x - y, "MUL": lambda x, y: x * y,
    "DIV": lambda x, y: x / y, "POW": lambda x, y: x ** y,
    "CONSTPOW": lambda x, y: ca.constpow(x, 2.5), "ATAN2": ca.atan2, "FMOD": ca.fmod,
    "REMAINDER": ca.remainder, "COPYSIGN": ca.copysign, "HYPOT": ca.hypot, "FMIN": ca.fmin,
    "FMAX": ca.fmax, "LT": lambda x, y: x < y, "LE": lambda x, y: x <= y, "EQ": ca.eq,
    "NE": ca.ne, "AND": ca.logic_and, "OR": ca.logic_or,
    "IF_ELSE_ZERO": lambda x, y: ca.if_else(x, y, 0),
}
# vector variants from libmvec: a few ulp from the scalar libm CasADi evaluates with
ULP = {"EXP", "LOG", "SIN", "COS", "TAN", "ATAN", "TANH", "SINH", "COSH", "POW", "CONSTPOW",
       "ATAN2", "ASIN", "ACOS", "LOG1P", "EXPM1"}


def _ops(f: ca.Function) -> set[str]:
    names = {getattr(ca, n): n[3:] for n in dir(ca) if n.startswith("OP_")}
    return {names[f.instruction_id(k)] for k in range(f.n_instructions())}


def _cases() -> dict[str, ca.Function]:
    x, y = ca.SX.sym("x"), ca.SX.sym("y")
    cases = {n: ca.Function(n, [x, y], [g(x)]) for n, g in UNARY.items()
             if hasattr(ca, f"OP_{n}")}
    cases.update({n: ca.Function(n, [x, y], [g(x, y)]) for n, g in BINARY.items()
                  if hasattr(ca, f"OP_{n}")})
    return cases


def _compile(functions: list[ca.Function], *, cos_as_sin: bool = False):
    """One kernel: for each function k, R[k*N + i] = f_k(X[i], Y[i], shared C) for every lane."""
    bodies = []
    for k, f in enumerate(functions):
        lanes = [True, True] + [False] * (f.n_in() - 2)
        body = cemit.lane_body(f, ["X", "Y", "C"][:f.n_in()], ["RK"], lanes,
                               cos_as_sin=cos_as_sin)
        bodies.append(f"""  {{
  double* restrict RK = R + {k} * {f.size1_out(0)} * N;
  #pragma omp simd
  for (long i = 0; i < N; ++i) {{
{body}
  }}
  }}""")
    body = "\n".join(bodies)
    source = f"""#include <math.h>
typedef double casadi_real;
{simd_declarations()}
void run(const long N, const double* restrict X, const double* restrict Y,
         const double* restrict C, double* restrict R) {{
{body}
}}
"""

    def load(path):
        fn = ctypes.CDLL(str(path)).run
        fn.restype = None
        return fn

    lib = build_library(source, load, name="cemit_test", flags=KERNEL_FLAGS,
                        libs=("-lmvec", "-lm"))
    return lib.loaded


def _run(fn, functions, x, y, c=()):
    n = len(x)
    ny = functions[0].size1_out(0)
    r = np.full(len(functions) * ny * n, -12345.0)
    args = [np.ascontiguousarray(v, dtype=float) for v in (x, y, np.array(c, dtype=float))]
    ptr = [a.ctypes.data_as(ctypes.POINTER(ctypes.c_double)) for a in (*args, r)]
    fn(ctypes.c_long(n), *ptr)
    return r.reshape(len(functions), ny, n)


def _reference(f: ca.Function, x, y, *extra) -> np.ndarray:
    """CasADi's own (virtual machine) evaluation, lane by lane."""
    return np.array(f.map(len(x))(x, y, *extra)).reshape(f.size1_out(0), len(x))


def _ulps(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance in units in the last place (0 where both are NaN or equal, inf on a NaN
    mismatch or a sign change across zero)."""
    same = (a == b) | (np.isnan(a) & np.isnan(b))
    ia, ib = a.view(np.int64), b.view(np.int64)
    d = np.abs(ia.astype(object) - ib.astype(object)).astype(float)
    d[(np.signbit(a) != np.signbit(b)) | np.isnan(a) | np.isnan(b)] = np.inf
    d[same] = 0.0
    return d


@pytest.fixture(scope="module")
def table():
    cases = _cases()
    fn = _compile(list(cases.values()))
    return cases, _run(fn, list(cases.values()), X, Y)


def test_every_supported_operation_is_in_the_test_table():
    assert set(_cases()) == {n[3:] for n in cemit.supported_operations()} - {"ASSIGN"}
    for name, f in _cases().items():  # each case exercises the op it is named after
        if name == "TWICE" and tuple(map(int, ca.__version__.split(".")[:2])) < (3, 8):
            continue  # CasADi 3.6-3.7 write 2 * x as OP_MUL by a constant, never OP_TWICE
        assert name in _ops(f), (name, _ops(f))


@pytest.mark.parametrize("name", sorted(_cases()))
def test_lane_code_equals_casadi_evaluation(table, name):
    cases, got = table
    f = cases[name]
    k = list(cases).index(name)
    ref = _reference(f, X, Y)[0]
    out = got[k, 0]
    if name in ("FMIN", "FMAX"):
        # the vectorising comparison: y for a NaN operand or a tie (-0 vs +0), else libm's
        lt = X < Y if name == "FMIN" else X > Y
        expected = np.where(lt, X, Y)
        assert np.array_equal(out.view(np.int64), expected.view(np.int64)), name
        differs = np.isnan(X) | np.isnan(Y) | (X == Y)
        assert np.array_equal(out[~differs], ref[~differs])
        assert np.array_equal(out[(X == Y) & (X != 0)], ref[(X == Y) & (X != 0)])  # ties
        return
    ulps = _ulps(out, ref)
    limit = 4 if name in ULP else 0
    bad = ulps > limit
    assert not bad.any(), (name, list(zip(X[bad], Y[bad], out[bad], ref[bad]))[:5])


def test_loop_like_expressions_shared_inputs_and_cos_as_sin():
    """A mix as the control laws write it: saturation, if_else, logic, sign(0), constpow,
    shared (non-lane) inputs, a sparse output and cos written as sin(a + pi/2)."""
    x, y, c = ca.SX.sym("x"), ca.SX.sym("y"), ca.SX.sym("c", 2)
    sat = ca.fmin(ca.fmax(x * c[0], -c[1]), c[1])
    expr = ca.vertcat(
        sat,
        ca.if_else(ca.logic_and(x > 0, ca.logic_or(y <= 1, ca.logic_not(x - 1))),
                   ca.sign(y) * ca.constpow(ca.fabs(x), 1.5), ca.tanh(y) / (1 + x ** 2)),
        ca.sign(x * 0), ca.cos(x * c[0]) + ca.sin(x * c[0]), ca.atan2(y, x) * 2,
        ca.SX(1, 1), float("nan") + 0 * x, np.inf * ca.sign(y), -0.0 * x, 1.0 / 3 - y)
    f = ca.Function("mix", [x, y, c], [expr])
    assert not f.sparsity_out(0).is_dense()  # a structural zero: written as 0
    ok = np.isfinite(X) & np.isfinite(Y)
    xs, ys = X[ok], Y[ok]
    for cos_as_sin in (False, True):
        fn = _compile([f], cos_as_sin=cos_as_sin)
        got = _run(fn, [f], xs, ys, [0.7, 2.0])[0]
        ref = _reference(f, xs, ys, ca.DM([0.7, 2.0]))
        ulps = _ulps(got, ref)
        if cos_as_sin:  # cos(a) = sin(a + pi/2) with a + pi/2 rounded: 1e-16 |a| apart
            err = np.abs(got[3] - ref[3])
            assert (err <= 4e-16 * (1 + np.abs(0.7 * xs))).all(), err.max()
            ulps[3] = 0
        assert ulps.max() <= 4, ulps.max(axis=1)
        exact = [0, 2, 5, 6, 7, 8, 9]
        assert (ulps[exact] == 0).all(), ulps[exact].max(axis=1)
    assert (got[2] == 0).all()  # sign(0) = 0


def test_unsupported_operation_is_refused_by_name():
    x = ca.SX.sym("x")
    inner = ca.Function("inner", [x], [x ** 2])
    try:
        called = ca.Function("outer", [x], [inner.call([x], False, True)[0]])
    except RuntimeError:  # CasADi < 3.7: "Call-nodes only possible in MX expressions"
        called = None
    if called is not None:
        assert "CALL" in _ops(called)
        with pytest.raises(cemit.UnsupportedOperation, match="OP_CALL .*'outer'"):
            cemit.lane_body(called, ["X"], ["R"], [True])
    f = ca.Function("g", [x], [ca.erfinv(x)])
    with pytest.raises(cemit.UnsupportedOperation, match="OP_ERFINV"):
        cemit.lane_body(f, ["X"], ["R"], [True])
    mx = ca.MX.sym("x")
    with pytest.raises(ValueError, match="SX Function"):
        cemit.lane_body(ca.Function("m", [mx], [mx]), ["X"], ["R"], [True])


def test_emitted_code_is_deterministic_and_exact_in_its_constants():
    x = ca.SX.sym("x")
    f = ca.Function("k", [x], [ca.vertcat(x * 0.1, x + 3, x * -0.0, x * 1e300, x + np.inf)])
    a, b = (cemit.lane_body(f, ["X"], ["R"], [True]) for _ in range(2))
    assert a == b
    for v in (0.1, 1 / 3, -2.5e-300, 1e300, 3.0, -0.0, 2.0 ** 60, np.pi, 5e-324):
        text = cemit.constant(v)  # C's and Python's float literals agree on these forms
        assert float(text) == v and np.signbit(float(text)) == np.signbit(v), text
    assert cemit.constant(np.inf) == "INFINITY" and cemit.constant(np.nan) == "NAN"


def test_montecarlo_falls_back_when_an_operation_is_not_supported(monkeypatch, capsys):
    from ehopt.cli import main
    from ehopt.robust import montecarlo

    ops = {k: v for k, v in cemit._OPS.items() if v[0] != "ADD"}
    monkeypatch.setattr(cemit, "_OPS", ops)
    monkeypatch.setattr(montecarlo, "_SIMULATORS", {})
    assert main(["montecarlo", "--controller", "pid", "--n", "2", "--spread", "0.2", "--seed",
                 "7", "--duration", "0.1", "--workers", "1", "--batch", "8", "--json"]) == 0
    out = capsys.readouterr()
    data = json.loads(out.out)
    assert data["backend"].endswith("(no batched kernel, one call per run)")
    assert "OP_ADD" in data["fallback_reason"] and data["counts"] == {"ok": 2, "failed": 0}
    assert "OP_ADD" in out.err and "running each sample through the ordinary Simulator" in out.err


def test_a_single_run_says_in_its_results_why_it_has_no_c_kernel(monkeypatch):
    from ehopt import PlantParams, Simulator, load_scenario

    ops = {k: v for k, v in cemit._OPS.items() if v[0] != "ADD"}  # as a CasADi of other op codes
    monkeypatch.setattr(cemit, "_OPS", ops)
    sim = Simulator("pid", dt=1e-3)
    gains = sim.loop.controller.default_gains()
    res = sim.run(PlantParams(), gains, load_scenario("low-speed"), duration=0.01)
    assert res.status == "ok" and res.info["backend"] == "casadi"
    # in the results, not only in jit's note on stderr (printed once per process)
    assert "no C kernel" in res.info["backend_detail"] and "OP_ADD" in res.info["backend_detail"]


def test_sparse_inputs_and_outputs_use_dense_positions():
    c = ca.SX.sym("c", ca.Sparsity.triplet(3, 1, [0, 2], [0, 0]))  # nonzeros at rows 0 and 2
    f = ca.Function("s", [c], [ca.vertcat(c[2], ca.SX(1, 1), c[0])])
    body = cemit.lane_body(f, ["C"], ["R"], [False], out_lanes=False)
    assert "C[2]" in body and "C[1]" not in body
    assert "R[1]=0.;" in body and "R[0]=" in body and "R[2]=" in body
