import json

import cv2
import gtsam
import numpy as np
import pytest
from conftest import CAMERAS

from mirror_factors.core.cameras import Camera
from mirror_factors.errors import InputError


@pytest.mark.parametrize("camera", CAMERAS, ids=lambda c: c.model)
def test_gtsam_calibration_matches_pycolmap(camera, rng):
    cal = camera.calibration()
    pts = np.column_stack([rng.uniform(-0.5, 0.5, (50, 2)), np.ones(50)])
    expected = camera.colmap.img_from_cam(pts)
    got = np.array([cal.uncalibrate(p[:2]) for p in pts])
    np.testing.assert_allclose(got, expected, atol=1e-7)
    # and back: pycolmap's undistortion inverts GTSAM's projection
    np.testing.assert_allclose(camera.normalized_from_pixels(got), pts[:, :2], atol=1e-6)


@pytest.mark.parametrize("model", ["OPENCV", "OPENCV_FISHEYE", "RADIAL"])
def test_numerical_projection_derivative_matches_gtsam_analytic(model, rng):
    """pycolmap-projected models differentiate by central differences; on the models GTSAM
    has too, that derivative is within 1e-7 (relative) of GTSAM's analytic one."""
    from mirror_factors.core.cameras import ColmapCalibration

    camera = next(c for c in CAMERAS if c.model == model)
    colmap = ColmapCalibration(camera.colmap)
    xy = rng.uniform(-0.6, 0.6, (40, 2))
    uv, Dp = colmap.uncalibrate_batch(xy)
    cal = camera.calibration()
    for i in range(len(xy)):
        D = np.zeros((2, 2), order="F")
        np.testing.assert_allclose(uv[i], cal.uncalibrate(xy[i], None, D), atol=1e-7)
        np.testing.assert_allclose(Dp[i], D, rtol=1e-7, atol=1e-7 * np.abs(D).max())


def test_every_colmap_perspective_and_fisheye_model_is_supported():
    import pycolmap

    from mirror_factors.core.cameras import SUPPORTED_MODELS

    names = {m.name for m in pycolmap.CameraModelId.__members__.values()} - {"INVALID"}
    assert names - set(SUPPORTED_MODELS) == {"EQUIRECTANGULAR"}  # spherical: not a lens
    assert {c.model for c in CAMERAS} == set(SUPPORTED_MODELS)


def test_model_classes():
    kinds = {c.model: type(c.calibration()) for c in CAMERAS}
    assert kinds["PINHOLE"] is gtsam.Cal3_S2
    assert kinds["OPENCV"] is gtsam.Cal3DS2
    assert kinds["OPENCV_FISHEYE"] is gtsam.Cal3Fisheye


def test_from_opencv_matrix_and_distortion():
    K = np.array([[600.0, 0, 512], [0, 590, 384], [0, 0, 1]])
    cam = Camera.from_opencv(K, [-0.2, 0.05, 0.001, 0.002, 0.0], 1024, 768)
    assert cam.model == "OPENCV" and cam.params == (600, 590, 512, 384, -0.2, 0.05, 0.001, 0.002)
    assert Camera.from_opencv(K, None, 1024, 768).model == "PINHOLE"
    assert Camera.from_opencv(K, [0.1, 0, 0, 0], 1024, 768, fisheye=True).model == \
        "OPENCV_FISHEYE"
    # projection agrees with OpenCV's own
    p = np.array([[0.1, -0.2, 1.0], [0.3, 0.25, 1.2]])
    uv, _ = cv2.projectPoints(p, np.zeros(3), np.zeros(3), K, np.array([-0.2, 0.05, 0.001, 0.002]))
    np.testing.assert_allclose(cam.pixels_from_points(p), uv.reshape(-1, 2), atol=1e-6)
    # k3 (OpenCV's default 5-term vector) and the rational k4-k6: COLMAP's FULL_OPENCV
    for d in ([-0.2, 0.05, 0.001, 0.002, 0.3], [-0.2, 0.05, 0.001, 0.002, 0.3, 0.1, 0.02, 0.2],
              [-0.2, 0.05, 0.001, 0.002, 0.3, 0.1, 0.02, 0.2, 0, 0, 0, 0]):
        full = Camera.from_opencv(K, d, 1024, 768)
        assert full.model == "FULL_OPENCV"
        dd = np.zeros(8)
        dd[: min(len(d), 8)] = d[:8]
        uv, _ = cv2.projectPoints(p, np.zeros(3), np.zeros(3), K, dd)
        np.testing.assert_allclose(full.pixels_from_points(p), uv.reshape(-1, 2), atol=1e-6)
    with pytest.raises(InputError, match="thin-prism"):
        Camera.from_opencv(K, [0.1, 0, 0, 0, 0.3, 0, 0, 0, 0.01, 0, 0, 0], 1024, 768)
    with pytest.raises(InputError, match="length 6"):
        Camera.from_opencv(K, [0.1] * 6, 1024, 768)
    K_skew = K.copy()
    K_skew[0, 1] = 2.0
    with pytest.raises(InputError, match="skew"):
        Camera.from_opencv(K_skew, None, 1024, 768)


@pytest.mark.parametrize("block, message", [
    ({"model": "FOO", "width": 10, "height": 10, "params": [1, 2, 3]}, "not supported"),
    ({"model": "PINHOLE", "width": 10, "height": 10, "params": [1, 2, 3]}, "takes 4 params"),
    ({"model": "PINHOLE", "width": 10, "height": 10, "params": [1, float("nan"), 3, 4]},
     "finite"),
    ({"model": "PINHOLE", "width": 0, "height": 10, "params": [1, 1, 3, 4]}, "positive"),
    ({"model": "PINHOLE", "width": 10, "height": 10, "params": [-5, 1, 3, 4]}, "focal"),
    ({"model": "PINHOLE", "width": 10, "params": [1, 1, 3, 4]}, "missing field"),
    ({"model": "PINHOLE", "width": 1024, "height": 768, "params": [5, 5, 512, 384]},
     "below 0.01 of its size"),
    ({"model": "PINHOLE", "width": 1024, "height": 768, "params": [1e9, 1e9, 512, 384]},
     "above 1000x its size"),
    ({"model": "PINHOLE", "width": 2**21, "height": 768, "params": [800, 800, 512, 384]},
     "at most 1048576 px"),
])
def test_bad_camera_blocks(block, message):
    with pytest.raises(InputError, match=message):
        Camera.from_dict(json.loads(json.dumps(block)))
