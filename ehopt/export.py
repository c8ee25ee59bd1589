"""Render CasADi SX expressions as readable text or LaTeX.

The renderer walks the instruction list of an SX Function (the same algorithm CasADi evaluates),
so what is printed is exactly what is computed: nothing is re-derived by hand. Subexpressions used
more than once become numbered temporaries (``w1 = ...``), the others are inlined, and operator
precedence decides the parentheses.
"""

from __future__ import annotations

import math
import re

import casadi as ca

__all__ = ["render", "latex_symbol"]

_PREC_ADD, _PREC_MUL, _PREC_UNARY, _PREC_POW, _PREC_ATOM = 1, 2, 3, 4, 5

_LATEX_NAMES = {
    "area": "A",
    "volume_1": "V_{01}",
    "volume_2": "V_{02}",
    "mass": "m",
    "viscous_damping": "B",
    "density": r"\rho",
    "bulk_modulus": r"\beta",
    "leakage": "C_t",
    "discharge_coefficient": "C_d",
    "area_gradient": "w",
    "spool_gain": "k_i",
    "supply_pressure": "p_s",
    "return_pressure": "p_r",
    "friction_amplitude": "A_f",
    "friction_velocity": "v_f",
    "input_limit": r"u_{\max}",
    "orifice_transition": r"\delta",
    "k1": "k_1",
    "k2": "k_2",
    "c_e1": "c_{e1}",
    "d_e1": "d_{e1}",
    "d_e2": "d_{e2}",
    "gamma_f2": r"\gamma_{f2}",
    "gamma_g": r"\gamma_g",
    "K1": "K_1",
    "K2": "K_2",
    "mu": r"\mu",
    "mu2": r"\mu_2",
    "eta1": r"\eta_1",
    "eta2": r"\eta_2",
    "omega_e": r"\omega_e",
    "rho_s2": r"\rho_{s2}",
    "kp": "k_p",
    "ki": "k_i",
    "kd": "k_d",
    "x1d": "x_{1d}",
    "x1d_1": r"\dot x_{1d}",
    "x1d_2": r"\ddot x_{1d}",
    "x1d_3": "x_{1d}^{(3)}",
    "x1d_4": "x_{1d}^{(4)}",
    "y": "x_1",
    "v": "x_2",
    "p1": "p_1",
    "p2": "p_2",
    "x1_hat": r"\hat x_1",
    "x2_hat": r"\hat x_2",
    "d1_hat": r"\hat d_1",
    "u_applied": "u",
    "t": "t",
    "dt": r"\Delta t",
    "alpha": r"\alpha",
    "alpha_dot": r"\dot\alpha",
    "s1": "s_1",
    "s2": "s_2",
    "e1": "e_1",
    "e2": "e_2",
    "e3": "e_3",
    "e1_dot": r"\dot e_1",
    "e2_dot": r"\dot e_2",
    "x2d": "x_{2d}",
    "x2d_dot": r"\dot x_{2d}",
    "x3": "x_3",
    "u": "u",
    "u_command": r"u_{\mathrm{cmd}}",
    "f2_hat": r"\hat f_2",
    "g_hat": r"\hat g",
    "x1_hat_dot": r"\dot{\hat x}_1",
    "x2_hat_dot": r"\dot{\hat x}_2",
    "d1_hat_dot": r"\dot{\hat d}_1",
    "integral_error": "z",
}


def latex_symbol(name: str) -> str:
    """LaTeX for a symbol name such as ``nominal.mass`` (-> ``m``) or ``w_f2_3``."""
    base = name.split(".")[-1]
    if base in _LATEX_NAMES:
        return _LATEX_NAMES[base]
    m = re.fullmatch(r"w_(f2|g)_(\d+)(_dot)?", base)
    if m:
        hat = r"\dot{\hat W}" if m.group(3) else r"\hat W"
        return rf"{hat}_{{{m.group(1)},{m.group(2)}}}"
    m = re.fullmatch(r"h_(\d+)", base)
    if m:
        return rf"h_{{{m.group(1)}}}"
    m = re.fullmatch(r"(\w+)_dot", base)
    if m and m.group(1) in _LATEX_NAMES:
        return r"\dot{" + _LATEX_NAMES[m.group(1)] + "}"
    return r"\mathrm{" + base.replace("_", r"\_") + "}"


def _number(x: float, latex: bool) -> str:
    if x == int(x) and abs(x) < 1e15:
        return str(int(x))
    for value, text, tex in ((math.pi, "pi", r"\pi"), (2 / math.pi, "(2/pi)", r"\frac{2}{\pi}")):
        if x == value:
            return tex if latex else text
    text = f"{x:.17g}"
    if latex and "e" in text:
        mant, exp = text.split("e")
        return rf"{mant} \cdot 10^{{{int(exp)}}}"
    return text


