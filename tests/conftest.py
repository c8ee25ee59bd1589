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
# inherit the environment).
_SESSION_CACHE = tempfile.mkdtemp(prefix="ehopt-test-cache-")
os.environ["EHOPT_CACHE_DIR"] = _SESSION_CACHE


def pytest_sessionfinish(session, exitstatus):
    shutil.rmtree(_SESSION_CACHE, ignore_errors=True)


@pytest.fixture(scope="session")
def plant():
    from ehopt import PlantParams

    return PlantParams()


@pytest.fixture(scope="session")
def scenarios():
    from ehopt import load_scenario

    return {name: load_scenario(name) for name in ("low-speed", "high-speed")}
