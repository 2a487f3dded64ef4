"""Shared fixtures: seeded random generators and small simulated scenes."""

import numpy as np
import pytest

from mirror_factors.core.cameras import Camera

CAMERAS = [
    Camera("SIMPLE_PINHOLE", 1024, 768, (600.0, 512.0, 384.0)),
    Camera("PINHOLE", 1024, 768, (610.0, 590.0, 500.0, 390.0)),
    Camera("SIMPLE_RADIAL", 1024, 768, (600.0, 512.0, 384.0, -0.1)),
    Camera("RADIAL", 1024, 768, (600.0, 512.0, 384.0, -0.2, 0.05)),
    Camera("OPENCV", 1024, 768, (600.0, 590.0, 512.0, 384.0, -0.28, 0.07, 0.0008, -0.0006)),
    Camera("OPENCV_FISHEYE", 1024, 768, (400.0, 410.0, 512.0, 384.0, 0.05, -0.01, 0.002, 0.0)),
    Camera("SIMPLE_RADIAL_FISHEYE", 1024, 768, (400.0, 512.0, 384.0, 0.04)),
    Camera("RADIAL_FISHEYE", 1024, 768, (400.0, 512.0, 384.0, 0.04, -0.01)),
]


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
