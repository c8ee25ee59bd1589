"""``ehopt identify`` knows its cost (issue 17 point 8): the estimate before anything is parsed
or compiled, the refusal beyond the budget unless --force (exit 2, one line), the status line
off a terminal (ehopt/identify/cost.py)."""

import io

import numpy as np
import pytest

from ehopt import runplan
from ehopt.cli import main
from ehopt.errors import InputError
from ehopt.identify.cost import PASSES, WINDOW_PASSES, FitStatus, check_logs, file_rows, fit_cost
from ehopt.identify.logs import log_from_arrays


def _columns(n=400, rate=1000.0):
    rng = np.random.default_rng(0)
    t = np.arange(n) / rate
    return {"t": t, "u": 0.5 * np.sin(2 * np.pi * 3 * t), "y": 0.01 * np.sin(2 * np.pi * t),
            "p1": 14e6 + 1e6 * rng.standard_normal(n), "p2": 14e6 + 1e6 * rng.standard_normal(n)}


def _write_csv(path, cols):
    np.savetxt(path, np.column_stack(list(cols.values())), delimiter=",",
               header=",".join(cols), comments="", fmt="%.12g")
    return path


@pytest.fixture
def no_work(monkeypatch):
    """Nothing may be parsed (for the huge file) or compiled before the estimate."""
    import ehopt.identify.excitation as excitation
    import ehopt.identify.problem as problem

    def never(*a, **k):
        raise AssertionError("work started before the estimate")

    monkeypatch.setattr(problem, "compile_functions", never)
    monkeypatch.setattr(excitation, "design_input", never)
    return never


def _one_line(capsys):
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert out == "" and len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def test_a_huge_log_is_refused_before_it_is_read(tmp_path, capsys, monkeypatch, no_work):
    import ehopt.identify.logs as logs

    monkeypatch.setattr(logs, "load_log", no_work)
    huge = tmp_path / "huge.csv"
    huge.write_bytes(b"t,u,y,p1,p2\n" + b"0,0,0,0,0\n" * 500_000)  # 5 MB, never parsed
    out = tmp_path / "id"
    assert main(["identify", str(huge), "--out", str(out)]) == 2
    line = _one_line(capsys)
    assert line.startswith("ehopt: LOG/--max-iter: got '500000 log rows (from the files) / 100', "
                           "expected a job within 1 h and 2 GB (estimated at most 300 IPOPT "
                           "iterations x <= ")
    assert line.endswith("shorten or split the logs, or lower --max-iter; or pass --force to "
                         "run it")
    assert not out.exists()


def test_max_iter_beyond_the_budget_is_refused_before_compiling(tmp_path, capsys, no_work):
    log = _write_csv(tmp_path / "log.csv", _columns())
    out = tmp_path / "id"
    assert main(["identify", str(log), "--max-iter", "100000", "--out", str(out)]) == 2
    line = _one_line(capsys)
    assert line.startswith("ehopt: LOG/--max-iter: got '400 log rows (from the files) / "
                           "100000', expected a job within 1 h")
    assert "300000 IPOPT iterations" in line
    assert not out.exists()


def test_design_input_of_a_billion_seconds_is_refused(tmp_path, capsys, no_work):
    out = tmp_path / "d"
    assert main(["identify", "--design-input", "--duration", "1e9", "--out", str(out)]) == 2
    line = _one_line(capsys)
    assert line.startswith("ehopt: --duration/--rate: got '1e+09 s / 1000 Hz', expected a job "
                           "within 1 h and 2 GB (estimated 1e+12 command samples: ")
    assert line.endswith("shorten --duration or lower --rate; or pass --force to run it")
    assert not out.exists()