_UNARY = {
    ca.OP_EXP: "exp",
    ca.OP_LOG: "log",
    ca.OP_SQRT: "sqrt",
    ca.OP_SIN: "sin",
    ca.OP_COS: "cos",
    ca.OP_TAN: "tan",
    ca.OP_ASIN: "asin",
    ca.OP_ACOS: "acos",
    ca.OP_ATAN: "atan",
    ca.OP_SINH: "sinh",
    ca.OP_COSH: "cosh",
    ca.OP_TANH: "tanh",
    ca.OP_ASINH: "asinh",
    ca.OP_ACOSH: "acosh",
    ca.OP_ATANH: "atanh",
    ca.OP_FABS: "abs",
    ca.OP_SIGN: "sign",
    ca.OP_FLOOR: "floor",
    ca.OP_CEIL: "ceil",
    ca.OP_ERF: "erf",
    ca.OP_LOG1P: "log1p",
    ca.OP_EXPM1: "expm1",
}
_LATEX_UNARY = {
    "atan": r"\arctan",
    "tanh": r"\tanh",
    "exp": r"\exp",
    "log": r"\log",
    "sin": r"\sin",
    "cos": r"\cos",
    "sinh": r"\sinh",
    "cosh": r"\cosh",
}
_BINARY_FUN = {
    ca.OP_FMIN: "min",
    ca.OP_FMAX: "max",
    ca.OP_ATAN2: "atan2",
    ca.OP_HYPOT: "hypot",
    ca.OP_COPYSIGN: "copysign",
}
_COMPARE = {
    ca.OP_LT: "<",
    ca.OP_LE: "<=",
    ca.OP_EQ: "==",
    ca.OP_NE: "!=",
    ca.OP_AND: "&&",
    ca.OP_OR: "||",
}
_LATEX_COMPARE = {"<": "<", "<=": r"\le", "==": "=", "!=": r"\ne", "&&": r"\wedge", "||": r"\vee"}


