"""The compiled-code cache heals itself: damaged libraries, unusable folders, broken compilers.

Every case runs in a subprocess: loading a truncated library killed the process with SIGBUS
before the cache verified what it loads.
"""

import os
import subprocess
import sys
from pathlib import Path

import pytest

# A tiny library: compiled in ~0.1 s, so each case pays mostly the interpreter start.
SCRIPT = r"""
import casadi as ca, sys
from ehopt.jit import compile_functions
x = ca.SX.sym("x")
f = ca.Function("twice_sin", [x], [2 * ca.sin(x)])
c = compile_functions([f], name="tiny")
print(c.backend, c.cached, float(c.functions["twice_sin"](0.5)), c.library or "-")
"""


def _run(env_changes: dict, cache: Path | None = None) -> subprocess.CompletedProcess:
    env = os.environ.copy()
    if cache is not None:
        env["EHOPT_CACHE_DIR"] = str(cache)
    env.update(env_changes)
    return subprocess.run(
        [sys.executable, "-c", SCRIPT], capture_output=True, text=True, env=env, timeout=120
    )


def _fields(proc):
    assert proc.returncode == 0, proc.stderr
    backend, cached, value, library = proc.stdout.split()
    assert abs(float(value) - 0.958851077208406) < 1e-12
    return backend, cached == "True", library


@pytest.fixture(scope="module")
def tiny_cache(tmp_path_factory):
    """A cache holding the tiny library, compiled cold once (the cold-compile path)."""
    cache = tmp_path_factory.mktemp("jit-cache")
    proc = _run({}, cache)
    backend, cached, library = _fields(proc)
    assert backend == "native" and not cached and proc.stderr == ""
    assert Path(library + ".sha256").exists()
    backend, cached, _ = _fields(_run({}, cache))
    assert backend == "native" and cached
    return cache, Path(library)


def _half(data: bytes) -> bytes:
    return data[: len(data) // 2]


@pytest.mark.parametrize(
    "damage",
    [
        pytest.param(_half, id="cut-in-half"),
        pytest.param(lambda data: b"", id="empty"),
        pytest.param(lambda data: os.urandom(len(data)), id="garbage"),
        pytest.param(None, id="checksum-missing"),
    ],
)
def test_damaged_library_is_recompiled_once_with_a_note(tiny_cache, damage):
    cache, library = tiny_cache
    good = library.read_bytes()
    if damage is None:
        library.with_name(library.name + ".sha256").unlink()
    else:
        library.write_bytes(damage(good))
    proc = _run({}, cache)
    backend, cached, _ = _fields(proc)
    assert backend == "native" and not cached
    notes = proc.stderr.strip().splitlines()
    assert len(notes) == 1 and "is damaged" in notes[0] and "recompiling" in notes[0]
    assert "Traceback" not in proc.stderr
    # healed: the next run loads from the cache silently
    proc = _run({}, cache)
    assert _fields(proc)[:2] == ("native", True) and proc.stderr == ""


@pytest.mark.parametrize(
    "cache_of",
    [
        pytest.param(lambda tmp: tmp / "a-file" / "cache", id="under-a-file"),
        pytest.param(lambda tmp: tmp / "a-file", id="a-file"),
        pytest.param(lambda tmp: Path("/proc/ehopt-cache"), id="under-proc"),
    ],
)
def test_unusable_cache_folder_falls_back_to_a_private_cache(tmp_path, cache_of):
    (tmp_path / "a-file").write_text("not a folder")
    proc = _run({}, cache_of(tmp_path))
    backend, _, library = _fields(proc)
    assert backend == "native"
    assert "unusable" in proc.stderr and "private temporary cache" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    assert not Path(library).exists()  # the private cache went with the process


@pytest.mark.parametrize("cc", ["/nonexistent/cc", "false"])
def test_broken_compiler_falls_back_to_the_vm_with_a_note(tmp_path, cc):
    proc = _run({"CC": cc}, tmp_path)
    backend, _, _ = _fields(proc)
    assert backend == "vm"
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "virtual machine" in lines[0] and cc.split("/")[-1] in lines[0]
