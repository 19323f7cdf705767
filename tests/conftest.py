"""Shared fixtures: seeded RNG and a quiet session (no Meshcat, no progress)."""

import numpy as np
import pytest

from modelfirst.systems.simulation import Session


@pytest.fixture
def rng():
    return np.random.default_rng(20261212)


@pytest.fixture
def session():
    return Session()