def render(items: list[tuple[str, ca.SX]], *, latex: bool = False) -> str:
    """Text (or LaTeX) of named scalar expressions, with shared subexpressions as temporaries.

    Parameters
    ----------
    items : list of (name, casadi.SX)
        Scalar expressions to print, in order.
    latex : bool
        LaTeX ``align*`` body instead of plain text.
    """
    names = [n for n, _ in items]
    exprs = [ca.SX(e) for _, e in items]
    if exprs:  # merge identical subexpressions built separately, so they print once
        merged = ca.cse(ca.vertcat(*exprs))
        exprs = [merged[i] for i in range(len(exprs))]
    syms = ca.symvar(ca.vertcat(*exprs)) if exprs else []
    f = ca.Function("render", syms, exprs)
    # node ids per instruction; work slots are reused by CasADi, so map slot -> current node
    slot: dict[int, int] = {}
    uses: dict[int, int] = {}
    ops: list[tuple[int, list[int]]] = []  # node -> (op, operand nodes)
    consts: dict[int, float] = {}
    inputs: dict[int, int] = {}
    outputs: list[tuple[int, int]] = []
    for k in range(f.n_instructions()):
        op = f.instruction_id(k)
        arg, res = f.instruction_input(k), f.instruction_output(k)
        if op == ca.OP_OUTPUT:
            node = slot[arg[0]]
            outputs.append((res[0], node))
            uses[node] = uses.get(node, 0) + 2  # an output is always named
            continue
        node = len(ops)
        if op == ca.OP_INPUT:
            inputs[node] = arg[0]
            ops.append((op, []))
        elif op == ca.OP_CONST:
            consts[node] = f.instruction_constant(k)
            ops.append((op, []))
        else:
            operands = [slot[a] for a in arg]
            for o in operands:
                uses[o] = uses.get(o, 0) + 1
            ops.append((op, operands))
        slot[res[0]] = node
    sym_names = [s.name() for s in syms]

    def sym_text(i: int) -> str:
        return latex_symbol(sym_names[i]) if latex else sym_names[i]

    temps: dict[int, str] = {}
    lines: list[str] = []

    def paren(text: str, prec: int, need: int) -> str:
        if prec >= need:
            return text
        return rf"\left({text}\right)" if latex else f"({text})"

    def expr(node: int) -> tuple[str, int]:
        if node in temps:
            return temps[node], _PREC_ATOM
        op, a = ops[node]
        if op == ca.OP_INPUT:
            return sym_text(inputs[node]), _PREC_ATOM
        if op == ca.OP_CONST:
            value = consts[node]
            text = _number(abs(value), latex)
            return (("-" + text), _PREC_UNARY) if value < 0 else (text, _PREC_ATOM)
        r = [expr(x) for x in a]
        if op in (ca.OP_ADD, ca.OP_SUB):
            sign = " + " if op == ca.OP_ADD else " - "
            rhs = paren(r[1][0], r[1][1], _PREC_ADD + (op == ca.OP_SUB))
            if r[1][1] == _PREC_UNARY and r[1][0].startswith("-"):  # a + -b, a - -b
                rhs, sign = r[1][0][1:], (" - " if op == ca.OP_ADD else " + ")
            return paren(r[0][0], r[0][1], _PREC_ADD) + sign + rhs, _PREC_ADD
        if op == ca.OP_MUL:
            mid = r" \, " if latex else "*"
            return paren(r[0][0], r[0][1], _PREC_MUL) + mid + paren(
                r[1][0], r[1][1], _PREC_MUL
            ), _PREC_MUL
        if op == ca.OP_DIV:
            if latex:
                return rf"\frac{{{r[0][0]}}}{{{r[1][0]}}}", _PREC_ATOM
            return paren(r[0][0], r[0][1], _PREC_MUL) + "/" + paren(
                r[1][0], r[1][1], _PREC_MUL + 1
            ), _PREC_MUL
        if op == ca.OP_INV:
            return (
                (rf"\frac{{1}}{{{r[0][0]}}}", _PREC_ATOM)
                if latex
                else ("1/" + paren(r[0][0], r[0][1], _PREC_MUL + 1), _PREC_MUL)
            )
        if op == ca.OP_NEG:
            return "-" + paren(r[0][0], r[0][1], _PREC_POW), _PREC_UNARY
        if op == ca.OP_TWICE:
            return "2" + (" " if latex else "*") + paren(r[0][0], r[0][1], _PREC_MUL + 1), _PREC_MUL
        if op == ca.OP_SQ:
            base = paren(r[0][0], r[0][1], _PREC_ATOM)
            return (base + "^{2}" if latex else base + "^2"), _PREC_POW
        if op in (ca.OP_POW, ca.OP_CONSTPOW):
            base = paren(r[0][0], r[0][1], _PREC_ATOM)
            return (
                base + "^{" + r[1][0] + "}"
                if latex
                else base + "^" + paren(r[1][0], r[1][1], _PREC_ATOM)
            ), _PREC_POW
        if op == ca.OP_SQRT and latex:
            return rf"\sqrt{{{r[0][0]}}}", _PREC_ATOM
        if op in _UNARY:
            name = _UNARY[op]
            if latex:
                name = _LATEX_UNARY.get(name, r"\operatorname{" + name + "}")
                return rf"{name}\left({r[0][0]}\right)", _PREC_ATOM
            return f"{name}({r[0][0]})", _PREC_ATOM
        if op in _BINARY_FUN:
            name = _BINARY_FUN[op]
            name = r"\operatorname{" + name + "}" if latex else name
            open_, close = (r"\left(", r"\right)") if latex else ("(", ")")
            return f"{name}{open_}{r[0][0]}, {r[1][0]}{close}", _PREC_ATOM
        if op in _COMPARE:
            sym = _LATEX_COMPARE[_COMPARE[op]] if latex else _COMPARE[op]
            return paren(r[0][0], r[0][1], _PREC_ADD) + f" {sym} " + paren(
                r[1][0], r[1][1], _PREC_ADD
            ), _PREC_ADD - 1
        if op == ca.OP_NOT:
            return ((r"\neg " if latex else "!") + paren(r[0][0], r[0][1], _PREC_ATOM)), _PREC_UNARY
        if op == ca.OP_IF_ELSE_ZERO:
            if latex:
                return (
                    rf"\left[{r[0][0]}\right] {paren(r[1][0], r[1][1], _PREC_MUL + 1)}",
                    _PREC_MUL,
                )
            return f"if_else_zero({r[0][0]}, {r[1][0]})", _PREC_ATOM
        if op == ca.OP_ASSIGN:
            return r[0]
        raise ValueError(f"cannot render CasADi operation {op}")

    counter = 0
    for node, (op, _) in enumerate(ops):
        if op in (ca.OP_INPUT, ca.OP_CONST) or uses.get(node, 0) < 2:
            continue
        if any(node == n for _, n in outputs) and uses[node] == 2:
            continue
        counter += 1
        name = f"w_{{{counter}}}" if latex else f"w{counter}"
        text, _ = expr(node)
        lines.append(rf"{name} &= {text} \\" if latex else f"{name} = {text}")
        temps[node] = name
    for index, node in outputs:
        label = names[index]
        if latex:
            label = latex_symbol(label) if not label.startswith("\\") else label
            lines.append(rf"{label} &= {expr(node)[0]} \\")
        else:
            lines.append(f"{label} = {expr(node)[0]}")
    return "\n".join(lines) + "\n"
