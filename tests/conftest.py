"""Shared fixtures: one fresh compile cache per test session, shared simulators."""

import hashlib
import os
import shutil
import tempfile

import pytest
from hypothesis import settings

# CI (CI=true) replays a fixed set of examples, so a landing never depends on the draw; local runs
# keep drawing new examples, which is where the property tests find bugs.
settings.register_profile("ci", derandomize=True)
if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
    settings.load_profile("ci")

# Tests compile small C libraries into a cache of their own, new for every session: the user's
# $EHOPT_CACHE_DIR is never written to, and only its complete libraries are copied in (_seed
# below; a damaged cache there cannot make tests pass or fail). The subprocess tests share the
# libraries (they inherit the environment). Under pytest-xdist the controller makes the folder
# and its workers (started after this file is read, with its environment) share it: each library
# is compiled once per session, not once per worker (jit.py renames every library into place,
# so two workers compiling the same one at once cannot see a partial file).
_USER_CACHE = os.environ.get("EHOPT_CACHE_DIR")
if os.environ.get("PYTEST_XDIST_WORKER") and os.environ.get("EHOPT_TEST_SESSION_CACHE"):
    _SESSION_CACHE, _OWNER = os.environ["EHOPT_TEST_SESSION_CACHE"], False
else:
    _SESSION_CACHE, _OWNER = tempfile.mkdtemp(prefix="ehopt-test-cache-"), True
    os.environ["EHOPT_TEST_SESSION_CACHE"] = _SESSION_CACHE


def _seed(source: str, dest: str) -> int:
    """Copy the complete libraries of ``source`` into ``dest``; how many were copied.

    CI runs ``ehopt reproduce`` and then the tests with one ``$EHOPT_CACHE_DIR``: the libraries
    reproduce compiled (the PID, paper and corrected single-run loops, ~20 s of compiling) are
    copied, not recompiled. Only a library whose SHA-256 matches the checksum written after it
    is copied (jit.py's own test of completeness), library first and checksum last as jit.py
    writes them; ehopt checks it again when it loads it. A library's name holds the hash of its
    source, compiler, flags and CasADi version, so a copy is only ever loaded for the very code
    it was compiled from. Libraries are copied, never linked: tests that damage a library damage
    the session's copy, never the user's. ``EHOPT_TEST_COLD_CACHE=1`` starts from an empty cache.
    """
    copied = 0
    try:
        names = sorted(os.listdir(source))
    except OSError:
        return 0
    for name in names:
        lib, ck = os.path.join(source, name), os.path.join(source, name + ".sha256")
        if not name.endswith(".so") or not os.path.isfile(lib) or not os.path.isfile(ck):
            continue
        try:
            with open(ck) as fh:
                expected = fh.read().strip()
            with open(lib, "rb") as fh:
                data = fh.read()
            if hashlib.sha256(data).hexdigest() != expected:
                continue
            shutil.copyfile(lib, os.path.join(dest, name))
            shutil.copymode(lib, os.path.join(dest, name))
            shutil.copyfile(ck, os.path.join(dest, name + ".sha256"))
            copied += 1
        except OSError:
            continue
    return copied


if _OWNER and _USER_CACHE and os.environ.get("EHOPT_TEST_COLD_CACHE", "") in ("", "0"):
    _seed(_USER_CACHE, _SESSION_CACHE)
os.environ["EHOPT_CACHE_DIR"] = _SESSION_CACHE


# The longest files first (seconds per file, 2026-12-21): pytest-xdist's --dist loadfile hands
# whole files to the workers, whichever is nearly done next, in collection order (addopts has
# --no-loadscope-reorder; by default xdist would sort files by their number of tests, which says
# little about their time), so the last files decide how long one worker waits for the other.
# test_robust_studies comes after test_montecarlo_answers, which compiles the two kernels of the
# 27-node adaptive law that the rbf_adaptation study needs too (at the same time on the other
# worker it would wait for them). The order only schedules: a stale list costs balance, never a
# result; the files not named follow in alphabetical order, and tests keep their order in a file.
FIRST = ("test_cli_robust.py", "test_montecarlo_answers.py", "test_studies.py",
         "test_benchmarks.py", "test_verify.py", "test_soundness.py", "test_tune.py",
         "test_robust_studies.py", "test_accuracy.py", "test_verify_input.py", "test_rig.py",
         "test_tune_studies.py", "test_identify.py", "test_identify_start_check.py",
         "test_interval.py", "test_reproduce.py",
         "test_layering.py", "test_robust_sensitivity.py", "test_montecarlo.py",
         "test_montecarlo_fallback.py", "test_figures.py", "test_redteam.py",
         "test_output_columns.py")


def pytest_collection_modifyitems(session, config, items):
    rank = {name: i for i, name in enumerate(FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: order kept within


def pytest_sessionfinish(session, exitstatus):
    if _OWNER:
        shutil.rmtree(_SESSION_CACHE, ignore_errors=True)


@pytest.fixture(scope="session")
def plant():
    from ehopt import PlantParams

    return PlantParams()


@pytest.fixture(scope="session")
def scenarios():
    from ehopt import load_scenario

    return {name: load_scenario(name) for name in ("low-speed", "high-speed")}
