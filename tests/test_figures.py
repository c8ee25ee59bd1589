"""Figures people read (issue 10, point 8): units, legends off the curves, readable ticks."""

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from matplotlib.collections import PatchCollection  # noqa: E402
from matplotlib.colors import to_rgba  # noqa: E402

from ehopt.plotting import plot_tracking  # noqa: E402
from ehopt.report import _replay_figure, partition_figure  # noqa: E402
from ehopt.results import SimulationResult  # noqa: E402

PROOFS = Path(__file__).resolve().parents[1] / "proofs"


def _result(error_amplitude: float) -> SimulationResult:
    t = np.linspace(0, 2, 201)
    x1d = 0.015 * np.sin(2 * np.pi * t)
    err = error_amplitude * np.sin(6 * t)
    outputs = np.column_stack([x1d, err, np.zeros_like(t)])
    states = np.column_stack([x1d + err])
    return SimulationResult("ok", "completed", t, states, outputs, ("y",), ("x1d", "error", "u"),
                            {"max_abs_error_m": float(np.max(np.abs(err)))},
                            {"controller": "c", "scenario": "s"})


def _no_overlap(labels) -> bool:
    boxes = [lab.get_window_extent() for lab in labels if lab.get_text()]
    return all(not a.overlaps(b) for k, a in enumerate(boxes) for b in boxes[k + 1:])


@pytest.mark.parametrize("amplitude,unit", [(7e-6, "[um]"), (3e-3, "[mm]")])
def test_tracking_error_unit_and_legend_above_the_curves(amplitude, unit):
    fig = plot_tracking(_result(amplitude))
    fig.canvas.draw()
    ax1, ax2 = fig.axes
    assert unit in ax2.get_ylabel()
    legend = ax1.get_legend().get_window_extent()
    assert legend.y0 >= ax1.get_window_extent().y1 - 1  # above the axes, on no curve
    plt.close(fig)


@pytest.fixture(scope="module")
def refuted():
    from ehopt.verify.check import verify_claim

    return verify_claim(PROOFS / "combined-paper.toml", "sound")


@pytest.fixture(scope="module")
def certified():
    from ehopt.verify.check import verify_claim

    return verify_claim(PROOFS / "combined-corrected.toml", "sound")


def test_partition_colours_are_the_legend_and_ticks_are_readable(certified, refuted):
    for res in (certified, refuted):
        fig = partition_figure(res.problem, res.leaves, res.counterexample)
        fig.canvas.draw()
        ax = fig.axes[0]
        legend = {to_rgba(h.get_facecolor()) for h in ax.get_legend().get_patches()}
        for coll in ax.collections:
            assert isinstance(coll, PatchCollection)
            for colour in coll.get_facecolors():
                assert tuple(colour) in legend and colour[3] == 1.0  # opaque: no blends
        assert "[" in ax.get_xlabel() and "[" in ax.get_ylabel()  # units
        for axis in (ax.xaxis, ax.yaxis):
            assert _no_overlap(axis.get_ticklabels())
            assert axis.get_offset_text().get_text() == ""
        names = [t.get_text() for t in ax.get_legend().get_texts()]
        assert any(n.startswith("proven") for n in names)
        if res is refuted:
            assert "counterexample" in names
        else:
            assert any(n.startswith("excluded") for n in names)
        plt.close(fig)


def test_replay_has_no_offset_notation(refuted):
    fig = _replay_figure(refuted.counterexample)
    fig.canvas.draw()
    ax = fig.axes[0]
    for axis in (ax.xaxis, ax.yaxis):
        assert axis.get_offset_text().get_text() == ""
        assert _no_overlap(axis.get_ticklabels())
        labels = [t.get_text() for t in axis.get_ticklabels() if t.get_text()]
        assert len(set(labels)) == len(labels)  # no two ticks read the same
    assert "V(0) = " in ax.get_ylabel()
    plt.close(fig)
