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
    with pytest.raises(InputError, match="k3"):
        Camera.from_opencv(K, [0.1, 0, 0, 0, 0.3], 1024, 768)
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
])
def test_bad_camera_blocks(block, message):
    with pytest.raises(InputError, match=message):
        Camera.from_dict(json.loads(json.dumps(block)))
