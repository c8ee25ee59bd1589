"""Batched C emitted from an SX Function's instruction list, vectorised across samples.

:func:`lane_body` writes C statements that evaluate an SX Function for sample ``i`` inside
``for (i = 0; i < N; i++)``, every per-sample input and output stored *structure of arrays*
(element ``k`` of sample ``i`` at ``[k * N + i]``). The compiler then vectorises across samples
(``#pragma omp simd``; glibc's ``libmvec`` supplies the vector ``exp``/``atan``/``tanh``/...), so
one core advances 4-8 parameter sets per instruction.

How: the statements come from CasADi's documented API for an SX Function's algorithm,
``Function.n_instructions()``, ``instruction_id(k)`` (the op code, compared with the
``casadi.OP_*`` constants, whose numbers differ between CasADi versions),
``instruction_input(k)``, ``instruction_output(k)`` (work registers; for ``OP_INPUT`` and
``OP_OUTPUT`` the argument index and nonzero) and ``instruction_constant(k)``. Each instruction
becomes one assignment to a register ``a<k>``, in CasADi's order and register allocation, through
the op-code -> C table below. Why: the previous emitter rewrote the text of CasADi's generated C
with regular expressions, which any change of CasADi's code layout would have broken; the
instruction list is the same algorithm CasADi's own code generator and virtual machine walk.

The C is the one CasADi's generator writes for the same Function (same operations, same order,
same register names, constants printed alike: exact, 17 significant digits; on CasADi 3.8 the
kernels are byte for byte those of the previous emitter), except a constant -0, which CasADi's
generator prints as ``0.`` and this emitter as ``-0.`` (the value CasADi evaluates with), and
where vectorisation needs otherwise, all only visible for non-finite numbers or signed zeros:

* ``fmin``/``fmax`` are the comparisons ``x < y ? x : y`` / ``x > y ? x : y`` (which vectorise;
  libm's ``fmin`` ignores a NaN operand, the comparison returns ``y`` when either is NaN; on a tie
  it returns ``y``, which differs from ``x`` only for -0 and +0);
* ``&&``, ``||`` (control flow) become arithmetic on 0/1 values (``u v``, ``u + v - u v`` with
  ``u = (x != 0)``), ``!x`` is ``(x == 0)``: the same values for every input, NaN included;
* the vector math functions are libmvec's (within 4 ulp of the scalar libm);
* ``cos_as_sin=True`` writes ``cos(a)`` as ``sin(a + pi/2)`` (see :func:`lane_body`).

A run that goes non-finite is reported as failed either way. Sparse inputs and outputs are read
and written at their dense positions; an output's structural zeros are written as 0.

Limits: only the scalar operations in ``_UNARY``/``_BINARY`` (what an SX expression of
arithmetic, comparisons, logic, if_else and libm functions produces). Anything else (``OP_CALL``
of a Function that is not inlined, ``OP_PARAMETER``, ``erfinv``, ``printme``, an op code of a
future CasADi) raises :class:`UnsupportedOperation`, a :class:`~ehopt.errors.CompileError` naming
the op, so the callers fall back to one ordinary Simulator run per sample as without a compiler
(:func:`ehopt.robust.montecarlo.simulator_for`). The output depends only on the Function, so the
compile cache's key (a hash of the source) is deterministic.
"""

from __future__ import annotations

import math

import casadi as ca

from ..errors import CompileError

__all__ = ["lane_body", "MATH_SIMD", "UnsupportedOperation", "supported_operations"]

MATH_SIMD = ("exp", "log", "sin", "cos", "tan", "atan", "tanh", "sinh", "cosh", "pow", "atan2",
             "asin", "acos", "log1p", "expm1")
"""libm functions declared with vector variants (glibc libmvec)."""


class UnsupportedOperation(CompileError):
    """An SX instruction the batched C emitter has no vectorised form for."""


def _u(x: str) -> str:
    return f"((double)({x}!=0.))"


