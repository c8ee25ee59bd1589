"""Command line: outputs, exit codes and one-line errors without tracebacks."""

import json
import shutil
import subprocess
import sys

import pytest

from ehopt.cli import main


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_simulate_json(capsys):
    code, out, err = run(capsys, "simulate", "--scenario", "high-speed", "--controller", "pid",
                         "--duration", "2", "--json")
    assert code == 0, err
    data = json.loads(out)
    for key in ("scenario", "controller", "max_abs_error_m", "rms_error_m", "max_abs_u", "dt",
                "steps", "wall_s", "compile_s", "gains"):
        assert key in data
    assert data["scenario"] == "high-speed" and data["steps"] == 20000 and data["dt"] == 1e-4


def test_simulate_rbfsmeso_reports_eso_error_and_gains(capsys, tmp_path):
    gains = tmp_path / "g.toml"
    gains.write_text("[gains]\nomega_e = 1500.0\n")
    code, out, err = run(capsys, "simulate", "--controller", "rbfsmeso-corrected", "--gains",
                         str(gains), "--duration", "1", "--json")
    assert code == 0, err
    data = json.loads(out)
    assert data["gains"]["omega_e"] == 1500.0 and data["gains"]["K1"] == 1000.0
    assert data["eso_max_error_N"] >= 0


def test_simulate_out_writes_files(capsys, tmp_path):
    code, out, err = run(capsys, "simulate", "--duration", "1", "--out", str(tmp_path / "o"))
    assert code == 0, err
    names = {p.name for p in (tmp_path / "o").iterdir()}
    assert {"pid-low-speed.npz", "pid-low-speed.csv", "pid-low-speed.png",
            "pid-low-speed.json"} <= names
    # no temporary file left; the one hidden file records which files form which result set
    assert [n for n in names if n.startswith(".")] == [".ehopt-sets.json"]


@pytest.mark.parametrize("argv,needle", [
    (["simulate", "--scenario", "medium"], "one of high-speed, low-speed"),
    (["simulate", "--controller", "lqr"], "one of pid, rbfsmeso"),
    (["simulate", "--dt", "0"], "dt: got 0.0, expected a finite number > 0 s"),
    (["simulate", "--dt=-1e-4"], "dt: got -0.0001"),
    (["simulate", "--duration", "0"], "duration: got 0.0"),
    (["simulate", "--dt", "abc"], "invalid float value: 'abc'"),
    (["simulate", "--method", "rk45"], "one of cvodes, euler, heun, rk4"),
    (["simulate", "--params", "/nonexistent/p.toml"], "readable TOML file"),
    (["simulate", "--bogus"], "unrecognized arguments"),
    (["derive", "--format", "pdf"], "one of text, latex, c"),
    (["reproduce", "--duration=-3"], "--duration: got -3.0"),
    ([], "required"),
])
def test_bad_input_exits_2_with_one_line(capsys, argv, needle):
    code, out, err = run(capsys, *argv)
    assert code == 2
    assert needle in err
    assert len(err.strip().splitlines()) == 1
    assert "Traceback" not in err


def test_malformed_and_invalid_toml(capsys, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[plant\nmass=1")
    code, _, err = run(capsys, "simulate", "--params", str(bad))
    assert code == 2 and "valid TOML" in err
    neg = tmp_path / "neg.toml"
    neg.write_text("[plant]\nmass = -1.0\n")
    code, _, err = run(capsys, "simulate", "--params", str(neg))
    assert code == 2 and "plant.mass: got -1.0, expected a finite number > 0 kg" in err
    extra = tmp_path / "gains.toml"
    extra.write_text("[gains]\nkp = 1.0\n[rbf]\nnodes_force = 3\n")
    code, _, err = run(capsys, "simulate", "--gains", str(extra))
    assert code == 2 and "only the table [gains]" in err


def test_failed_simulation_exits_1(capsys, tmp_path):
    params = tmp_path / "p.toml"
    params.write_text("[plant]\nleakage = 2e-12\narea_gradient = 0.05\nsupply_pressure = 21e6\n")
    code, out, err = run(capsys, "simulate", "--params", str(params), "--out", str(tmp_path / "o"))
    assert code == 1 and "at t = " in err
    assert (tmp_path / "o" / "pid-low-speed.npz").exists()  # the part before the failure


def test_console_script_has_no_traceback(tmp_path):
    exe = shutil.which("ehopt")
    argv = [exe] if exe else [sys.executable, "-m", "ehopt.cli"]
    proc = subprocess.run(argv + ["simulate", "--scenario", "nowhere"], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr
