"""Shared fixtures: seeded random generators and small simulated scenes."""

import numpy as np
import pytest

from mirror_factors.core.simulation import MODEL_EXAMPLES

CAMERAS = list(MODEL_EXAMPLES.values())


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
