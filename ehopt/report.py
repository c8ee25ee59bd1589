"""The stability-certificate report (``ehopt report``): Markdown and a self-contained HTML page.

For every claim: its statement and outcome, the reduction checks of its system, the branch-and-
bound figures, a counterexample with its replay where refuted, and two plots: the condition
(V' or V' + cV - d) over a 2-D slice of the box, and the proven / excluded / open partition of the
box projected on the same two variables. Then the certified bounds on |e1| beside the simulated
maximum errors, and the reproduction table of ``ehopt reproduce``.
"""

from __future__ import annotations

import base64
import html
import io
import json
from pathlib import Path

import numpy as np

from .records import atomic_write_text

__all__ = ["write_report", "slice_figure", "partition_figure"]


def _png(fig) -> bytes:
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    return buf.getvalue()


def _axes(problem) -> tuple[int, int]:
    """The two variables to plot: the two widest states, else a state and the widest input."""
    width = problem.hi - problem.lo
    order = [i for i in np.argsort(-width) if width[i] > 0]
    states = [i for i in order if i < problem.n_states]
    inputs = [i for i in order if i >= problem.n_states]
    pick = (states + inputs)[:2]
    while len(pick) < 2:
        pick.append(pick[0] if pick else 0)
    return pick[0], pick[1]


def _signed_log(c: np.ndarray) -> np.ndarray:
    finite = np.abs(c[np.isfinite(c)])
    ref = np.percentile(finite[finite > 0], 5) if np.any(finite > 0) else 1.0
    return np.sign(c) * np.log10(1 + np.abs(c) / ref)


UNITS = {
    "e1": "m",
    "e2": "m/s",
    "s1": "m/s",
    "s2": "N",
    "e3": "N",
    "d1_tilde": "m/s^2",
    "d2": "N/s",
    "delta": "N/s",
    "eps_f": "N/s",
    "eps_g": "N/(s V)",
    "w": "N/s",
    "u": "V",
}
"""Units of the controller systems' error coordinates and inputs (see ehopt/verify/systems.py);
weight errors: W_f N/s, W_g N/(s V). Variables of linear/expression claims have none."""


def axis_label(name: str) -> str:
    """``s2 [N]`` for a known variable, the bare name otherwise."""
    unit = UNITS.get(name)
    if unit is None and name.lower().startswith(("wf", "w_f")):
        unit = "N/s"
    elif unit is None and name.lower().startswith(("wg", "w_g")):
        unit = "N/(s V)"
    return f"{name} [{unit}]" if unit else name


def _tidy_axes(ax) -> None:
    """At most 5 ticks per axis, compact labels without offset or multiplier text."""
    from matplotlib.ticker import FuncFormatter, MaxNLocator

    for axis in (ax.xaxis, ax.yaxis):
        axis.set_major_locator(MaxNLocator(nbins=5))
        axis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:.3g}"))


def slice_figure(problem, zoom: bool = False, n: int = 160, through=None):
    """The claim's condition over a 2-D slice; zero contour dashed, neighbourhood in green.

    The slice passes through ``through`` (a point z, e.g. a counterexample) or the box centre.
    """
    import matplotlib.pyplot as plt

    i, j = _axes(problem)
    lo, hi = problem.lo.copy(), problem.hi.copy()
    centre = 0.5 * (lo + hi) if through is None else np.asarray(through, dtype=float)
    if zoom and problem.level > 0:
        # 20 times the neighbourhood's extent along each axis, from its curvature at the centre
        import casadi as ca

        hess = ca.Function(
            "h", [problem.z], [ca.diag(ca.hessian(problem.neighbourhood, problem.z)[0])]
        )
        curv = np.asarray(hess(centre)).ravel()
        for k in (i, j):
            r = 20 * np.sqrt(2 * problem.level / curv[k]) if curv[k] > 0 else np.inf
            lo[k], hi[k] = max(lo[k], centre[k] - r), min(hi[k], centre[k] + r)
    a = np.linspace(lo[i], hi[i], n)
    b = np.linspace(lo[j], hi[j], n)
    A, Bm = np.meshgrid(a, b)
    Z = np.repeat(centre[:, None], n * n, axis=1)
    Z[i] = A.ravel()
    Z[j] = Bm.ravel()
    cond, neigh = (np.asarray(v).ravel() for v in problem.check.map(n * n)(Z))
    C = cond.reshape(n, n)
    fig, ax = plt.subplots(figsize=(5.2, 4.2))
    pc = ax.pcolormesh(
        A,
        Bm,
        _signed_log(C),
        cmap="RdBu_r",
        shading="auto",
        vmin=-np.nanmax(np.abs(_signed_log(C))),
        vmax=np.nanmax(np.abs(_signed_log(C))),
    )
    fig.colorbar(pc, ax=ax, label="sign(c) log10(1 + |c|/c0)")
    if np.nanmin(C) < 0 < np.nanmax(C):
        ax.contour(A, Bm, C, levels=[0.0], colors="k", linewidths=1.0, linestyles="--")
    if problem.strict and problem.level > 0:
        N = neigh.reshape(n, n)
        if np.nanmin(N) <= problem.level <= np.nanmax(N):
            ax.contour(A, Bm, N, levels=[problem.level], colors="g", linewidths=1.2)
    ax.set_xlabel(axis_label(problem.names[i]))
    ax.set_ylabel(axis_label(problem.names[j]) if j != i else "")
    _tidy_axes(ax)
    if through is not None:
        ax.plot(centre[i], centre[j], "k*", ms=12)
    ax.set_title(
        ("zoom: " if zoom else "")
        + "condition (red > 0 violates)"
        + (" (through the counterexample)" if through is not None else ""),
        fontsize=9,
    )
    fig.tight_layout()
    return fig


