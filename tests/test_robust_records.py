"""Issue 13 point 7: the robust rows of the README's robustness table (the nominal plant's
column too) and of docs/results.md come from the run records committed in docs/runs/issue13
(each tune's own validation on 1000 unseen plants), at their printed precision."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
RECORDS = {"corrected 2 mm": "corrected-2mm-corners-tuning.json",
           "adaptive 1 mm": "adaptive-1mm-corners-tuning.json"}
RESULTS_ROWS = {"corrected 2 mm": "corrected, robust 2 mm",
                "adaptive 1 mm": "adaptive, robust 1 mm"}
SCENARIOS = ("low-speed", "high-speed")


def _record(name):
    data = json.loads((ROOT / "docs" / "runs" / "issue13" / RECORDS[name]).read_text())
    v = data["validation"]
    assert data["feasible"] and v["n"] == 1000 and v["violations"] == 0
    return v["scenarios"]


def _same(printed: str, value: float):
    """``printed`` is ``value`` rounded to the digits shown."""
    decimals = len(printed.split(".")[1]) if "." in printed else 0
    assert float(printed) == pytest.approx(round(value, decimals), abs=0.5 * 10**-decimals), \
        (printed, value)


def _cells(text: str, label: str) -> list[str]:
    line = next(x for x in text.splitlines() if x.startswith(f"| {label} |"))
    return [c.strip() for c in line.strip().strip("|").split("|")][1:]


@pytest.mark.parametrize("name", sorted(RECORDS))
def test_readme_robust_rows_are_the_records(name):
    rec = _record(name)
    cells = _cells((ROOT / "README.md").read_text(), name)
    assert len(cells) == 7
    for cell, key in zip(cells[:4], ("median", "p95", "p99", "max")):
        for part, scen in zip(cell.split(" / "), SCENARIOS):
            _same(part, 1e3 * rec[scen]["quantiles"]["max_abs_error_m"][key])
    for part, scen in zip(cells[4].split(" / "), SCENARIOS):
        assert int(part) == rec[scen]["failed"]
    for part, scen in zip(cells[5].split(" / "), SCENARIOS):
        _same(part, rec[scen]["quantiles"]["rms_du_dt"]["median"])
    for part, scen in zip(cells[6].split(" / "), SCENARIOS):  # the price on the nominal plant
        _same(part, 1e3 * rec[scen]["nominal"]["max_abs_error_m"])


@pytest.mark.parametrize("name", sorted(RECORDS))
def test_results_robust_rows_are_the_records(name):
    rec = _record(name)
    text = (ROOT / "docs" / "results.md").read_text()
    for scen in SCENARIOS:
        label = f"{RESULTS_ROWS[name]} | {scen}"
        cells = _cells(text, label)[1:]  # after the scenario cell
        q = rec[scen]["quantiles"]
        for cell, key in zip(cells[:4], ("median", "p95", "p99", "max")):
            _same(cell, 1e3 * q["max_abs_error_m"][key])
        assert int(cells[4]) == rec[scen]["failed"]
        _same(cells[5], q["rms_du_dt"]["median"])
        _same(cells[6], 1e3 * rec[scen]["nominal"]["max_abs_error_m"])
        _same(cells[7], rec[scen]["nominal"]["rms_du_dt"])
