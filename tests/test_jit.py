"""The compiled-code cache heals itself: damaged libraries, unusable folders, broken compilers.

The library cut in half is loaded in a subprocess: before the cache verified what it loads, that
killed the process with SIGBUS. The other cases run in this process on a tiny library of their
own (compiled in ~0.1 s) in a temporary cache.
"""

import os
import subprocess
import sys
import tempfile
from pathlib import Path

import casadi as ca
import pytest

from ehopt import jit

ROOT = Path(__file__).resolve().parents[1]

# compile twice: the first call heals (or compiles cold), the second must load from the cache
SCRIPT = r"""
import casadi as ca
from ehopt.jit import compile_functions
x = ca.SX.sym("x")
for _ in range(2):
    c = compile_functions([ca.Function("twice_sin", [x], [2 * ca.sin(x)])], name="tiny")
    print(c.backend, c.cached, float(c.functions["twice_sin"](0.5)), c.library or "-")
"""
VALUE = 0.958851077208406  # 2 sin(0.5)


def _tiny():
    x = ca.SX.sym("x")
    return [ca.Function("twice_sin", [x], [2 * ca.sin(x)])]


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """A fresh cache folder holding the tiny library, compiled cold (checksum beside it)."""
    folder = tmp_path / "cache"
    monkeypatch.setenv("EHOPT_CACHE_DIR", str(folder))
    monkeypatch.setattr(jit, "_private_cache", None)
    c = jit.compile_functions(_tiny(), name="tiny")
    assert c.backend == "native" and not c.cached and c.compile_s > 0  # a cold compile
    assert Path(str(c.library) + ".sha256").exists()
    again = jit.compile_functions(_tiny(), name="tiny")
    assert again.cached and again.compile_s == 0.0 and "cached" in again.describe()
    return folder, c.library


