"""Refined intrinsics: only what the views determine over the whole image, the rest held."""

import dataclasses
import re

import numpy as np

from mirror_factors.calibration.pipeline import calibrate
from mirror_factors.calibration.results import result_dict
from mirror_factors.core.cameras import Camera
from mirror_factors.core.intrinsics import IntrinsicsModel, projection_spread
from mirror_factors.core.simulation import simulate

ALL = ("focal", "principal", "distortion")
j, i = np.mgrid[0:3, 0:5]
BOARD = np.column_stack([0.04 * i.ravel() - 0.08, 0.04 * j.ravel() - 0.04, np.zeros(15)])


def _capture(model: str, seed: int, images: int, k1_given: float):
    """Mirror views of a 5x3-corner board by a 1280x720 camera (k1 -0.1, k2 0.02), 0.3 px,
    "auto" sigma; the camera given with ``k1_given``."""
    extra = (0.0,) * (2 if model == "OPENCV" else 6)
    true = Camera(model, 1280, 720, (900, 900, 640, 360, -0.1, 0.02, 0, 0) + extra[2:])
    given = Camera(model, 1280, 720, (900, 900, 640, 360, k1_given, 0.02, 0, 0) + extra[2:])
    sc = simulate(np.random.default_rng(seed), n_images=images, pixel_sigma=0.3,
                  camera=true, points_in_base=BOARD, rotation_deg=25)
    return dataclasses.replace(sc.observation_set(), pixel_sigma=None, camera=given)


def test_projection_spread_is_zero_for_a_known_camera_and_grows_with_its_covariance():
    cam = Camera("OPENCV", 1280, 720, (900, 900, 640, 360, -0.1, 0.02, 0, 0))
    model = IntrinsicsModel(cam, ("focal",))
    spread, deviation = projection_spread(model, model.initial(), np.zeros((2, 2)), cam)
    assert spread == 0.0 and deviation < 1e-6
    # fx known to 1 px (1 sigma): 3-sigma 3 x 640 / 900 px at the image's left and right
    spread, _ = projection_spread(model, model.initial(), np.diag([1.0, 0.0]), cam)
    assert 1.5 < spread < 3.0
    assert IntrinsicsModel(cam, ALL, held=("k2", "p2")).names == ["fx", "fy", "cx", "cy",
                                                                  "k1", "p1"]


def test_an_overfitted_lens_model_is_held_and_never_called_good():
    # FULL_OPENCV from 4 poses of 15 corners: all terms free, k1..k6 came out at 13, -18,
    # -25, 13, -13, -32 with a whole-image 3-sigma of 310 px, and the verdict was good
    res = calibrate(_capture("FULL_OPENCV", 1, 4, -0.1), refine_intrinsics=ALL)
    held = res.uncertainty.held_parameters
    assert {"k3", "k4", "k5", "k6"} <= set(held)
    assert not set(held) & set(res.uncertainty.refined_parameters)
    params = dict(zip(["fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6"],
                      res.estimate.camera.params, strict=True))
    assert all(params[n] == res.estimate.camera_given.params[k] for k, n in
               enumerate(params) if n in held)
    assert any("held at their input values" in w for w in res.data.warnings)
    assert res.quality.verdict == "suspect" and "intrinsics_undetermined" in res.quality.codes
    entry = result_dict(res)["camera"]
    assert entry["held"] == held and not set(held) & set(entry["refined"])


def test_a_term_the_data_reject_is_not_held():
    # the given k1 is 0 where the lens has -0.1: holding it would worsen the fit
    res = calibrate(_capture("OPENCV", 3, 8, 0.0), refine_intrinsics=ALL)
    assert "k1" in res.uncertainty.refined_parameters
    assert "k1" not in res.uncertainty.held_parameters
    assert abs(res.estimate.camera.params[4] + 0.1) < 0.03
    assert any("k1 stays free" in w for w in res.data.warnings)


def test_the_hold_note_the_verdict_and_the_reported_covariance_agree():
    # the holds stop, the warning says and the verdict judges by one figure: the whole-image
    # 3-sigma of the covariance reported (every requested term free at the held estimate)
    obs = _capture("OPENCV", 3, 8, 0.0)
    res = calibrate(obs, refine_intrinsics=ALL)
    held = res.uncertainty.held_parameters
    assert held and "intrinsics_undetermined" in res.quality.codes
    note = next(w for w in res.data.warnings if "held at their input values" in w)
    said = re.search(r"camera written is ([\d.]+) px 3-sigma over the whole image, ([\d.]+) px",
                     note).groups()
    reason = str(next(r for r in res.quality.reasons if r.code == "intrinsics_undetermined"))
    judged = re.search(r"by up to ([\d.]+) px, within its own 3-sigma of ([\d.]+) px",
                       reason).groups()
    assert said == judged[::-1]
    model = IntrinsicsModel(obs.camera, ALL)
    cov = res.uncertainty.camera[np.ix_(model.free, model.free)]
    spread, deviation = projection_spread(
        model, np.asarray(res.estimate.camera.params)[model.free], cov, obs.camera)
    assert f"{spread:.3g}" == said[0] and f"{deviation:.3g}" == said[1]
    # the a posteriori sigma's dof counts the held terms as estimated, as the covariance does
    inliers = sum(len(img.point_ids) for img, u in zip(obs.images, res.data.used, strict=True)
                  if u) - len(res.data.outliers)
    assert res.sigmas.dof == 2 * inliers - 6 - 3 * sum(res.data.used) - len(model.names)
