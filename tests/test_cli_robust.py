"""The command line as a user meets it (issue 10): run as `python -m ehopt ...` in subprocesses.

Bad input exits 2 with one line before anything is compiled or written; output folders are
checked first; result sets are consistent, traceable, standard JSON and follow the umask; short
runs say so; help shows defaults, an example and exit codes.
"""

import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def ehopt(*argv, cwd=None, env=None, umask=None, timeout=300):
    """Run ``python -m ehopt ARGV`` with this tree first on the path."""
    full = os.environ.copy()
    full["PYTHONPATH"] = os.pathsep.join([str(ROOT), full.get("PYTHONPATH", "")]).rstrip(
        os.pathsep
    )
    full.update(env or {})
    pre = (lambda: os.umask(umask)) if umask is not None else None
    return subprocess.run(
        [sys.executable, "-m", "ehopt", *map(str, argv)],
        capture_output=True, text=True, cwd=cwd, env=full, timeout=timeout, preexec_fn=pre,
    )


@pytest.fixture
def files():
    """Input files for the bad-input cases, in a folder with a short name: an error shortens
    values beyond 80 characters, and pytest's tmp_path (longer under pytest-xdist) can be."""
    folder = Path(tempfile.mkdtemp(prefix="ehopt-bad-"))
    (folder / "a-file").write_text("x")
    toml = {
        "plnat.toml": "[plnat]\nmass = 3.0\n",
        "mas.toml": "[plant]\nmas = 3.0\n",
        "gians.toml": "[gians]\nkp = 1.0\n",
        "big-amplitude.toml": "[scenario]\namplitude = 0.5\n",
    }
    for name, text in toml.items():
        (folder / name).write_text(text)
    yield folder
    shutil.rmtree(folder, ignore_errors=True)


# Bad input, one case per rule as `python -m ehopt` (argv with {d} for the files folder, the
# text the one line must contain) ...
BAD = [
    (["simulate", "--dt", "1e-300"], "--dt: got 1e-300, expected a step >= 1e-09 s"),
    (["derive", "--out", "{d}/a-file"], "--out: got '{d}/a-file'"),
    (["simulate", "--params", "{d}/plnat.toml"],
     "got '[plnat]', expected only the tables [nominal], [plant], [rig] (a misspelt table name? "
     "did you mean [plant]?)"),
    (["report", "--out", "{d}/out"], "--proofs: got 'proofs'"),
]

# ... and their variants in this process through ehopt.cli.main (the same code after the
# interpreter starts; a subprocess costs 0.4-1 s of CPU)
BAD_VARIANTS = [
    (["simulate", "--dt", "5", "--duration", "0.1", "--method", "cvodes"],
     "--dt: got 5.0, expected a step <= --duration = 0.1 s"),
    (["simulate", "--duration", "1e6"], "expected at most 1e+08 steps"),
    (["simulate", "--scenario", "{d}/big-amplitude.toml"],
     "scenario.amplitude: got 0.5, expected an amplitude below the plant's stroke"),
    (["simulate", "--out", "{d}/a-file"], "--out: got '{d}/a-file', expected a folder"),
    (["simulate", "--out", "/proc/ehopt-out"], "--out: got '/proc/ehopt-out', expected a folder "
     "outside /proc"),
    (["simulate", "--duration", "1e5", "--dt", "1e-3"], "expected outputs within 2 GB"),
    (["reproduce", "--duration", "1e-5"], "--duration: got 1e-05, expected at least the runs' "
     "largest step 0.0001 s"),
    (["reproduce", "--duration", "1e4"], "pass --force to run it"),
    (["simulate", "--out", "{d}/a-file/sub"], "is a file, not a folder"),
    (["reproduce", "--out", "/sys/ehopt-out"], "expected a folder outside /sys"),
    (["report", "--out", "{d}/a-file", "--proofs", str(ROOT / "proofs")],
     "--out: got '{d}/a-file'"),
    (["simulate", "--params", ""], "--params: got '', expected a TOML file or a preset name"),
    (["simulate", "--params", "{d}/missing.toml"],
     "--params: got '{d}/missing.toml', expected a readable TOML file"),
    (["simulate", "--params", "{d}/mas.toml"],
     "plant.mas: got 3.0, expected no such key (did you mean 'mass'?)"),
    (["simulate", "--gains", "{d}/gians.toml"], "did you mean [gains]?"),
    (["verify", "{d}/none.toml"], "claims: got '{d}/none.toml'"),
    # tune and montecarlo compiled and ran (for ever) on these before issue 16
    (["tune", "--bound", "1e-5", "--duration", "1e6"], "expected at most 1e+08 steps"),
    (["montecarlo", "--spread", "0.2", "--duration", "1e6"], "expected at most 1e+08 steps"),
    (["tune", "--bound", "1e-5", "--duration", "1e4"], "expected outputs within 2 GB"),
    (["tune", "--bound", "1e-5", "--params", "rig", "--duration", "1e-4"],
     "--duration: got 0.0001, expected at least one controller sample (0.0005 s)"),
    (["tune", "--bound", "1e-5", "--out", "{d}/a-file"], "--out: got '{d}/a-file'"),
    (["tune", "--bound", "1e-5", "--scenario", "{d}/big-amplitude.toml"],
     "scenario.amplitude: got 0.5"),
    (["tune", "--bound", "1e-5", "--gains", "{d}/gians.toml"], "did you mean [gains]?"),
    (["montecarlo", "--spread", "0.2", "--batch", "0"], "--batch: got 0"),
    (["montecarlo", "--spread", "0.2", "--out", "{d}/a-file"], "--out: got '{d}/a-file'"),
    (["montecarlo", "--spread", "0.2", "--params", "{d}/mas.toml"], "plant.mas: got 3.0"),
]


