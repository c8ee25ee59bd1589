"""ehopt reproduce: the pipeline in a short mode, and the paper's targets over the full 20 s."""

import json
from pathlib import Path

import pytest

from ehopt.cli import main
from ehopt.reproduce import PAPER_FIGURES, RunSpec, default_runs, error_text, reproduce


def test_short_pipeline_writes_table_json_and_figures(tmp_path, capsys):
    """`ehopt reproduce --duration 0.05 --json`: its JSON on stdout and the files it writes (the
    files, not the figures: 0.05 s suffices); one run for the command and the pipeline behind it."""
    assert main(["reproduce", "--out", str(tmp_path), "--duration", "0.05", "--json"]) == 0
    assert len(json.loads(capsys.readouterr().out)["rows"]) == 6
    names = {p.name for p in tmp_path.iterdir()}
    assert {
        "reproduction.md",
        "reproduction.json",
        "fig5_pid_low-speed.png",
        "fig6_rbfsmeso-corrected_low-speed.png",
        "fig7_eso_low-speed.png",
        "fig8_pid_high-speed.png",
        "fig9_rbfsmeso_high-speed.png",
        "fig10_eso_high-speed.png",
    } <= names
    data = json.loads((tmp_path / "reproduction.json").read_text())
    assert len(data["rows"]) == 6
    assert {r["controller"] for r in data["rows"]} == {"pid", "rbfsmeso", "rbfsmeso-corrected"}
    assert all("halving_rel_change" in r for r in data["rows"])
    md = (tmp_path / "reproduction.md").read_text()
    assert md.count("\n| ") == 7  # header + 6 rows


@pytest.fixture(scope="module")
def full_rows():
    """Full 20-s reproduction rows of PID and the corrected law (no halving, no plots)."""
    runs = [r for r in default_runs() if r.controller != "rbfsmeso"]
    repro = reproduce(None, runs=runs, halving=False, plots=False)
    return {(r["controller"], r["scenario"]): r for r in repro.rows}


DOCS_WITH_THE_TABLE = ("README.md", "docs/results.md")


def _readme_rows(name: str = "README.md") -> dict:
    """The reproduction table of ``name`` (README or docs/results.md): (controller, scenario) ->
    cells (the only table whose third column is an integration method)."""
    text = (Path(__file__).resolve().parents[1] / name).read_text()
    rows = {}
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) >= 8 and cells[2].startswith(("rk4", "cvodes")):
            rows[(cells[0].split(" ")[0], cells[1])] = cells
    return rows


@pytest.mark.parametrize("name", DOCS_WITH_THE_TABLE)
def test_readme_reproduction_table_is_current(full_rows, name):
    """The README's (and docs/results.md's) max-error and ESO columns for PID and the corrected
    law, as `ehopt reproduce` prints them (the paper-faithful rows: the slow test below)."""
    readme = _readme_rows(name)
    assert len(readme) == 6
    for (ctrl, scen), row in full_rows.items():
        cells = readme[(ctrl, scen)]
        assert cells[3] == f"{1e3 * row['max_abs_error_m']:.4g}", (ctrl, scen, cells[3])
        if "eso_step_max_error_N" in row:
            eso = f"{row['eso_step_max_error_N']:.0f} / {row['eso_sine_max_error_N']:.0f}"
            assert cells[7] == eso, (ctrl, scen, cells[7], eso)


@pytest.mark.slow
@pytest.mark.parametrize("name", DOCS_WITH_THE_TABLE)
def test_readme_paper_faithful_rows_are_current(name):
    readme = _readme_rows(name)
    repro = reproduce(None, runs=[RunSpec("rbfsmeso", "rk4", 5e-6)], plots=False)
    for row in repro.rows:
        cells = readme[("rbfsmeso", row["scenario"])]
        assert cells[3] == error_text(row)
        assert cells[6] == f"{100 * row['halving_rel_change']:.2g} % (not converged)"