def partition_figure(problem, leaves: dict, counterexample: dict | None = None):
    """Boxes proven (green), excluded (blue) and left open (red), projected on two variables.

    Boxes are opaque and drawn in that order, so the small excluded neighbourhood and the open
    boxes stay visible on top and every colour on the plot is one of the legend's (translucent
    boxes blend into colours no legend explains). Boxes narrower than 1 % of an axis are drawn
    that wide. A refuted claim's counterexample is marked with a star.
    """
    import matplotlib.pyplot as plt
    from matplotlib.collections import PatchCollection
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch, Rectangle

    i, j = _axes(problem)
    fig, ax = plt.subplots(figsize=(5.2, 4.4))
    colours = {"proven": "#2ca02c", "excluded": "#1f77b4", "open": "#d62728"}
    lo_j, hi_j = problem.lo[j], problem.hi[j]
    hi_j = hi_j if hi_j > lo_j else lo_j + 1
    span_i, span_j = problem.hi[i] - problem.lo[i], hi_j - lo_j
    # An input the condition is monotone in is collapsed to its worst face before a box is
    # proven (verify/bnb.py), so leaves are flat in it although they hold over its whole range:
    # with an input on the vertical axis (claims with one state) boxes are drawn across it.
    across_j = j >= problem.n_states
    handles = []
    for kind, colour in colours.items():
        if kind not in leaves:
            continue
        lo, hi = leaves[kind]
        rects = []
        for k in range(lo.shape[1]):
            w = max(hi[i, k] - lo[i, k], 0.01 * span_i)
            cx = 0.5 * (lo[i, k] + hi[i, k])
            if across_j:
                cy, h = 0.5 * (lo_j + hi_j), span_j
            else:
                h = max(hi[j, k] - lo[j, k], 0.01 * span_j)
                cy = 0.5 * (lo[j, k] + hi[j, k])
            rects.append(Rectangle((cx - w / 2, cy - h / 2), w, h))
        ax.add_collection(PatchCollection(rects, facecolor=colour, edgecolor="none"))
        handles.append(Patch(color=colour, label=f"{kind} ({lo.shape[1]})"))
    if counterexample and "point" in counterexample:
        pt = counterexample["point"]
        xi, yj = pt.get(problem.names[i]), pt.get(problem.names[j])
        if xi is not None and yj is not None:
            ax.plot(xi, yj, marker="*", color="k", mec="w", ms=16, ls="none", clip_on=False,
                    zorder=5)
            handles.append(Line2D([], [], marker="*", color="k", ms=10, ls="none",
                                  label="counterexample"))
    handles.append(Patch(facecolor="white", edgecolor="0.4",
                         label="none drawn"))
    ax.set_xlim(problem.lo[i], problem.hi[i])
    ax.set_ylim(lo_j, hi_j)
    ax.set_xlabel(axis_label(problem.names[i]))
    ax.set_ylabel((axis_label(problem.names[j]) + (" (input: boxes drawn across)"
                                                    if across_j else "")) if j != i else "")
    _tidy_axes(ax)
    ax.legend(handles=handles, loc="lower left", bbox_to_anchor=(0.0, 1.0), ncol=3,
              fontsize=8, frameon=False, borderaxespad=0.2)
    fig.suptitle("partition of the box, projected (boxes sampled; white: none drawn)",
                 fontsize=9)
    fig.tight_layout()
    return fig


