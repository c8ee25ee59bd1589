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


COMPARE = "compare-1mm-bench_tune_robust.json"
"""``python benchmarks/bench_tune.py --robust --laws rbfsmeso-corrected --bounds 1e-3
--compare-only``: the nominal-tuned and PID rows on the same 1000 plants."""


def _compare(gains):
    data = json.loads((ROOT / "docs" / "runs" / "issue13" / COMPARE).read_text())
    return data["laws"]["rbfsmeso-corrected"]["table"][gains]


@pytest.mark.parametrize("gains", ["nominal-tuned", "pid"])
def test_comparison_rows_are_the_record(gains):
    rec = _compare(gains)
    readme = (ROOT / "README.md").read_text().splitlines()
    # the robustness table's row (the reproduction table has a "| pid |" row too)
    line = next(x for x in readme if x.startswith(f"| {gains} |") and " / " in x)
    cells = [c.strip() for c in line.strip().strip("|").split("|")][1:]
    for cell, key in zip(cells[:4], ("median_m", "p95_m", "p99_m", "max_m")):
        for part, scen in zip(cell.split(" / "), SCENARIOS):
            _same(part, 1e3 * rec[scen][key])
    for part, scen in zip(cells[4].split(" / "), SCENARIOS):
        assert int(part) == rec[scen]["failed"]
    for part, scen in zip(cells[5].split(" / "), SCENARIOS):
        _same(part, rec[scen]["activity_median_V_s"])
    for part, scen in zip(cells[6].split(" / "), SCENARIOS):
        _same(part, 1e3 * rec[scen]["nominal_max_abs_error_m"])
    text = (ROOT / "docs" / "results.md").read_text()
    for scen in SCENARIOS:
        # the comparison table's row (gains, scenario, eight figures), the last of its shape
        rows = [[c.strip() for c in x.strip().strip("|").split("|")] for x in text.splitlines()
                if x.startswith(f"| {gains} | {scen} |")]
        cells = [c for c in rows if len(c) == 10][-1][2:]  # the last such table
        r = rec[scen]
        for cell, key in zip(cells[:4], ("median_m", "p95_m", "p99_m", "max_m")):
            _same(cell, 1e3 * r[key])
        assert int(cells[4]) == r["failed"]
        _same(cells[5], r["activity_median_V_s"])
        _same(cells[6], 1e3 * r["nominal_max_abs_error_m"])
        _same(cells[7], r["nominal_activity_V_s"])
