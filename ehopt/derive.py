"""Export of a controller's derivation: text, LaTeX and C (``ehopt derive``).

The closed loop builds every control law on free symbols for the reference and its derivatives
(``x1d, x1d_1, ..., x1d_4``) and substitutes the scenario's expressions of time only afterwards;
the export uses that very law. So the printed alpha-dot shows every dependency explicitly
(``d x1d^(k)/dt = x1d^(k+1)``), the generated C takes the reference as an input, as an embedded
controller would, and everything printed is rendered from the CasADi expressions the simulator
compiles; nothing is transcribed by hand.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import casadi as ca

from .closedloop import ClosedLoop, build_closed_loop
from .controllers.base import ControlLaw, Controller, get_controller
from .errors import InputError
from .export import render
from .records import atomic_write_text

__all__ = ["Derivation", "derive", "FORMATS", "export_derivation"]

FORMATS = ("text", "latex", "c")


@dataclass(frozen=True)
class Derivation:
    """A controller's law built on free symbols, ready to print or generate code from.

    Attributes
    ----------
    controller : Controller
        The controller.
    law : ControlLaw
        Its law in the export context; adaptive laws keep the applied input as the free symbol
        ``inputs["u_applied"]`` (the Lyapunov argument treats it as a signal).
    inputs : dict of str to casadi.SX
        ``t``, ``x`` (y, v, p1, p2), ``xc`` (controller states), ``reference``
        (x1d .. x1d''''), ``nominal`` and ``gains`` (parameter vectors), ``dt`` (for the step),
        ``u_applied``.
    u : casadi.SX
        Valve command saturated at the nominal input limit [V].
    loop : ClosedLoop
        The simulator's closed loop (for the right-hand side).
    """

    controller: Controller
    law: ControlLaw
    inputs: dict
    u: ca.SX
    loop: ClosedLoop

    @property
    def name(self) -> str:
        return self.controller.name.replace("-", "_")

    def closed(self, expr: ca.SX) -> ca.SX:
        """``expr`` with the applied input replaced by the saturated law."""
        return ca.substitute(expr, self.inputs["u_applied"], self.u)

    def law_function(self) -> ca.Function:
        """``<name>_law(t, x, xc, r, nominal, gains) -> (u, xc_dot)`` plus alpha terms if any."""
        i = self.inputs
        outs = [self.u, self.closed(self.law.state_dot)]
        names = ["u", "xc_dot"]
        for key in ("alpha", "alpha_dot", "s1", "s2"):
            if key in self.law.terms:
                outs.append(self.law.terms[key])
                names.append(key)
        return ca.Function(
            f"{self.name}_law",
            [i["t"], i["x"], i["xc"], i["reference"], i["nominal"], i["gains"]],
            outs,
            ["t", "x", "xc", "r", "nominal", "gains"],
            names,
        )

    def step_function(self) -> ca.Function:
        """``<name>_step(dt, t, x, xc, r, nominal, gains) -> (u, xc_next)``, Euler on xc."""
        i = self.inputs
        xc_next = i["xc"] + i["dt"] * self.closed(self.law.state_dot)
        return ca.Function(
            f"{self.name}_step",
            [i["dt"], i["t"], i["x"], i["xc"], i["reference"], i["nominal"], i["gains"]],
            [self.u, xc_next],
            ["dt", "t", "x", "xc", "r", "nominal", "gains"],
            ["u", "xc_next"],
        )

    def sections(self) -> list[tuple[str, list[tuple[str, ca.SX]]]]:
        """Named groups of scalar expressions, in the order of the derivation."""
        T = self.law.terms
        out = []
        step1 = [
            (k, T[k]) for k in ("e1", "e1_dot", "x2d", "x2d_dot", "e2", "s1", "alpha") if k in T
        ]
        if step1:
            out.append(("Step 1: virtual control alpha (eq. 15-19)", step1))
            out.append(
                (
                    "alpha-dot: exact total derivative by automatic differentiation "
                    "(x2' = x3/m - f1 + d1_hat)",
                    [("alpha_dot", T["alpha_dot"])],
                )
            )
            out.append(
                (
                    "Step 2: control law (eq. 26-31)",
                    [(k, T[k]) for k in ("x3", "e3", "s2", "f2_hat", "g_hat") if k in T]
                    + [("u_command", self.law.u), ("u", self.u)],
                )
            )
        else:
            out.append(("Control law", [("u_command", self.law.u), ("u", self.u)]))
        names = self.law.state_names
        dots = [(f"{n}_dot", self.law.state_dot[k]) for k, n in enumerate(names)]
        eso = [d for d in dots if d[0].startswith(("x1_hat", "x2_hat", "d1_hat"))]
        adapt = [d for d in dots if d[0].startswith("w_")]
        rest = [d for d in dots if d not in eso and d not in adapt]
        if eso:
            out.append(("Extended state observer (eq. 13)", eso))
        if adapt:
            out.append(
                ("Adaptive laws, derived from L2 (eq. 37); g weights projected onto >= 0", adapt)
            )
        if rest:
            out.append(("Controller states", rest))
        return out

    def closed_loop_items(self) -> list[tuple[str, ca.SX]]:
        s = self.loop.symbols
        return [(f"{n}_dot", s["xdot"][k]) for k, n in enumerate(self.loop.state_names)]


def derive(controller: str | Controller) -> Derivation:
    """The derivation of a registered controller (name or instance).

    The closed loop already builds the law on free reference symbols (it substitutes the
    scenario's expressions of t only afterwards), so the export reuses that very law.
    """
    ctrl = get_controller(controller) if isinstance(controller, str) else controller
    loop = build_closed_loop(ctrl)
    s = loop.symbols
    law = loop.law
    u_max = s["nominal"]["input_limit"]
    inputs = {
        "t": s["t"],
        "x": s["x_plant"],
        "xc": law.state,
        "reference": ca.vertcat(*s["reference"]),
        "nominal": s["p_nominal"],
        "gains": s["p_gains"],
        "dt": ca.SX.sym("dt"),
        "u_applied": s["u_applied"],
    }
    u = ca.fmin(ca.fmax(law.u, -u_max), u_max)
    return Derivation(controller=ctrl, law=law, inputs=inputs, u=u, loop=loop)


def _text(d: Derivation, latex: bool) -> str:
    blocks = []
    for title, items in d.sections():
        body = render(items, latex=latex)
        if latex:
            blocks.append(
                f"\\section*{{{_tex_escape(title)}}}\n\\begin{{align*}}\n{body}\\end{{align*}}\n"
            )
        else:
            blocks.append(f"## {title}\n{body}")
    title = "Closed-loop right-hand side (truth plant, saturated input, scenario reference)"
    body = render(d.closed_loop_items(), latex=latex)
    if latex:
        blocks.append(
            f"\\section*{{{_tex_escape(title)}}}\n\\begin{{align*}}\n{body}\\end{{align*}}\n"
        )
        head = (
            "\\documentclass{article}\n\\usepackage{amsmath}\n\\usepackage[a3paper,landscape,"
            "margin=1cm]{geometry}\n\\allowdisplaybreaks\n\\begin{document}\n"
            f"\\title{{ehopt derivation: {_tex_escape(d.controller.name)}}}\\maketitle\n"
            "Generated by \\texttt{ehopt derive --format latex} from the CasADi expressions "
            "the simulator compiles. $w_k$ are shared subexpressions; $[c]$ is 1 if $c$ "
            "holds, else 0.\n\n"
        )
        return head + "\n".join(blocks) + "\\end{document}\n"
    blocks.append(f"## {title}\n{body}")
    head = (
        f"# ehopt derivation: {d.controller.name} ({d.controller.summary})\n"
        "# Rendered from the CasADi expressions the simulator compiles; wN are shared "
        "subexpressions.\n\n"
    )
    return head + "\n".join(blocks)


def _tex_escape(text: str) -> str:
    return text.replace("_", r"\_").replace("^", r"\^{}").replace("'", "'")


def _c_sources(d: Derivation) -> tuple[str, str]:
    """C source and header from CasADi's code generator (law and one Euler step)."""
    import tempfile

    stem = f"{d.name}_controller"
    gen = ca.CodeGenerator(f"{stem}.c", {"with_header": True})
    gen.add(d.law_function())
    gen.add(d.step_function())
    with tempfile.TemporaryDirectory() as tmp:
        gen.generate(tmp + os.sep)
        return (Path(tmp, f"{stem}.c").read_text(), Path(tmp, f"{stem}.h").read_text())


def export_derivation(d: Derivation, fmt: str, out: str | os.PathLike | None = None) -> dict:
    """Render or write the derivation.

    Parameters
    ----------
    d : Derivation
        From :func:`derive`.
    fmt : {"text", "latex", "c"}
        Output format.
    out : path, optional
        Folder to write into; without it the text is returned for printing.

    Returns
    -------
    dict
        ``{"text": str}`` when ``out`` is None, else ``{"files": [paths]}``.
    """
    if fmt not in FORMATS:
        raise InputError("format", fmt, f"one of {', '.join(FORMATS)}")
    if fmt == "c":
        source, header = _c_sources(d)
        if out is None:
            return {"text": source}
        folder = Path(out)
        files = [folder / f"{d.name}_controller.c", folder / f"{d.name}_controller.h"]
        atomic_write_text(files[0], source)
        atomic_write_text(files[1], header)
        return {"files": files}
    text = _text(d, latex=(fmt == "latex"))
    if out is None:
        return {"text": text}
    path = Path(out) / f"{d.name}_derivation.{'tex' if fmt == 'latex' else 'txt'}"
    atomic_write_text(path, text)
    return {"files": [path]}
