"""The simulator's former home: it is :mod:`mirror_factors.core.simulation` now."""

from mirror_factors.core.simulation import *  # noqa: F403
