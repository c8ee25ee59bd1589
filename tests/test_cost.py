"""Every command that runs simulations knows its cost (issue 17 point 8): estimate first, refuse
beyond the budget unless --force (exit 2, one line with the estimate), status lines off a
terminal on long jobs."""

import io

import pytest

from ehopt.cli import main
from ehopt.errors import InputError
from ehopt.progress import Progress
from ehopt.runplan import MAX_JOB_SECONDS, RUN_COST_S, STEP_COST_S, plan_job, run_seconds


def test_a_huge_montecarlo_is_refused_with_its_estimate(capsys):
    code = main(["montecarlo", "--spread", "0.1", "--n", "100000000"])
    out, err = capsys.readouterr()
    assert code == 2 and out == ""
    line, = err.strip().splitlines()  # one line
    assert line.startswith("ehopt: --n: got 100000000, expected a job within 1 h and 2 GB")
    assert "1e+08 runs" in line and "days on" in line and "GB)" in line
    assert line.endswith("pass --force to run it")


class _Started(Exception):
    pass


def test_force_runs_it_anyway(capsys, monkeypatch):
    import ehopt.robust.montecarlo as mc

    started = {}

    def run(spec, **kwargs):  # stands in for the job of days
        started["n"] = spec.n
        raise _Started

    monkeypatch.setattr(mc, "run_montecarlo", run)
    with pytest.raises(_Started):
        main(["montecarlo", "--spread", "0.1", "--n", "100000000", "--force"])
    assert started == {"n": 100000000}
    err = capsys.readouterr().err
    assert err.startswith("ehopt montecarlo: estimated 1e+08 runs")  # said before it starts


def test_reproduce_and_report_have_a_job_budget(capsys, tmp_path):
    # each run within the step budget, the whole job (12 runs, 2 scenarios, halving) above it
    assert main(["reproduce", "--duration", "150", "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith("ehopt: --duration: got 150.0, expected a job within 1 h")
    assert "12 runs" in err and not (tmp_path / "r").exists()


def test_reproduce_writes_status_lines_off_a_terminal(capsys, monkeypatch):
    import functools

    import ehopt.reproduce as rep

    # a dozen runs of < 30 s each: without a status over the whole job, a pipe saw nothing for
    # the 80-140 s of `ehopt reproduce` (each run's own status shows only runs above 30 s)
    monkeypatch.setattr(rep, "Progress", functools.partial(Progress, interval=1e-9))
    rep.reproduce(None, runs=[rep.RunSpec("pid", "rk4", 1e-3)], scenarios=("low-speed",),
                  duration=0.05, plots=False, progress=True)
    status = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("reproduce: ")]
    assert status[0].startswith("reproduce: 50.0 % (1 of 2), ")  # the run, then at dt/2
    assert status[-1].startswith("reproduce: 100.0 % (2 of 2), ") and status[-1].endswith("done")
    rep.reproduce(None, runs=[rep.RunSpec("pid", "rk4", 1e-3)], scenarios=("low-speed",),
                  duration=0.05, plots=False, halving=False)  # progress=False: silent
    assert "reproduce: " not in capsys.readouterr().err


def test_the_cost_model():
    assert set(STEP_COST_S) == set(RUN_COST_S)
    assert run_seconds("pid", False, "batch", 1000) == pytest.approx(
        RUN_COST_S[("pid", "ideal", "batch")] + 1000 * STEP_COST_S[("pid", "ideal", "batch")])
    # the 61-state laws cost more than the PID, per step, on every engine
    for loop in ("ideal", "rig"):
        for engine in ("single", "batch"):
            assert STEP_COST_S[("rbf", loop, engine)] >= STEP_COST_S[("pid", loop, engine)]
    plan = plan_job(runs=10, steps=10, step_seconds=2 * MAX_JOB_SECONDS, workers=2,
                    field="--n", value=10)
    assert plan.seconds == MAX_JOB_SECONDS and "on 2 workers" in plan.describe()
    with pytest.raises(InputError, match="pass --force"):
        plan_job(runs=1, steps=1, step_seconds=1.0, bytes_estimate=3e9, field="--n", value=1)
    assert plan_job(runs=1, steps=1, step_seconds=1e9, force=True, field="--n", value=1)


def test_status_lines_off_a_terminal_on_long_jobs_only():
    now = [0.0]
    log = io.StringIO()  # not a terminal
    bar = Progress(100, "montecarlo pid/high-speed", stream=log, interval=30.0,
                   clock=lambda: now[0])
    for k in range(1, 101):
        now[0] = k * 1.0  # 100 s in all
        bar.update(k)
    bar.close()
    lines = log.getvalue().splitlines()
    assert len(lines) == 4  # at 30, 60, 90 s and the last
    assert lines[0] == "montecarlo pid/high-speed: 30.0 % (30 of 100), 30 s elapsed, eta 70 s"
    assert lines[-1].endswith("100 s elapsed, done")
    short = io.StringIO()
    bar = Progress(10, "x", stream=short, clock=lambda: 0.5)
    bar.update(10)
    bar.close()
    assert short.getvalue() == ""


def test_a_huge_robust_tune_is_refused_before_any_work(capsys, tmp_path, monkeypatch):
    import ehopt.tune.start as start

    def never(*a, **k):  # nothing may be built or run before the estimate
        raise AssertionError("work started before the job estimate")

    monkeypatch.setattr(start, "stabilising_start", never)
    out = tmp_path / "t"
    code = main(["tune", "--params", "rig", "--bound", "6e-3", "--spread", "0.2",
                 "--validate", "100000000", "--out", str(out)])
    line, = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and not out.exists()
    assert line.startswith("ehopt: --validate: got 100000000, expected a job within 1 h")
    assert "2e+08 runs" in line and "days on" in line and line.endswith("pass --force to run it")


def test_tune_estimates_count_the_rounds_and_the_validation():
    import argparse

    from ehopt.tune import cli

    ap = argparse.ArgumentParser()
    cli.add_parser(ap.add_subparsers())

    def plan(*extra):
        args = ap.parse_args(["tune", "--params", "rig", "--bound", "6e-3", *extra])
        problem = cli._problem(args)
        return cli.estimate(problem, cli._uncertainty(args, problem))

    nominal = plan()
    assert nominal.runs == cli.FINE_EVALUATIONS * 2  # both scenarios
    robust = plan("--spread", "0.2", "--samples", "16", "--rounds", "2", "--validate", "100",
                  "--workers", "1")
    refine = 3  # Uncertainty's default
    # per round: 16 samples, 2 corners of each of 5 fits (|e1|, |u| per scenario; combined),
    # 2 passes of 3 refined plants x 4 moves, 2 passes of 3 corners x 7 flips, 3 noise seeds
    per_round = 16 + 10 + 2 * refine * 4 + 2 * refine * 7 + refine
    assert robust.runs == 2 * (cli.FINE_EVALUATIONS + 2 * per_round + (2 + 3) + 100)
    assert robust.seconds > nominal.seconds
    assert plan("--spread", "0.2", "--validate", "2000", "--workers", "1").seconds > \
        plan("--spread", "0.2", "--validate", "1000", "--workers", "1").seconds
