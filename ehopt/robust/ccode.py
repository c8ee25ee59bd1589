"""Batched generated C: one closed-loop step for many parameter sets, vectorised across them.

CasADi generates straight-line C for an SX Function (one scalar variable per intermediate).
:func:`lane_body` rewrites that body so that it runs inside ``for (i = 0; i < N; i++)`` with
every per-sample input and output stored *structure of arrays* (element ``k`` of sample ``i`` at
``[k * N + i]``). The compiler then vectorises across samples (``#pragma omp simd``; glibc's
``libmvec`` supplies the vector ``exp``/``atan``/``tanh``/...), so one core advances 4-8 parameter
sets per instruction. The driver loops over integration steps and output samples in C and calls no
Python per step.

Two deliberate differences from CasADi's own C, both only visible for non-finite numbers:
``fmin``/``fmax`` are the comparisons ``x < y ? x : y`` (which vectorise), and the vector math
functions are libmvec's (within 4 ulp of the scalar libm). A run that goes non-finite is reported as
failed either way.
"""

from __future__ import annotations

import re

import casadi as ca

__all__ = ["lane_body", "function_body", "MATH_SIMD"]

MATH_SIMD = ("exp", "log", "sin", "cos", "tan", "atan", "tanh", "sinh", "cosh", "pow", "atan2",
             "asin", "acos", "log1p", "expm1")
"""libm functions declared with vector variants (glibc libmvec)."""

_HELPERS = {
    "casadi_sq": "(({0})*({0}))",
    "casadi_fabs": "fabs({0})",
    "casadi_fmin": "(({0})<({1})?({0}):({1}))",
    "casadi_fmax": "(({0})>({1})?({0}):({1}))",
    "casadi_sign": "(({0})<0?-1.:(({0})>0?1.:({0})))",
}


def function_body(f: ca.Function) -> tuple[list[str], list[str]]:
    """Declarations and statements of the generated C of an SX Function ``f``."""
    if not f.is_a("SXFunction"):
        raise ValueError(f"{f.name()} must be an SX Function")
    gen = ca.CodeGenerator("lane.c", {"with_header": False})
    gen.add(f)
    src = gen.dump()
    m = re.search(r"static int casadi_f0\(const casadi_real\*\* arg, casadi_real\*\* res, "
                  r"casadi_int\* iw, casadi_real\* w, int mem\) \{\n(.*?)\n  return 0;\n\}",
                  src, re.S)
    if m is None:
        raise ValueError("unexpected layout of CasADi's generated code")
    lines = [ln.strip() for ln in m.group(1).splitlines() if ln.strip()]
    decls = [ln for ln in lines if ln.startswith("casadi_real ")]
    stmts = [ln for ln in lines if not ln.startswith("casadi_real ")]
    return decls, stmts


_LOGIC = re.compile(r"\((\w+)(\|\||&&)(\w+)\)")
_NOT = re.compile(r"\(!(\w+)\)")
_ARG = re.compile(r"arg\[(\d+)\]\? arg\[\1\]\[(\d+)\] : 0")
_RES = re.compile(r"if \(res\[(\d+)\]!=0\) res\[\1\]\[(\d+)\]=(.*);$")


def _call(name: str, text: str) -> str:
    """Replace ``name(a, b)`` calls of the CasADi helpers by inline expressions."""
    pattern = re.compile(rf"{name}\(([^(),]+)(?:,([^(),]+))?\)")
    template = _HELPERS[name]
    return pattern.sub(lambda m: template.format(*[g for g in m.groups() if g is not None]), text)


def _logic(m: re.Match) -> str:
    u, v = f"((double)({m.group(1)}!=0.))", f"((double)({m.group(3)}!=0.))"
    return f"({u}+{v}-{u}*{v})" if m.group(2) == "||" else f"({u}*{v})"


def lane_body(
    f: ca.Function,
    inputs: list[str],
    outputs: list[str],
    lanes: list[bool],
    out_lanes: bool = True,
    cos_as_sin: bool = False,
) -> str:
    """C statements evaluating ``f`` for lane ``i`` (loop variable) of arrays of stride ``N``.

    Parameters
    ----------
    f : casadi.Function
        SX Function.
    inputs, outputs : list of str
        C names of the arrays holding each input and output.
    lanes : list of bool
        Per input: True if it holds one value per sample (``[k * N + i]``), False if it is shared
        by all samples (``[k]``).
    out_lanes : bool
        Whether the outputs hold one value per sample (else ``[k]``: a scalar function).
    cos_as_sin : bool
        Write ``cos(a)`` as ``sin(a + pi/2)``: GCC fuses sin and cos of one argument into a
        ``sincos`` call, which has no vector variant and stops vectorisation (1e-16 |a| apart).
    """
    decls, stmts = function_body(f)
    if len(inputs) != f.n_in() or len(outputs) != f.n_out() or len(lanes) != f.n_in():
        raise ValueError("one array name per input and output")
    out = ["    " + d for d in decls]
    for s in stmts:
        s = _ARG.sub(lambda m: (f"{inputs[int(m.group(1))]}[{m.group(2)}*N+i]"
                                if lanes[int(m.group(1))]
                                else f"{inputs[int(m.group(1))]}[{m.group(2)}]"), s)
        r = _RES.match(s)
        if r:
            idx = f"{r.group(2)}*N+i" if out_lanes else r.group(2)
            s = f"{outputs[int(r.group(1))]}[{idx}]={r.group(3)};"
        # short-circuit logic is control flow and bitwise logic on comparisons mixes mask types,
        # both of which stop vectorisation: with u, v in {0, 1}, or = u + v - u v, and = u v
        s = _LOGIC.sub(_logic, s)
        s = _NOT.sub(lambda m: f"((double)({m.group(1)}==0.))", s)
        for name in _HELPERS:
            if name in s:
                s = _call(name, s)
        if cos_as_sin:
            s = re.sub(r"\bcos\((\w+)\)", r"sin((\1)+1.5707963267948966)", s)
        if "arg[" in s or "res[" in s or "w[" in s or "iw[" in s:
            raise ValueError(f"unexpected statement in generated code: {s}")
        out.append("    " + s)
    return "\n".join(out)