@pytest.mark.parametrize("argv,needle", BAD, ids=[" ".join(a)[:50] for a, _ in BAD])
def test_bad_input_is_one_line_exit_2_before_any_work(files, tmp_path, argv, needle):
    cache = tmp_path / "cache"
    argv = [a.replace("{d}", str(files)) for a in argv]
    # cwd = the files folder: no proofs/ there, so `report` must name --proofs
    proc = ehopt(*argv, cwd=files, env={"EHOPT_CACHE_DIR": str(cache)})
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert needle.replace("{d}", str(files)) in lines[0]
    assert not cache.exists()  # refused before anything was compiled
    assert not (files / "out").exists() and proc.stdout == ""


@pytest.mark.parametrize("argv,needle", BAD_VARIANTS,
                         ids=[" ".join(a)[:50] for a, _ in BAD_VARIANTS])
def test_bad_input_variants_in_process(files, tmp_path, monkeypatch, capsys, argv, needle):
    from ehopt.cli import main

    cache = tmp_path / "cache"
    monkeypatch.setenv("EHOPT_CACHE_DIR", str(cache))
    monkeypatch.chdir(files)
    argv = [a.replace("{d}", str(files)) for a in argv]
    assert main(argv) == 2
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert len(lines) == 1 and needle.replace("{d}", str(files)) in lines[0], err
    assert out == "" and not cache.exists() and not (files / "out").exists()


def test_negative_number_after_an_option_reads_like_equals():
    a = ehopt("simulate", "--dt", "-1e-4")
    b = ehopt("simulate", "--dt=-1e-4")
    assert a.returncode == b.returncode == 2 and a.stderr == b.stderr
    assert a.stderr == "ehopt: --dt: got -0.0001, expected a finite number > 0 s\n"


def test_cli_levels_match_the_verifier():
    from ehopt import cli
    from ehopt.verify.check import LEVELS

    assert tuple(cli.LEVELS) == tuple(LEVELS)


def test_version():
    proc = ehopt("--version")
    assert proc.returncode == 0
    assert proc.stdout.startswith("ehopt 0.1.0 (CasADi ") and "Python" in proc.stdout


@pytest.mark.parametrize(
    "command,defaults",
    [
        ("simulate", ["(default: low-speed)", "(default: pid)", "(default: rk4)"]),
        ("derive", ["(default: rbfsmeso)", "(default: text)"]),
        ("reproduce", ["(default: results)"]),
        ("verify", ["(default: sound)", "default: the claim's own budget"]),
        ("report", ["(default: results)", "(default: proofs)"]),
        ("tune", ["(default: activity)", "(default: lmi)",
                  "(default: 30)", "(default: the scenario's own)", "(default: k1,c_e1,mu,"]),
        ("montecarlo", ["(default: high-speed)", "(default: 200)", "(default 64;"]),
    ],
)
def test_help_shows_description_defaults_example_and_exit_codes(capsys, command, defaults):
    from ehopt.cli import main

    with pytest.raises(SystemExit) as info:
        main([command, "--help"])
    assert info.value.code == 0
    stdout = capsys.readouterr().out
    text = " ".join(stdout.split())
    for d in defaults:
        assert d in text, d
    assert f"example: ehopt {command}" in text
    assert "exit codes: 0 " in text and " 2 bad input" in text and " 130 interrupted" in text
    description = stdout.split("\n\n")[1]
    assert description.strip().endswith(".") and len(description.strip().splitlines()) <= 2


def test_broken_compiler_is_a_note_and_the_summary_names_the_backend(tmp_path):
    proc = ehopt("simulate", "--duration", "0.01", env={"CC": "false"})
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr.count("\n") == 1 and "virtual machine" in proc.stderr
    assert "backend: CasADi virtual machine (false failed" in proc.stdout


def test_result_set_is_traceable_standard_json_with_the_umask(tmp_path):
    out = tmp_path / "run"
    proc = ehopt("simulate", "--controller", "rbfsmeso-corrected", "--duration", "0.01",
                 "--out", out, "--json", umask=0o022)
    assert proc.returncode == 0, proc.stderr
    assert "NaN" not in proc.stdout and "Infinity" not in proc.stdout
    summary = json.loads(proc.stdout)
    assert summary["eso_step_max_error_N"] is None  # the step load starts at 5 s
    stem = "rbfsmeso-corrected-low-speed"
    written = json.loads((out / f"{stem}.json").read_text())
    prov = written["provenance"]
    assert prov["command"].startswith("ehopt simulate --controller rbfsmeso-corrected")
    assert {"ehopt", "casadi"} <= set(prov["versions"])
    assert prov["plant"]["bulk_modulus"] > 0 and prov["scenario"]["name"] == "low-speed"
    assert prov["gains"]["K1"] == summary["gains"]["K1"]
    from ehopt.results import SimulationResult

    info = SimulationResult.load_npz(out / f"{stem}.npz").info
    assert info["provenance"]["plant"] == prov["plant"]
    for f in out.iterdir():
        assert f.stat().st_mode & 0o777 == 0o644, f
    assert out.stat().st_mode & 0o777 == 0o755