def test_the_estimate_scales_as_the_model_says():
    def seconds(rows, steps, windows, max_iter):
        s = PASSES * max_iter * (runplan.IDENTIFY_ITER_S + rows * steps
                                 * runplan.IDENTIFY_ROW_STEP_S) + rows * runplan.IDENTIFY_ROW_S \
            + runplan.IDENTIFY_FIXED_S
        if windows:
            s += WINDOW_PASSES * max_iter * (runplan.IDENTIFY_ITER_S + windows * steps
                                             * runplan.IDENTIFY_ROW_STEP_S)
        return s

    short = log_from_arrays(_columns(400), name="a")
    long = log_from_arrays(_columns(20_000), name="b")  # 20 s: windows first
    for logs, rows, windows in (([short], 400, 0), ([long], 20_000, 4000),
                                ([short, long], 20_400, 4000)):
        for max_iter in (10, 100):
            c = check_logs(logs, ["a.npz"] * len(logs), segment=50, max_iter=max_iter,
                           force=True)
            assert c.rows == rows and c.row_steps == 2 * rows  # 2 RK4 steps per 1 ms row
            assert c.seconds == pytest.approx(seconds(rows, 2, windows, max_iter))
            assert c.iterations == max_iter * (PASSES + (WINDOW_PASSES if windows else 0))
            assert c.bytes_estimate == pytest.approx(rows * runplan.IDENTIFY_BYTES_PER_ROW)
    with pytest.raises(InputError, match="^LOG/--max-iter: got '400 log rows / 100000'.*"
                       "pass --force to run it$"):  # the exact check, after reading
        check_logs([short], ["a.npz"], segment=50, max_iter=100_000, force=False)
    # shorter segments: more nodes per row, memory scaled up; a CSV's cells while it is read
    assert fit_cost([(1000, 2, 0, 0)], segment=10, max_iter=1).bytes_estimate == \
        pytest.approx(5 * 1000 * runplan.IDENTIFY_BYTES_PER_ROW)
    assert fit_cost([(1000, 2, 0, 5000)], segment=50, max_iter=1).bytes_estimate == \
        pytest.approx(1000 * runplan.IDENTIFY_BYTES_PER_ROW + 5000
                      * runplan.IDENTIFY_BYTES_PER_CELL)


def test_file_rows_without_parsing(tmp_path):
    cols = _columns(300)
    assert file_rows(_write_csv(tmp_path / "a.csv", cols)) == (300, 5)
    (tmp_path / "b.csv").write_text("t,u,y\n1,2,3\n4,5,6")  # no final newline
    assert file_rows(tmp_path / "b.csv") == (2, 3)
    np.savez(tmp_path / "c.npz", **cols)
    assert file_rows(tmp_path / "c.npz") == (300, 5)
    assert file_rows(tmp_path / "missing.csv") is None


def test_status_lines_at_the_interval():
    now = [0.0]
    log = io.StringIO()  # not a terminal
    cost = fit_cost([(1000, 2, 0, 0)], segment=50, max_iter=100)
    status = FitStatus(cost, interval=30.0, stream=log, clock=lambda: now[0])
    for k in range(1, 101):
        now[0] = k * 1.0
        status(1e4 / k)
    status.close()
    lines = log.getvalue().splitlines()
    assert len(lines) == 3  # at 30, 60 and 90 s
    assert lines[0].startswith("identify: 30 IPOPT iterations (at most 300), objective 333.3, "
                               "30 s elapsed (estimated at most ")


def test_force_runs_a_fit_above_the_budget_with_status_lines(tmp_path, capsys, monkeypatch):
    """A small real fit whose --max-iter bound is above the budget: --force runs it, it stops
    long before the bound, and with the test-only interval 0 every iteration prints a line."""
    from ehopt import PlantParams
    from ehopt.identify.excitation import _multisine, _simulator
    from ehopt.rig import RigParams
    from ehopt.rig.files import ParamSet

    truth = PlantParams().replace(spool_gain=1.1e-4)
    n = 301
    u = 3.0 * _multisine(n, 1000.0, 0.3, 200.0, 1)[0]
    X = _simulator(ParamSet(truth, RigParams()), 1000.0)(u)
    rng = np.random.default_rng(1)
    cols = {"t": np.arange(n) / 1000.0, "u": u, "y": X[0] + 1e-6 * rng.standard_normal(n),
            "p1": X[2] + 5e4 * rng.standard_normal(n), "p2": X[3] + 5e4 * rng.standard_normal(n)}
    log = _write_csv(tmp_path / "log.csv", cols)
    args = ["identify", str(log), "--fit", "spool_gain", "--max-iter", "100000"]
    assert main(args) == 2
    capsys.readouterr()
    monkeypatch.setenv("EHOPT_STATUS_INTERVAL_S", "0")
    assert main([*args, "--force"]) == 0
    out, err = capsys.readouterr()
    lines = err.splitlines()
    assert lines[0].startswith("ehopt identify: estimated at most 300000 IPOPT iterations")
    status = [x for x in lines if x.startswith("identify: ")]
    assert status and status[0].startswith("identify: 1 IPOPT iterations (at most 300000)")
    assert "identified 1 fields" in out
