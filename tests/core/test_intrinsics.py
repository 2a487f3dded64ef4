"""Intrinsics as a variable: the factor's third Jacobian, the batch, and every model."""

import gtsam
import numpy as np
import pytest
from conftest import CAMERAS
from gtsam.symbol_shorthand import K, M, X

from mirror_factors import BatchedGraph, MirrorImageFactor
from mirror_factors.core.cameras import Camera
from mirror_factors.core.intrinsics import IntrinsicsModel
from mirror_factors.core.simulation import simulate
from mirror_factors.errors import InputError


def setup(camera, groups, seed=0):
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-0.1, 0.1, (5, 3))
    sc = simulate(rng, n_images=3, pixel_sigma=0.0, camera=camera, points_in_base=pts,
                  rotation_deg=20.0)
    model = IntrinsicsModel(camera, groups)
    z = np.array(list(sc.observations[0].values())) + rng.normal(size=(5, 2))
    v = gtsam.Values()
    v.insert(X(0), sc.cam_from_base.retract(1e-2 * rng.normal(size=6)))
    v.insert(M(0), sc.mirrors[0].retract(1e-2 * rng.normal(size=3)))
    theta = model.initial() * (1 + 1e-3 * rng.normal(size=model.dim))
    v.insert(K(0), theta)
    noise = gtsam.noiseModel.Isotropic.Sigma(10, 0.7)
    f = MirrorImageFactor(z, noise, X(0), M(0), pts, camera.calibration(), intrinsics=model,
                          intrinsics_key=K(0))
    return f, v, model, z, pts, noise


@pytest.mark.parametrize("camera", CAMERAS, ids=lambda c: c.model)
def test_intrinsics_jacobian_matches_numerical(camera):
    groups = ("focal", "principal") + (("distortion",) if len(
        camera.colmap.extra_params_idxs()) else ())
    f, v, model, z, pts, noise = setup(camera, groups)
    A, b = f.linearize(v).jacobian()
    theta = v.atVector(K(0))
    # at the given intrinsics the factor is the plain one of the camera at theta
    plain = MirrorImageFactor(z, noise, X(0), M(0), pts, model.camera_at(theta).calibration())
    np.testing.assert_allclose(f.unwhitenedError(v), plain.unwhitenedError(v), atol=1e-6)
    np.testing.assert_allclose(A[:, :9], plain.linearize(v).jacobian()[0], rtol=1e-5,
                               atol=1e-6 * np.abs(A[:, :9]).max())
    num = np.empty((len(b), model.dim))
    for k in range(model.dim):
        h = 1e-5 * max(abs(theta[k]), 1.0)
        side = []
        for sign in (1.0, -1.0):
            w = gtsam.Values(v)
            t = theta.copy()
            t[k] += sign * h
            w.update(K(0), t)
            side.append(f.whitenedError(w))
        num[:, k] = (side[0] - side[1]) / (2 * h)
    got = A[:, 9:]
    scale = np.maximum(np.abs(num).max(axis=0), 1e-3 * np.abs(num).max())
    assert np.all(np.abs(got - num) <= 1e-4 * np.maximum(scale, 1e-9)), (got - num) / scale


def test_batched_graph_with_intrinsics_equals_gtsam():
    camera = next(c for c in CAMERAS if c.model == "OPENCV")
    f, v, model, z, pts, noise = setup(camera, ("focal", "distortion"))
    graph = gtsam.NonlinearFactorGraph()
    graph.add(f)
    graph.add(gtsam.PriorFactorPose3(X(0), v.atPose3(X(0)), gtsam.noiseModel.Unit.Create(6)))
    batched = BatchedGraph(graph)
    assert batched.batched_factors == 1
    assert np.isclose(batched.error(v), graph.error(v), rtol=1e-12)
    H, eta = batched.linearize(v).hessian()
    H0, eta0 = graph.linearize(v).hessian()
    np.testing.assert_allclose(H, H0, rtol=1e-9, atol=1e-9 * np.abs(H0).max())
    np.testing.assert_allclose(eta, eta0, rtol=1e-9, atol=1e-9 * np.abs(eta0).max())


def test_bad_groups():
    camera = next(c for c in CAMERAS if c.model == "SIMPLE_FISHEYE")
    with pytest.raises(InputError, match="no distortion"):
        IntrinsicsModel(camera, ["distortion"])
    with pytest.raises(InputError, match="some of focal"):
        IntrinsicsModel(camera, ["zoom"])


def test_extended_camera_keeps_the_projection_and_refuses_to_lose_terms():
    from mirror_factors.core.intrinsics import extended_camera

    pinhole = Camera("PINHOLE", 800, 600, (500.0, 510.0, 400.0, 300.0))
    opencv = extended_camera(pinhole, "OPENCV")
    assert opencv.params == (500.0, 510.0, 400.0, 300.0, 0.0, 0.0, 0.0, 0.0)
    xy = np.array([[0.1, -0.2], [0.3, 0.25]])
    np.testing.assert_allclose(opencv.pixels_from_points(np.column_stack([xy, [1, 1]])),
                               pinhole.pixels_from_points(np.column_stack([xy, [1, 1]])))
    assert extended_camera(pinhole, "PINHOLE") is pinhole
    with pytest.raises(InputError, match="one focal length"):
        extended_camera(pinhole, "SIMPLE_RADIAL")
    with pytest.raises(InputError, match="no place"):
        extended_camera(opencv.__class__("OPENCV", 800, 600, (*opencv.params[:4], 0.1, 0, 0, 0)),
                        "PINHOLE")