# op name (casadi.OP_<name>) -> C of the result, from the operand registers x (and y)
_UNARY = {
    "ASSIGN": lambda x: x,
    "NEG": lambda x: f"(-{x})",
    "EXP": lambda x: f"exp({x})",
    "LOG": lambda x: f"log({x})",
    "SQRT": lambda x: f"sqrt({x})",
    "SQ": lambda x: f"(({x})*({x}))",
    "TWICE": lambda x: f"(2.*{x})",
    "INV": lambda x: f"(1./{x})",
    "SIN": lambda x: f"sin({x})",
    "COS": lambda x: f"cos({x})",
    "TAN": lambda x: f"tan({x})",
    "ASIN": lambda x: f"asin({x})",
    "ACOS": lambda x: f"acos({x})",
    "ATAN": lambda x: f"atan({x})",
    "SINH": lambda x: f"sinh({x})",
    "COSH": lambda x: f"cosh({x})",
    "TANH": lambda x: f"tanh({x})",
    "ASINH": lambda x: f"asinh({x})",
    "ACOSH": lambda x: f"acosh({x})",
    "ATANH": lambda x: f"atanh({x})",
    "ERF": lambda x: f"erf({x})",
    "LOG1P": lambda x: f"log1p({x})",
    "EXPM1": lambda x: f"expm1({x})",
    "FLOOR": lambda x: f"floor({x})",
    "CEIL": lambda x: f"ceil({x})",
    "FABS": lambda x: f"fabs({x})",
    "SIGN": lambda x: f"(({x})<0?-1.:(({x})>0?1.:({x})))",
    "NOT": lambda x: f"((double)({x}==0.))",
}
_BINARY = {
    "ADD": lambda x, y: f"({x}+{y})",
    "SUB": lambda x, y: f"({x}-{y})",
    "MUL": lambda x, y: f"({x}*{y})",
    "DIV": lambda x, y: f"({x}/{y})",
    "POW": lambda x, y: f"pow({x},{y})",
    "CONSTPOW": lambda x, y: f"pow({x},{y})",
    "ATAN2": lambda x, y: f"atan2({x},{y})",
    "FMOD": lambda x, y: f"fmod({x},{y})",
    "REMAINDER": lambda x, y: f"remainder({x},{y})",
    "COPYSIGN": lambda x, y: f"copysign({x},{y})",
    "HYPOT": lambda x, y: f"hypot({x},{y})",
    "FMIN": lambda x, y: f"(({x})<({y})?({x}):({y}))",
    "FMAX": lambda x, y: f"(({x})>({y})?({x}):({y}))",
    "LT": lambda x, y: f"({x}<{y})",
    "LE": lambda x, y: f"({x}<={y})",
    "EQ": lambda x, y: f"({x}=={y})",
    "NE": lambda x, y: f"({x}!={y})",
    "AND": lambda x, y: f"({_u(x)}*{_u(y)})",
    "OR": lambda x, y: f"({_u(x)}+{_u(y)}-{_u(x)}*{_u(y)})",
    "IF_ELSE_ZERO": lambda x, y: f"({x}?{y}:0)",
}


def _table() -> dict[int, tuple[str, int, object]]:
    """op code -> (name, arity, C template), for the op names this CasADi version has."""
    table = {}
    for arity, group in ((1, _UNARY), (2, _BINARY)):
        for name, template in group.items():
            code = getattr(ca, f"OP_{name}", None)
            if code is not None:
                table[int(code)] = (name, arity, template)
    return table


_OPS = _table()
_NAMES = {int(getattr(ca, n)): n for n in dir(ca) if n.startswith("OP_")}


def supported_operations() -> list[str]:
    """The ``casadi.OP_*`` names :func:`lane_body` translates (besides CONST, INPUT, OUTPUT)."""
    return sorted(f"OP_{name}" for name, _, _ in _OPS.values())