def _replay_figure(cex: dict):
    import matplotlib.pyplot as plt

    rep = cex["replay"]
    fig, ax = plt.subplots(figsize=(5.2, 3.2))
    V = np.asarray(rep["V"], dtype=float)
    v0 = float(V[0]) if V.size else 0.0
    # V changes by parts in 1e8 of its size along a short replay: plot the change, and say from
    # what, instead of matplotlib's offset notation (or tick labels that all read the same)
    ax.plot(rep["t"], V - v0, "r", label="V - V(0) along the replay")
    if "claimed_envelope" in rep:
        ax.plot(rep["t"], np.asarray(rep["claimed_envelope"], dtype=float) - v0, "k--",
                label="claimed bound - V(0)")
    ax.set_xlabel("t [s]")
    ax.set_ylabel(f"V - V(0),  V(0) = {v0:.7g}", fontsize=8)
    _tidy_axes(ax)
    ax.legend(loc="best")
    ax.set_title("replay from the counterexample (inputs held)")
    fig.tight_layout()
    return fig


def _claim_section(result, images: dict, md: list, page: list) -> None:
    p = result.problem
    c = result.claim
    st = result.stats
    items = [
        f"statement: {p.statement if p else '-'}",
        f"outcome: {result.message}",
        f"claim hash: {c.hash}; expected: {c.expect or 'certified'}",
    ]
    if p is not None:
        for key, chk in p.system.checks.items():
            items.append(f"check {key}: {json.dumps(chk, default=str)}")
        if p.eliminated:
            info = {
                k: v
                for k, v in p.eliminated.items()
                if k not in ("counterexample", "counterexample_values")
            }
            items.append(f"eliminated: {json.dumps(info, default=str)[:400]}")
    if "boxes_processed" in st:
        items.append(
            f"boxes: {st['boxes_processed']} processed, {st['boxes_proven']} proven, "
            f"{st['boxes_excluded']} excluded, {st['remaining_boxes']} open "
            f"({100 * st['remaining_volume_fraction']:.3g} % of the volume); "
            f"{st.get('boxes_per_s') or 0:.0f} boxes/s; wall {st['wall_s']:.3g} s"
        )
    if result.counterexample:
        cex = result.counterexample
        items.append(
            f"counterexample: {json.dumps(cex['point'])}; V = {cex['V']:.6g}, "
            f"V' = {cex['Vdot']:.6g}; the replay violates the claim: "
            f"{cex['replay']['violates_claim']}"
        )
    md += [f"### {c.name}: {result.status}", "", c.description, ""]
    md += [f"- {line}" for line in items] + [""]
    page.append(
        f"<h3 id='{html.escape(c.name)}'>{html.escape(c.name)}: "
        f"<span class='{result.status}'>{result.status}</span></h3>"
    )
    page.append(f"<p>{html.escape(c.description)}</p>")
    page.append("<ul>" + "".join(f"<li>{html.escape(line)}</li>" for line in items) + "</ul>")
    imgs = []
    if p is not None:
        through = None
        if result.counterexample and not p.eliminated.get("failed"):
            point = result.counterexample["point"]
            through = [point[name] for name in p.names]
        imgs.append(slice_figure(p, through=through))
        if p.strict and p.level > 0:
            imgs.append(slice_figure(p, zoom=True, through=through))
        if result.leaves:
            imgs.append(partition_figure(p, result.leaves, result.counterexample))
    if result.counterexample:
        imgs.append(_replay_figure(result.counterexample))
    for k, fig in enumerate(imgs):
        data = base64.b64encode(_png(fig)).decode()
        images[f"{c.name}_{k}"] = data
        page.append(
            f"<img alt='{html.escape(c.name)} plot {k}' src='data:image/png;base64,{data}'>"
        )


