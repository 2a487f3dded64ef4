"""The split-half check: two halves of the images must agree within their covariances."""

import dataclasses

import numpy as np

from mirror_factors.calibration.pipeline import calibrate
from mirror_factors.core.cameras import Camera
from mirror_factors.core.simulation import simulate

j, i = np.mgrid[0:6, 0:9]
BOARD = np.column_stack([0.03 * i.ravel() - 0.12, 0.03 * j.ravel() - 0.075, np.zeros(54)])


def _board_views(seed: int, k1: float):
    """20 mirror views of a 9x6 board by a 640x480 camera (f 500 px, radial k1), 0.3 px,
    "auto" sigma, the camera given as PINHOLE (the distortion not modelled)."""
    true = Camera("OPENCV", 640, 480, (500, 500, 320, 240, k1, 0, 0, 0))
    sc = simulate(np.random.default_rng(seed), n_images=20, pixel_sigma=0.3, camera=true,
                  points_in_base=BOARD)
    return dataclasses.replace(sc.observation_set(), pixel_sigma=None,
                               camera=Camera("PINHOLE", 640, 480, (500, 500, 320, 240)))


def test_halves_agree_on_a_correct_model():
    res = calibrate(_board_views(0, 0.0))
    assert "halves_disagree" not in res.quality.codes and res.quality.verdict == "good"


def test_halves_disagree_under_an_unmodelled_distortion():
    # k1 -0.05 (13 px at the image's corners) left out of the model: each half of the
    # mirror tilts biases cam_from_base its own way (split chi-square 57, the tail 27.9)
    obs = _board_views(0, -0.05)
    res = calibrate(obs)
    assert "halves_disagree" in res.quality.codes and res.quality.verdict == "suspect"
    few = calibrate(dataclasses.replace(obs, images=obs.images[:7]))  # 7 images: not made
    assert "halves_disagree" not in few.quality.codes