def constant(v: float) -> str:
    """C literal of a double, exact: integers as ``3.``, others with 17 significant digits
    (CasADi's generator prints them alike), ``-0.``, ``INFINITY`` and ``NAN`` from math.h."""
    if math.isnan(v):
        return "NAN"
    if math.isinf(v):
        return "INFINITY" if v > 0 else "(-INFINITY)"
    if v == 0.0:
        return "-0." if math.copysign(1.0, v) < 0 else "0."
    if v == int(v) and abs(v) < 2.0 ** 53:
        return f"{int(v)}."
    return f"{v:.16e}"


def _dense(sp: ca.Sparsity) -> list[int]:
    """Dense (column-major) position of each nonzero."""
    return [int(k) for k in sp.find()]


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

    Raises
    ------
    UnsupportedOperation
        For an instruction outside the table (the message names the op and the Function).
    ValueError
        If ``f`` is not an SX Function, or for one name too many or too few.
    """
    if not f.is_a("SXFunction"):
        raise ValueError(f"{f.name()} must be an SX Function")
    if len(inputs) != f.n_in() or len(outputs) != f.n_out() or len(lanes) != f.n_in():
        raise ValueError("one array name per input and output")
    rows_in = [_dense(f.sparsity_in(j)) for j in range(f.n_in())]
    rows_out = [_dense(f.sparsity_out(j)) for j in range(f.n_out())]

    def at(name: str, k: int, lane: bool) -> str:
        return f"{name}[{k}*N+i]" if lane else f"{name}[{k}]"

    code = [(int(f.instruction_id(k)), list(f.instruction_input(k)),
             list(f.instruction_output(k))) for k in range(f.n_instructions())]
    n_reg = 1 + max([-1] + [r for op, arg, res in code
                            for r in (arg if op != ca.OP_INPUT else [])
                            + (res if op != ca.OP_OUTPUT else [])])
    # registers named and declared as CasADi's generator does (a0..a9, or a00..a99, ...; twelve
    # a line), so the source and its cache key are those of the previous emitter
    width = len(str(n_reg - 1))
    reg = [f"a{r:0{width}d}" for r in range(n_reg)]
    stmts = [f"casadi_real {', '.join(reg[r:r + 12])};" for r in range(0, n_reg, 12)]
    for k, (op, arg, res) in enumerate(code):
        if op == ca.OP_OUTPUT:
            j, nz = res
            stmts.append(f"{at(outputs[j], rows_out[j][nz], out_lanes)}={reg[arg[0]]};")
            continue
        if op == ca.OP_CONST:
            rhs = constant(float(f.instruction_constant(k)))
        elif op == ca.OP_INPUT:
            j, nz = arg
            rhs = at(inputs[j], rows_in[j][nz], lanes[j])
        elif op in _OPS:
            name, arity, template = _OPS[op]
            if len(arg) < arity:
                raise UnsupportedOperation(f"batched kernel: instruction {k} of {f.name()!r} "
                                           f"(OP_{name}) has {len(arg)} operands, expected "
                                           f"{arity}")
            x = [reg[r] for r in arg[:arity]]
            rhs = (f"sin(({x[0]})+1.5707963267948966)" if name == "COS" and cos_as_sin
                   else template(*x))
        else:
            raise UnsupportedOperation(
                f"batched kernel: CasADi operation {_NAMES.get(op, f'code {op}')} (instruction "
                f"{k} of Function {f.name()!r}) has no vectorised C form in ehopt.sim.cemit "
                f"(supported: arithmetic, comparisons, logic, if_else, fmin/fmax and libm "
                f"functions)")
        stmts.append(f"{reg[res[0]]}={rhs};")
    for j, name in enumerate(outputs):  # structural zeros of a sparse output
        written = set(rows_out[j])
        stmts.extend(f"{at(name, r, out_lanes)}=0.;"
                     for r in range(f.numel_out(j)) if r not in written)
    return "\n".join("    " + s for s in stmts)
