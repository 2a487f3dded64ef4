"""Zhang's initial intrinsics from mirror views: the lens family chosen by the fit."""

import gtsam
import numpy as np
import pytest

from mirror_factors.core.cameras import Camera
from mirror_factors.frontend.zhang import intrinsics_from_mirror_views

_J, _I = np.mgrid[0:7, 0:10]
BOARD = np.column_stack([0.025 * _I.ravel(), 0.025 * _J.ravel(), np.zeros(70)])
MIRRORED = BOARD * [-1.0, 1.0, 1.0]  # the virtual board: a proper view of the x-negated one


def _views(camera: Camera, n: int, seed: int, noise: float = 0.03) -> list[np.ndarray]:
    """The mirrored board (22 x 15 cm) 0.15-0.3 m in front of the camera, tilted 15-35 deg,
    anywhere in a 100 deg field of view (fully in the image), its pixels with ``noise`` px
    of Gaussian noise."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        axis = rng.normal(size=3)
        axis[2] = 0.0
        R = gtsam.Rot3.Rodrigues(np.radians(rng.uniform(15, 35)) * axis / np.linalg.norm(axis))
        z = rng.uniform(0.15, 0.3)
        centre = z * np.array([*np.tan(np.radians(rng.uniform(-50, 50, 2))), 1.0])
        pts = (R.matrix() @ (MIRRORED - MIRRORED.mean(axis=0)).T).T + centre
        uv = camera.pixels_from_points(pts)
        if np.all(np.isfinite(uv)) and camera.in_image(uv, margin=5.0).all():
            out.append(uv + rng.normal(scale=noise, size=uv.shape))
    return out


@pytest.mark.parametrize("camera", [
    Camera("OPENCV_FISHEYE", 1280, 960, (380.0, 380.0, 641.0, 478.0, 0.05, -0.02, 0.01, 0.0)),
    Camera("OPENCV_FISHEYE", 1280, 720, (620.0, 620.0, 640.0, 360.0, -0.03, 0.02, 0.0, 0.0)),
])
def test_a_fisheye_lens_is_fitted_as_one(camera):
    # OpenCV's pinhole model left 0.11-0.5 px of misfit on rendered fisheye views that the
    # estimated pixel sigma then absorbed: calibrations 2-11x beyond their 3-sigma, good
    views = _views(camera, 8, seed=1)
    result = intrinsics_from_mirror_views([BOARD] * len(views), views, camera.width,
                                          camera.height)
    assert result.camera.model == "OPENCV_FISHEYE", result.warnings
    assert result.rms_px < 0.06
    assert np.allclose(result.camera.params[:4], camera.params[:4], rtol=0.01, atol=1.0)
    assert any("fisheye lens" in w for w in result.warnings)


@pytest.mark.parametrize("n", [3, 4, 8])
def test_a_webcam_lens_stays_opencv(n):
    # at 3 views both fits keep k1 alone and the fisheye model won for this barrel lens
    camera = Camera("OPENCV", 640, 480, (520.0, 520.0, 322.0, 238.0, -0.3, 0.1, 0.0, 0.0))
    views = _views(camera, n, seed=2)
    result = intrinsics_from_mirror_views([BOARD] * len(views), views, 640, 480)
    assert result.camera.model == "OPENCV", result.warnings
    if n == 8:
        assert result.rms_px < 0.06
        assert np.allclose(result.camera.params[:4], camera.params[:4], rtol=0.01, atol=1.0)


def test_a_fisheye_fit_that_diverges_is_no_camera():
    # views of no board at all (random pixels): OpenCV's fit diverges or fails; a focal
    # length of -189 282 px raised from Camera, outside any handler
    from mirror_factors.frontend.zhang import _fisheye

    rng = np.random.default_rng(0)
    obj = [(BOARD * [-1.0, 1.0, 0.0]).astype(np.float32)] * 5
    views = [rng.uniform(0, 640, (70, 2)) for _ in range(5)]
    K0 = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])
    out = _fisheye(obj, views, 640, 480, K0)
    assert out is None or (out[0].model == "OPENCV_FISHEYE" and out[0].params[0] > 0)