def test_library_cut_in_half_is_recompiled_not_loaded(cache):
    folder, library = cache
    data = library.read_bytes()
    library.write_bytes(data[: len(data) // 2])
    env = os.environ.copy()
    env["PYTHONPATH"] = str(ROOT)
    proc = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True,
                          env=env, timeout=120)
    assert proc.returncode == 0, proc.stderr  # was -7 (SIGBUS), exit 135 from a shell
    first, second = (line.split() for line in proc.stdout.splitlines())
    assert first[:2] == ["native", "False"] and second[:2] == ["native", "True"]
    assert float(first[2]) == pytest.approx(VALUE, abs=1e-12)
    notes = proc.stderr.strip().splitlines()
    assert len(notes) == 1 and "is damaged (checksum mismatch" in notes[0]
    assert "recompiling" in notes[0]


@pytest.mark.parametrize(
    "damage",
    [
        pytest.param(lambda lib: lib.write_bytes(b""), id="empty"),
        pytest.param(lambda lib: lib.write_bytes(os.urandom(lib.stat().st_size)), id="garbage"),
        pytest.param(lambda lib: Path(str(lib) + ".sha256").unlink(), id="checksum-missing"),
    ],
)
def test_damaged_library_is_recompiled_once_with_a_note(cache, capsys, damage):
    _, library = cache
    capsys.readouterr()
    damage(library)
    c = jit.compile_functions(_tiny(), name="tiny")
    assert c.backend == "native" and not c.cached
    assert float(c.functions["twice_sin"](0.5)) == pytest.approx(VALUE, abs=1e-12)
    notes = capsys.readouterr().err.strip().splitlines()
    assert len(notes) == 1 and "is damaged" in notes[0] and "recompiling" in notes[0]
    healed = jit.compile_functions(_tiny(), name="tiny")
    assert healed.cached and capsys.readouterr().err == ""


@pytest.mark.parametrize(
    "cache_of",
    [
        pytest.param(lambda tmp: tmp / "a-file" / "cache", id="under-a-file"),
        pytest.param(lambda tmp: tmp / "a-file", id="a-file"),
        pytest.param(lambda tmp: Path("/proc/ehopt-cache"), id="under-proc"),
    ],
)
def test_unusable_cache_folder_falls_back_to_a_private_cache(tmp_path, monkeypatch, capsys,
                                                             cache_of):
    (tmp_path / "a-file").write_text("not a folder")
    monkeypatch.setenv("EHOPT_CACHE_DIR", str(cache_of(tmp_path)))
    monkeypatch.setattr(jit, "_private_cache", None)
    monkeypatch.setattr(jit, "_notes_said", set())
    c = jit.compile_functions(_tiny(), name="tiny")
    assert c.backend == "native" and float(c.functions["twice_sin"](0.5)) == pytest.approx(VALUE)
    assert Path(c.library).parent.name.startswith("ehopt-cache-")
    assert Path(c.library).is_relative_to(tempfile.gettempdir())
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unusable" in err[0] and "private temporary cache" in err[0]
    assert "private temporary cache" in c.note


@pytest.mark.parametrize("cc", ["/nonexistent/cc", "false"])
def test_broken_compiler_falls_back_to_the_vm_with_a_note(tmp_path, monkeypatch, capsys, cc):
    monkeypatch.setenv("EHOPT_CACHE_DIR", str(tmp_path))
    monkeypatch.setenv("CC", cc)
    monkeypatch.setattr(jit, "_notes_said", set())
    c = jit.compile_functions(_tiny(), name="tiny")
    assert c.backend == "vm" and float(c.functions["twice_sin"](0.5)) == pytest.approx(VALUE)
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "virtual machine" in lines[0] and cc.split("/")[-1] in lines[0]
    assert c.describe().startswith("CasADi virtual machine (")
    with pytest.raises(jit.CompileError):
        jit.compile_functions(_tiny(), name="tiny", backend="native")


def test_two_processes_missing_the_cache_compile_the_library_once(tmp_path, monkeypatch):
    """The compile lock: a second caller waits for the first one's library instead of compiling
    the same source again (flock conflicts between two open files, in one process too)."""
    import threading
    import time

    monkeypatch.setenv("EHOPT_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setattr(jit, "_private_cache", None)
    real, calls = jit._compile, []

    def slow_compile(*args, **kwargs):
        calls.append(1)
        time.sleep(0.5)  # the second caller arrives while this one compiles
        return real(*args, **kwargs)

    monkeypatch.setattr(jit, "_compile", slow_compile)
    results = []

    def build():
        results.append(jit.compile_functions(_tiny(), name="tiny"))

    threads = [threading.Thread(target=build) for _ in range(2)]
    for t in threads:
        t.start()
        time.sleep(0.1)
    for t in threads:
        t.join(60)
    assert len(calls) == 1 and len(results) == 2
    assert sorted(r.cached for r in results) == [False, True]
    assert all(float(r.functions["twice_sin"](0.5)) == pytest.approx(VALUE, abs=1e-12)
               for r in results)


def test_the_session_cache_copies_only_complete_libraries(tmp_path, monkeypatch):
    """tests/conftest.py seeds the session's cache from $EHOPT_CACHE_DIR (CI: what `ehopt
    reproduce` compiled): a complete library is copied and loads from the copy without a compile;
    a damaged one, or one without its checksum, is not copied; the source is never changed."""
    from conftest import _seed

    source, dest = tmp_path / "user", tmp_path / "session"
    dest.mkdir()
    monkeypatch.setenv("EHOPT_CACHE_DIR", str(source))
    monkeypatch.setattr(jit, "_private_cache", None)
    good = jit.compile_functions(_tiny(), name="tiny").library
    x = ca.SX.sym("x")
    other = jit.compile_functions([ca.Function("thrice", [x], [3 * x])], name="other").library
    bare = jit.compile_functions([ca.Function("four", [x], [4 * x])], name="bare").library
    other.write_bytes(other.read_bytes()[:100])  # damaged after its checksum was written
    Path(str(bare) + ".sha256").unlink()
    before = {p.name: p.read_bytes() for p in source.iterdir()}
    assert _seed(str(source), str(dest)) == 1
    assert sorted(p.name for p in dest.iterdir()) == [good.name, good.name + ".sha256"]
    assert {p.name: p.read_bytes() for p in source.iterdir()} == before
    monkeypatch.setenv("EHOPT_CACHE_DIR", str(dest))
    copy = jit.compile_functions(_tiny(), name="tiny")
    assert copy.cached and copy.library == dest / good.name
    assert float(copy.functions["twice_sin"](0.5)) == pytest.approx(VALUE, abs=1e-12)
