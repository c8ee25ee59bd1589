"""The batched kernel has the compiled-code cache's guarantees, and a fallback.

A damaged batched-kernel library (cut in half, in a subprocess: the dynamic loader can die with
SIGBUS on it; emptied; garbage; checksum missing) is recompiled once with a note; an unusable
cache folder gives a private one; the key holds what -march=native means on this CPU; and with
no working compiler ``ehopt montecarlo`` runs each sample through the ordinary Simulator, with a
note, to the same quantiles as the batched kernel.
"""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from ehopt import PlantParams, jit, load_scenario
from ehopt.cli import main
from ehopt.controllers import PIDGains
from ehopt.robust import BatchSimulator, montecarlo

ROOT = Path(__file__).resolve().parents[1]
HIGH = load_scenario("high-speed")
DURATION = 0.05

SCRIPT = rf"""
from ehopt import PlantParams, load_scenario
from ehopt.controllers import PIDGains
from ehopt.robust import BatchSimulator
for _ in range(2):
    sim = BatchSimulator("pid", batch=8)
    res = sim.run([PlantParams()], PIDGains(), load_scenario("high-speed"), duration={DURATION!r})
    print(sim.compile_s > 0, repr(float(res.metrics["max_abs_error_m"][0])))
"""


def _error(sim) -> float:
    res = sim.run([PlantParams()], PIDGains(), HIGH, duration=DURATION)
    return float(res.metrics["max_abs_error_m"][0])


@pytest.fixture(scope="module")
def pristine(tmp_path_factory):
    """A cache folder holding the pid batched kernel, and the figure it gives."""
    folder = tmp_path_factory.mktemp("kernel-cache")
    old = os.environ.get("EHOPT_CACHE_DIR")
    os.environ["EHOPT_CACHE_DIR"] = str(folder)
    try:
        sim = BatchSimulator("pid", batch=8)
        assert sim.kernel.library.parent == folder
        assert Path(str(sim.kernel.library) + ".sha256").exists()  # the checksum, written last
        again = BatchSimulator("pid", batch=8)
        assert again.compile_s == 0.0 and again.kernel.library == sim.kernel.library
        return folder, sim.kernel.library.name, _error(sim)
    finally:
        if old is None:
            os.environ.pop("EHOPT_CACHE_DIR")
        else:
            os.environ["EHOPT_CACHE_DIR"] = old


def _copy(pristine, tmp_path) -> Path:
    """A copy of the pristine cache under a new path (never loaded in this process)."""
    folder = tmp_path / "cache"
    shutil.copytree(pristine[0], folder)
    return folder / pristine[1]


