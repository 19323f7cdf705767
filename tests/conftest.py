"""Shared fixtures: seeded RNG and a quiet session (no Meshcat, no progress).

Tests marked ``realtime`` (pyproject: against the simulated board in real time) must
carry their own ``@pytest.mark.timeout(N)`` (pytest-timeout); collection fails
otherwise, so a new real-time test cannot hang the suite."""

import numpy as np
import pytest

from modelfirst.systems.simulation import Session


def pytest_collection_modifyitems(config, items):
    missing = [
        item.nodeid
        for item in items
        if item.get_closest_marker("realtime") and item.get_closest_marker("timeout") is None
    ]
    if missing:
        raise pytest.UsageError(
            "realtime tests need @pytest.mark.timeout(seconds): " + ", ".join(missing)
        )


@pytest.fixture
def rng():
    return np.random.default_rng(20261212)


@pytest.fixture
def session():
    return Session()