def test_pid_lands_near_the_paper_and_the_corrected_law_beats_it(full_rows):
    """Full 20 s runs: the calibrated PID within 1.25x of 0.42 / 2.8 mm; the corrected RBFSMESO
    at or below 0.006 / 0.0087 mm, and its ESO below the paper's 50 / 120 / 666 N."""
    rows = full_rows
    for scen in ("low-speed", "high-speed"):
        pid = rows[("pid", scen)]
        ratio = pid["max_abs_error_m"] / PAPER_FIGURES["max_abs_error_m"][("pid", scen)]
        assert 1 / 1.25 <= ratio <= 1.25, (scen, ratio)
        rbf = rows[("rbfsmeso-corrected", scen)]
        assert rbf["max_abs_error_m"] <= PAPER_FIGURES["max_abs_error_m"][("rbfsmeso", scen)]
        assert rbf["status"] == "ok"
    low, high = (
        rows[("rbfsmeso-corrected", "low-speed")],
        rows[("rbfsmeso-corrected", "high-speed")],
    )
    assert low["eso_step_max_error_N"] <= 50 and low["eso_sine_max_error_N"] <= 120
    assert high["eso_sine_max_error_N"] <= 666


def test_paper_faithful_law_with_rk4_at_its_step(tmp_path):
    """The paper's law at 5e-6 s (explicit RK4): at or below the paper, but the maximum error
    still moves under step halving (discrete chattering of atan(K2 s2)). 2 s: the largest error
    falls before 2 s, so it and its halving change are the 4-s run's to the bit (0.00228 mm,
    87 %; 1 s gives 0.00074 mm, 27 %)."""
    repro = reproduce(
        None,
        runs=[RunSpec("rbfsmeso", "rk4", 5e-6)],
        plots=False,
        scenarios=("low-speed",),
        duration=2.0,
    )
    row = repro.rows[0]
    assert row["status"] == "ok"
    assert row["max_abs_error_m"] <= PAPER_FIGURES["max_abs_error_m"][("rbfsmeso", "low-speed")]
    assert row["halving_rel_change"] > 0.05


@pytest.mark.slow
def test_paper_faithful_law_with_cvodes_low_speed():
    repro = reproduce(
        None, runs=default_runs(stiff=True)[1:2], plots=False, scenarios=("low-speed",)
    )
    row = repro.rows[0]
    assert row["status"] == "ok"
    assert row["max_abs_error_m"] <= PAPER_FIGURES["max_abs_error_m"][("rbfsmeso", "low-speed")]



def _main_job_rows():
    """The rows of ``results/reproduction.json`` when the README's first command made it (CI runs
    it before the tests): default runs, 20 s, not shortened; else None."""
    path = Path(__file__).resolve().parents[1] / "results" / "reproduction.json"
    if not path.is_file():
        return None
    data = json.loads(path.read_text())
    prov = data.get("provenance", {})
    default = [{"controller": r.controller, "method": r.method, "dt": r.dt}
               for r in default_runs()]
    if data.get("shortened") or prov.get("duration") is not None or prov.get("runs") != default:
        return None
    return {(r["controller"], r["scenario"]): r for r in data["rows"]}


@pytest.mark.parametrize("name", DOCS_WITH_THE_TABLE)
def test_readme_table_is_the_main_jobs_output(name):
    """Every row of the reproduction table, the paper-faithful ones included (whose 20 s runs at
    5e-6 s are otherwise only checked by the slow test above), against what `ehopt reproduce
    --out results` wrote: in CI that command runs just before the tests, so this guards the
    README's main result at no cost. Elsewhere it needs a results/ folder of the default job."""
    rows = _main_job_rows()
    if rows is None:
        pytest.skip("no results/ of the default `ehopt reproduce --out results` (CI makes it)")
    readme = _readme_rows(name)
    assert set(readme) == set(rows), (set(readme), set(rows))
    for key, row in rows.items():
        cells = readme[key]
        assert cells[3] == error_text(row), (key, cells[3], "results/ is stale or the README is")
        if key[0] == "rbfsmeso":  # the not-converged column, as `ehopt reproduce` prints it
            assert cells[6] == f"{100 * row['halving_rel_change']:.2g} % (not converged)", key
        if "eso_step_max_error_N" in row:
            eso = f"{row['eso_step_max_error_N']:.0f} / {row['eso_sine_max_error_N']:.0f}"
            assert cells[7] == eso, (key, cells[7], eso)