def test_kernel_cut_in_half_is_recompiled_not_loaded(pristine, tmp_path):
    library = _copy(pristine, tmp_path)
    data = library.read_bytes()
    library.write_bytes(data[: len(data) // 2])
    env = {**os.environ, "PYTHONPATH": str(ROOT), "EHOPT_CACHE_DIR": str(library.parent)}
    proc = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True,
                          env=env, timeout=120)
    assert proc.returncode == 0, proc.stderr
    first, second = (line.split() for line in proc.stdout.splitlines())
    assert first[0] == "True" and second[0] == "False"  # recompiled once, then cached
    assert float(first[1]) == float(second[1]) == pristine[2]
    notes = proc.stderr.strip().splitlines()
    assert len(notes) == 1 and "is damaged (checksum mismatch" in notes[0]
    assert "recompiling" in notes[0] and pristine[1] in notes[0]


@pytest.mark.parametrize("damage", [
    pytest.param(lambda lib: lib.write_bytes(b""), id="empty"),
    pytest.param(lambda lib: lib.write_bytes(os.urandom(lib.stat().st_size)), id="garbage"),
    pytest.param(lambda lib: Path(str(lib) + ".sha256").unlink(), id="checksum-missing"),
])
def test_damaged_kernel_is_recompiled_once_with_a_note(pristine, tmp_path, monkeypatch, capsys,
                                                       damage):
    library = _copy(pristine, tmp_path)
    monkeypatch.setenv("EHOPT_CACHE_DIR", str(library.parent))
    monkeypatch.setattr(jit, "_notes_said", set())
    damage(library)
    sim = BatchSimulator("pid", batch=8)
    assert sim.compile_s > 0 and sim.kernel.library == library
    assert _error(sim) == pristine[2]
    notes = capsys.readouterr().err.strip().splitlines()
    assert len(notes) == 1 and "is damaged" in notes[0] and "recompiling" in notes[0]
    assert BatchSimulator("pid", batch=8).compile_s == 0.0  # healed: cached from now on


def test_unusable_cache_folder_gives_a_private_one(pristine, tmp_path, monkeypatch, capsys):
    not_a_folder = tmp_path / "file"
    not_a_folder.write_text("x")
    monkeypatch.setenv("EHOPT_CACHE_DIR", str(not_a_folder))
    monkeypatch.setattr(jit, "_notes_said", set())
    monkeypatch.setattr(jit, "_private_cache", None)
    sim = BatchSimulator("pid", batch=8)
    assert sim.kernel.library.parent != not_a_folder and _error(sim) == pristine[2]
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "is unusable" in err and "private temporary cache" in err


def test_key_holds_what_march_native_means_here(pristine, tmp_path, monkeypatch):
    argv = [jit.compiler()]
    assert jit.target_id(argv, ("-O2",)) == ""
    here = jit.target_id(argv, ("-O3", "-march=native"))
    assert len(here) == 16
    library = _copy(pristine, tmp_path)
    monkeypatch.setenv("EHOPT_CACHE_DIR", str(library.parent))
    assert BatchSimulator("pid", batch=8).kernel.library == library  # this CPU: cached
    # another CPU sharing the cache folder gets its own library, never this one
    monkeypatch.setattr(jit, "_targets", {tuple(argv): "another-cpu"})
    other = BatchSimulator("pid", batch=8)
    assert other.compile_s > 0 and other.kernel.library != library


def _montecarlo(capsys, extra=()):
    args = ["montecarlo", "--controller", "pid", "--n", "4", "--spread", "0.2", "--seed", "7",
            "--duration", "0.2", "--workers", "1", "--batch", "8", "--json", *extra]
    assert main(args) == 0
    out = capsys.readouterr()
    return json.loads(out.out), out.err


@pytest.mark.parametrize("cc", ["false", "/nonexistent/cc"])
def test_montecarlo_without_a_compiler_falls_back_to_the_same_quantiles(cc, monkeypatch,
                                                                          capsys):
    monkeypatch.setattr(montecarlo, "_SIMULATORS", {})
    ref, err = _montecarlo(capsys)
    assert ref["backend"] == "batched-c" and "batched C kernel" in ref["backend_detail"]
    assert "fallback_reason" not in ref
    monkeypatch.setenv("CC", cc)
    monkeypatch.setattr(montecarlo, "_SIMULATORS", {})
    monkeypatch.setattr(jit, "_notes_said", set())
    data, err = _montecarlo(capsys)
    assert data["backend"] == "vm (no batched kernel, one call per run)"
    assert "virtual machine" in data["backend_detail"] and cc in data["fallback_reason"]
    notes = err.strip().splitlines()
    assert sum("running each sample through the ordinary Simulator" in n for n in notes) == 1
    assert all(n.startswith("ehopt: note: ") for n in notes) and len(notes) == 2
    assert data["counts"] == ref["counts"] == {"ok": 4, "failed": 0}
    assert data["duration"] == ref["duration"]
    for k in ("max_abs_error_m", "rms_error_m", "max_abs_u"):
        for q, v in ref["quantiles"][k].items():
            assert data["quantiles"][k][q] == pytest.approx(v, rel=1e-9), (k, q)
    for k in ("max_abs_error_m", "max_abs_u"):
        assert data["nominal"][k] == pytest.approx(ref["nominal"][k], rel=1e-9)
    assert [w["index"] for w in data["worst"]] == [w["index"] for w in ref["worst"]]