def _cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc")
def test_rerun_replaces_its_own_set_and_an_interrupted_run_changes_nothing(tmp_path, capsys):
    from ehopt.cli import main

    out = tmp_path / "run"
    # the two complete runs in this process (the same code after start-up; a subprocess costs
    # 1-2 s of CPU), the interrupted one below in a subprocess that receives the signal
    assert main(["simulate", "--duration", "0.01", "--out", str(out)]) == 0
    # pretend the set had one more file last time, and another set shares the folder
    manifest = json.loads((out / ".ehopt-sets.json").read_text())
    manifest["sets"]["pid-low-speed"].append("pid-low-speed-stale.png")
    manifest["sets"]["other"] = ["other.txt"]
    (out / ".ehopt-sets.json").write_text(json.dumps(manifest))
    (out / "pid-low-speed-stale.png").write_text("old")
    (out / "other.txt").write_text("kept")
    (out / "notes.txt").write_text("a file of nobody's set is kept too")
    assert main(["simulate", "--duration", "0.01", "--out", str(out)]) == 0
    capsys.readouterr()
    names = {p.name for p in out.iterdir()}
    assert "pid-low-speed-stale.png" not in names
    assert {"pid-low-speed.npz", "pid-low-speed.csv", "other.txt", "notes.txt"} <= names
    sets = json.loads((out / ".ehopt-sets.json").read_text())["sets"]
    assert sets["other"] == ["other.txt"] and "pid-low-speed-stale.png" not in sets["pid-low-speed"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]

    # Ctrl-C in the middle of a rerun: exit 130, the set above untouched, no temporary folder
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    env = os.environ.copy()
    env["PYTHONPATH"] = str(ROOT)
    proc = subprocess.Popen(
        [sys.executable, "-m", "ehopt", "simulate", "--duration", "20", "--dt", "1e-6",
         "--out", str(out)], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        # SIGINT at its default in the child, as a shell starts it: an ignored SIGINT is
        # inherited through exec (the test failed twice in loaded full runs, never alone)
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    # interrupt once it is simulating: imports and building take ~0.6 s of CPU, the 2e7 steps
    # several seconds (gcc runs in a child, not counted)
    deadline = time.monotonic() + 120
    while _cpu_seconds(proc.pid) < 1.2 and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "interrupted" in err and "Traceback" not in err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]


def test_short_report_and_reproduction_say_so_and_embed_the_figures(tmp_path):
    proofs = tmp_path / "proofs"
    proofs.mkdir()
    (proofs / "c.toml").write_text((ROOT / "proofs" / "step1-paper-eq25.toml").read_text())
    for name in ("step1-low-speed", "combined-paper"):  # also tests/test_verify.py's report case
        (proofs / f"{name}.toml").write_text((ROOT / "proofs" / f"{name}.toml").read_text())
    # a subprocess: the command line the files record is the one that made them
    proc = ehopt("report", "--out", tmp_path / "rep", "--proofs", proofs, "--duration", "0.05")
    assert proc.returncode == 0, proc.stderr  # every claim ended as it expects
    page = (tmp_path / "rep" / "report.html").read_text()
    md = (tmp_path / "rep" / "report.md").read_text()
    assert "step1-low-speed | certified" in md and "combined-paper | refuted" in md
    assert "Certified bounds on the tracking error" in md and "Reproduction" in md
    assert page.count("data:image/png;base64,") >= 4 and "<table>" in page
    assert (tmp_path / "rep" / "certificates" / "combined-paper.cert.json").exists()
    for fig in ("fig5_pid_low-speed", "fig8_pid_high-speed", "fig7_eso_low-speed",
                "fig10_eso_high-speed"):
        assert f"<img alt='{fig}' src='data:image/png;base64," in page
        assert f"]({fig}.png)" in md
    assert "Shortened run" in md and "nan" not in md.lower()
    assert "<b>Shortened run</b>" in page and "**" not in page  # Markdown rendered, not shown
    # the reproduction inside the report: shortened, compared with nothing
    table = (tmp_path / "rep" / "reproduction.md").read_text()
    assert "nan" not in table.lower() and "at or below" not in table and "x above" not in table
    assert table.count("shortened to 0.05 of 20 s") == 6
    assert "**Shortened run**" in table and "Made by `ehopt report" in table
    data = json.loads((tmp_path / "rep" / "reproduction.json").read_text())
    assert data["shortened"] is True and all(r["shortened"] for r in data["rows"])
    assert data["provenance"]["plant"]["mass"] > 0
