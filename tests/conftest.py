"""Shared fixtures: one fresh compile cache per test session, shared simulators."""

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

# Tests compile small C libraries into a cache of their own, fresh for every session: the user's
# $EHOPT_CACHE_DIR never leaks in (a damaged or stale user cache cannot make tests pass or fail),
# every session exercises cold compiles, and the subprocess tests share the libraries (they
# inherit the environment). Under pytest-xdist the controller makes the folder and its workers
# (started after this file is read, with its environment) share it: each library is compiled
# once per session, not once per worker (jit.py renames every library into place, so two
# workers compiling the same one at once cannot see a partial file).
if os.environ.get("PYTEST_XDIST_WORKER") and os.environ.get("EHOPT_TEST_SESSION_CACHE"):
    _SESSION_CACHE, _OWNER = os.environ["EHOPT_TEST_SESSION_CACHE"], False
else:
    _SESSION_CACHE, _OWNER = tempfile.mkdtemp(prefix="ehopt-test-cache-"), True
    os.environ["EHOPT_TEST_SESSION_CACHE"] = _SESSION_CACHE
os.environ["EHOPT_CACHE_DIR"] = _SESSION_CACHE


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
