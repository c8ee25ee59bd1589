"""Every column of every table ehopt writes: one name, documented in docs/outputs.md with a unit."""

import re
from pathlib import Path

import numpy as np
import pytest

from ehopt.closedloop import build_closed_loop
from ehopt.controllers import controller_names
from ehopt.rig.loop import build_sampled_loop
from ehopt.rig.params import VELOCITY_SOURCES

DOC = Path(__file__).resolve().parents[1] / "docs" / "outputs.md"


def _documented(section: str) -> dict[str, str]:
    """``column -> unit`` of the table under the heading containing ``section``."""
    text = DOC.read_text()
    start = text.index(section)
    end = text.find("\n#", start)  # the next heading
    body = text[start: end if end >= 0 else None]
    units = {}
    for line in body.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if line.startswith("|") and len(cells) >= 2 and not set(cells[0]) <= {"-"}:
            units[cells[0].strip("`")] = cells[1]
    units.pop("column", None)
    return units


SIGNALS = _documented("`ehopt simulate --out`")


def _unit(name: str) -> str | None:
    return SIGNALS.get(re.sub(r"_\d+$", "_<k>", name))


def _loops():
    for name in controller_names():
        yield f"{name}/ideal", build_closed_loop(name)
        for order in (0, 1, 2):
            for velocity in VELOCITY_SOURCES:
                yield f"{name}/valve {order}/{velocity}", build_sampled_loop(
                    name, valve_order=order, velocity=velocity)


def test_every_loop_has_unique_documented_columns():
    seen = set()
    for label, loop in _loops():
        cols = ["t", *loop.state_names, *loop.output_names]
        twice = sorted({c for c in cols if cols.count(c) > 1})
        assert not twice, f"{label}: columns {twice} appear twice"
        missing = [c for c in cols if not _unit(c)]
        assert not missing, f"{label}: columns {missing} not documented in docs/outputs.md"
        seen.update(re.sub(r"_\d+$", "_<k>", c) for c in cols)
    # the documentation lists nothing that no loop writes
    assert set(SIGNALS) <= seen, set(SIGNALS) - seen


def test_a_name_twice_is_refused():
    from ehopt.closedloop import check_unique_names

    with pytest.raises(ValueError, match=r"\['spool'\] appear twice"):
        check_unique_names("pid", ("y", "spool"), ("spool",))


def test_rig_run_files_have_unique_documented_columns(tmp_path, capsys):
    from ehopt.cli import main
    from ehopt.results import SimulationResult

    out = tmp_path / "run"
    assert main(["simulate", "--params", "rig", "--duration", "0.05", "--out", str(out)]) == 0
    header = (out / "pid-low-speed.csv").read_text().splitlines()[0].split(",")
    assert len(header) == len(set(header)) and all(_unit(c) for c in header)
    assert header.count("spool") == 1 and "spool" in header[:10]  # the preset's valve: a state
    res = SimulationResult.load_npz(out / "pid-low-speed.npz")
    assert ["t", *res.state_names, *res.output_names] == header
    assert np.isfinite(res["spool"]).all()


def test_montecarlo_and_reproduction_columns_are_documented():
    from ehopt.reproduce import Reproduction
    from ehopt.robust.output import _samples_csv
    from ehopt.robust.spreads import DEFAULT_PARAMETERS, RIG_PARAMETERS
    from ehopt.sim.batch import METRICS

    samples = _documented("`samples.csv`")
    # the header the writer builds, without running anything
    fake = type("R", (), {})()
    fake.spec = type("S", (), {"n": 0})()
    fake.spec.spreads = type("P", (), {"parameters": ("bulk_modulus",)})()
    header = _samples_csv(fake).splitlines()[0].split(",")
    assert header == ["index", "status", *METRICS, "bulk_modulus"]
    assert all(samples.get(c) for c in ["index", "status", *METRICS])
    # parameter columns carry the record's own unit
    from ehopt.params import PlantParams
    from ehopt.rig.params import RigParams

    units = {f.name: f.metadata["unit"] for cls in (PlantParams, RigParams)
             for f in cls.quantity_fields()}
    assert all(units.get(p) for p in DEFAULT_PARAMETERS + RIG_PARAMETERS)

    table = _documented("`reproduction.md`")
    md = Reproduction.table_markdown(type("X", (), {"rows": []})())
    columns = [c.strip() for c in md.splitlines()[0].strip("|").split("|")]
    assert len(columns) == len(set(columns)) and all(table.get(c) for c in columns)


def test_excitation_columns_are_documented(tmp_path):
    import json

    from ehopt.identify.excitation import Design, write_design

    t = np.arange(4) / 1e3
    check = {"stroke_limit": 0.1, "p_low": 1e6, "p_high": 2e7}
    design = Design("multisine", t, np.zeros(4), 1.0, check, True, "ok",
                    {"y": np.zeros(4), "p1": np.full(4, 1e7), "p2": np.full(4, 1e7)})
    write_design(design, tmp_path / "d")
    header = (tmp_path / "d" / "excitation.csv").read_text().splitlines()[0].split(",")
    table = _documented("`excitation.csv`")
    assert header == list(table) == ["t", "u"]
    units = json.loads((tmp_path / "d" / "excitation.json").read_text())["columns"]
    assert units == table  # the JSON's units are the documented ones