def write_report(
    out: Path,
    results: list,
    reproduction=None,
    e1_rows: list | None = None,
    figures: list | None = None,
) -> list:
    """Write ``report.md`` and ``report.html`` (self-contained) into ``out``; return the paths.

    ``figures`` are PNG files (the reproduction's Figs. 5-10) embedded in the HTML page and
    linked from the Markdown.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    md = [
        "# ehopt stability-certificate report",
        "",
        "Generated by `ehopt report`. Certified claims were proven by sound interval "
        "branch-and-bound (outward rounding, every box closed); refuted ones carry a point "
        "that violates them in floating point.",
        "",
        "| claim | status | expected | boxes | wall [s] | description |",
        "|---|---|---|---|---|---|",
    ]
    for r in results:
        md.append(
            f"| {r.claim.name} | {r.status} | {r.claim.expect or 'certified'} | "
            f"{r.stats.get('boxes_processed', '-')} | {r.stats.get('wall_s', 0):.3g} | "
            f"{r.claim.description} |"
        )
    md.append("")
    if e1_rows:
        md += [
            "## Certified bounds on the tracking error",
            "",
            "| scenario | claim | certified ultimate bound on abs(e1) [mm] | simulated max abs(e1) "
            "[mm] (law) |",
            "|---|---|---|---|",
        ]
        if any(row.get("shortened") for row in e1_rows):
            md += ["The simulated maxima come from a **shortened** reproduction "
                   "(`--duration`): they do not cover the loads of the full scenarios.", ""]
        for row in e1_rows:
            sims = (", ".join(f"{1e3 * v:.4g} ({k})" for k, v in row["simulated"].items())
                    or "- (the claim's own gains or plant; a tune's figures: its tuning.json)")
            md.append(
                f"| {row['scenario']} | {row['claim']} | {1e3 * row['bound_m']:.4g} | {sims} |"
            )
        md.append("")
    table = md.copy()
    page = [
        "<!DOCTYPE html><html><head><meta charset='utf-8'><title>ehopt report</title>",
        "<style>body{font-family:sans-serif;max-width:1100px;margin:auto}"
        "table{border-collapse:collapse}td,th{border:1px solid #ccc;padding:3px 6px}"
        ".certified{color:#2ca02c}.refuted{color:#d62728}.undecided{color:#ff7f0e}"
        "img{max-width:49%;margin:2px}figure{display:inline-block;width:49%;margin:0}"
        "figure img{max-width:100%}figcaption{font-size:small;text-align:center}"
        "</style></head><body>",
    ]
    page.append(_md_table_html(table))
    md += ["## Claims", ""]
    page.append("<h2>Claims</h2>")
    images: dict = {}
    for r in results:
        _claim_section(r, images, md, page)
    if reproduction is not None:
        section = []
        if reproduction.shortened:
            section += ["**Shortened run** (`--duration` below the scenarios' 20 s): not "
                        "comparable with the paper's figures, which are left out.", ""]
        section += reproduction.table_markdown().splitlines()
        md += ["## Reproduction of the paper's results", "", *section, ""]
        page.append("<h2>Reproduction of the paper's results</h2>")
        page.append(_md_table_html(section))
    pngs = [Path(f) for f in (figures or []) if str(f).endswith(".png")]
    if pngs:
        md += ["## Figures (Figs. 5-10 of the paper, reproduced)", ""]
        md += [f"![{f.stem}]({f.name})" for f in pngs] + [""]
        page.append("<h2>Figures (Figs. 5-10 of the paper, reproduced)</h2><div class='figs'>")
        for f in pngs:
            data = base64.b64encode(f.read_bytes()).decode()
            page.append(
                f"<figure><img alt='{html.escape(f.stem)}' src='data:image/png;base64,{data}'>"
                f"<figcaption>{html.escape(f.stem)}</figcaption></figure>"
            )
        page.append("</div>")
    prov = getattr(reproduction, "provenance", None) or {}
    if prov:
        made = (f"Made by `{prov.get('command', '')}` with ehopt "
                f"{prov.get('versions', {}).get('ehopt', '?')}, CasADi "
                f"{prov.get('versions', {}).get('casadi', '?')} on "
                f"{prov.get('created_utc', '?')}.")
        md += ["", made]
        page.append(f"<p>{_inline(made)}</p>")
    page.append("</body></html>")
    md_path, html_path = out / "report.md", out / "report.html"
    atomic_write_text(md_path, "\n".join(md) + "\n")
    atomic_write_text(html_path, "\n".join(page) + "\n")
    return [md_path, html_path]


def _inline(text: str) -> str:
    """Escaped text with Markdown's **bold** and `code` as HTML."""
    import re

    out = html.escape(text)
    out = re.sub(r"\*\*(.+?)\*\*", r"<b>\1</b>", out)
    return re.sub(r"`(.+?)`", r"<code>\1</code>", out)


def _md_table_html(lines: list[str]) -> str:
    """Markdown lines -> HTML: tables become <table>, headings <h1>/<h2>, the rest <p>."""
    out, rows = [], []

    def flush():
        if rows:
            head, body = rows[0], [r for r in rows[2:]]
            out.append(
                "<table><tr>"
                + "".join(f"<th>{html.escape(c)}</th>" for c in head)
                + "</tr>"
                + "".join(
                    "<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in r) + "</tr>"
                    for r in body
                )
                + "</table>"
            )
            rows.clear()

    for line in lines:
        if line.startswith("|"):
            rows.append([c.strip() for c in line.strip().strip("|").split("|")])
            continue
        flush()
        if line.startswith("## "):
            out.append(f"<h2>{html.escape(line[3:])}</h2>")
        elif line.startswith("# "):
            out.append(f"<h1>{html.escape(line[2:])}</h1>")
        elif line.strip():
            out.append(f"<p>{_inline(line)}</p>")
    flush()
    return "\n".join(out)
