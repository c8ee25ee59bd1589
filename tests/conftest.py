"""Shared fixtures: one compile cache per test session, shared simulators."""

import os
import tempfile

import pytest

# Tests compile small C libraries; keep them out of the user's cache but share them across tests.
os.environ.setdefault("EHOPT_CACHE_DIR", os.path.join(tempfile.gettempdir(), "ehopt-test-cache"))


@pytest.fixture(scope="session")
def plant():
    from ehopt import PlantParams

    return PlantParams()


@pytest.fixture(scope="session")
def scenarios():
    from ehopt import load_scenario

    return {name: load_scenario(name) for name in ("low-speed", "high-speed")}
