"""The factors inside plain GTSAM machinery, against an independent measurement model."""

import gtsam
import numpy as np
import pytest
from conftest import CAMERAS
from factor_scenes import UNIT2, independent_pixels, rel_err, scene, values_for
from gtsam.symbol_shorthand import M, P, X
from gtsam.utils.numerical_derivative import numericalDerivative11

from mirror_factors import (
    CheiralityError,
    MirrorImageFactor,
    MirrorLandmarkFactor,
    MirrorProjectionFactor,
    VectorKernel,
)
from mirror_factors.core.geometry import normal_distance_from_plane


@pytest.mark.parametrize("camera", CAMERAS, ids=lambda c: c.model)
def test_residual_and_jacobians(camera):
    cal = camera.calibration()
    for seed in range(10):
        sc, pts = scene(camera, seed)
        rng = np.random.default_rng(100 + seed)
        pose = sc.cam_from_base.retract(1e-2 * rng.normal(size=6))
        plane = sc.mirrors[0].retract(1e-2 * rng.normal(size=3))
        z = rng.uniform(100, 900, 2)
        expected = independent_pixels(camera, pose, plane, pts)
        for i, p in enumerate(pts):
            f = MirrorProjectionFactor(z, UNIT2, X(0), M(0), p, cal)
            v = values_for(pose, plane, p)
            assert isinstance(f, gtsam.NonlinearFactor)
            np.testing.assert_allclose(f.unwhitenedError(v), expected[i] - z, atol=1e-6)
            A, _ = f.linearize(v).jacobian()
            H_pose = numericalDerivative11(
                lambda x, f=f, pl=plane: f.unwhitenedError(values_for(x, pl)), pose)
            H_plane = numericalDerivative11(
                lambda x, f=f, po=pose: f.unwhitenedError(values_for(po, x)), plane)
            assert rel_err(A[:, :6], H_pose) < 1e-5
            assert rel_err(A[:, 6:9], H_plane) < 1e-5
            g = MirrorLandmarkFactor(z, UNIT2, X(0), M(0), P(0), cal)
            np.testing.assert_allclose(g.unwhitenedError(v), expected[i] - z, atol=1e-6)
            A, _ = g.linearize(v).jacobian()
            H_point = numericalDerivative11(
                lambda x, g=g, po=pose, pl=plane: g.unwhitenedError(values_for(po, pl, x)), p)
            assert rel_err(A[:, 9:12], H_point) < 1e-5
            assert rel_err(A[:, :6], H_pose) < 1e-5


@pytest.mark.parametrize("camera", CAMERAS[:1] + CAMERAS[4:6], ids=lambda c: c.model)
def test_image_factor_equals_point_factors(camera):
    cal = camera.calibration()
    sc, pts = scene(camera, 3)
    z = np.array(list(sc.observations[0].values())) + 0.5
    v = values_for(sc.cam_from_base.retract(np.full(6, 1e-3)), sc.mirrors[0])
    big = MirrorImageFactor(z, gtsam.noiseModel.Isotropic.Sigma(2 * len(pts), 1.0), X(0), M(0),
                            pts, cal)
    small = [MirrorProjectionFactor(z[i], UNIT2, X(0), M(0), pts[i], cal)
             for i in range(len(pts))]
    np.testing.assert_allclose(big.unwhitenedError(v),
                               np.concatenate([f.unwhitenedError(v) for f in small]))
    A, _ = big.linearize(v).jacobian()
    np.testing.assert_allclose(A, np.vstack([f.linearize(v).jacobian()[0] for f in small]),
                               atol=1e-9)
    assert np.isclose(big.error(v), sum(f.error(v) for f in small))


def test_invalid_points_are_finite_with_zero_jacobian():
    cam = CAMERAS[1]
    cal = cam.calibration()
    sc, pts = scene(cam, 0)
    plane = sc.mirrors[0]
    n, d = normal_distance_from_plane(plane)
    beyond = sc.cam_from_base.transformTo((d + 0.2) * n)  # behind the mirror
    # A point whose reflection lands behind the camera (z = -1 in the camera frame).
    from mirror_factors.core.geometry import reflect_points

    behind_cam = sc.cam_from_base.transformTo(reflect_points([[0.1, 0.0, -1.0]], n, d)[0])
    for p in (beyond, behind_cam):
        f = MirrorProjectionFactor([1.0, 2.0], UNIT2, X(0), M(0), p, cal)
        v = values_for(sc.cam_from_base, plane)
        e = f.unwhitenedError(v)
        assert np.all(np.isfinite(e)) and np.allclose(e, 2 * cal.fx())
        A, _ = f.linearize(v).jacobian()
        assert np.all(A == 0)
        strict = MirrorProjectionFactor([1.0, 2.0], UNIT2, X(0), M(0), p, cal,
                                        throw_cheirality=True)
        with pytest.raises(CheiralityError):
            strict.unwhitenedError(v)


def test_bad_construction():
    cal = CAMERAS[1].calibration()
    with pytest.raises(ValueError, match="dimension"):
        MirrorProjectionFactor([1, 2], gtsam.noiseModel.Unit.Create(3), X(0), M(0), [0, 0, 0],
                               cal)
    with pytest.raises(ValueError, match="finite"):
        MirrorProjectionFactor([np.nan, 2], UNIT2, X(0), M(0), [0, 0, 0], cal)
    with pytest.raises(ValueError, match="shape"):
        MirrorImageFactor(np.zeros((2, 2)), gtsam.noiseModel.Unit.Create(4), X(0), M(0),
                          np.zeros((2, 2)), cal)
    cauchy = VectorKernel("cauchy", 2.3849)
    for sigmas in ([1.0, 1.0, 1.0, 1.001], [1.0, np.nan, 1.0, 1.0]):  # not isotropic
        with pytest.raises(ValueError, match="isotropic"):
            MirrorImageFactor(np.zeros((2, 2)), gtsam.noiseModel.Diagonal.Sigmas(
                np.array(sigmas)), X(0), M(0), np.eye(3)[:2], cal, point_kernel=cauchy)


def test_levenberg_marquardt_and_dogleg_recover_truth():
    cam = CAMERAS[0]
    cal = cam.calibration()
    sc, pts = scene(cam, 11, n_images=6)
    graph = gtsam.NonlinearFactorGraph()
    init = gtsam.Values()
    rng = np.random.default_rng(2)
    init.insert(X(0), sc.cam_from_base.retract(1e-2 * rng.normal(size=6)))
    for j, obs in enumerate(sc.observations):
        z = np.array(list(obs.values()))
        graph.add(MirrorImageFactor(z, gtsam.noiseModel.Isotropic.Sigma(2 * len(z), 1.0),
                                    X(0), M(j), pts, cal))
        init.insert(M(j), sc.mirrors[j].retract(1e-2 * rng.normal(size=3)))
    for opt in (gtsam.LevenbergMarquardtOptimizer, gtsam.GaussNewtonOptimizer,
                gtsam.DoglegOptimizer):
        est = opt(graph, init).optimize()
        assert est.atPose3(X(0)).equals(sc.cam_from_base, 1e-6), opt.__name__


def test_shapes_counts_and_keys_are_checked_in_the_users_terms():
    """A transposed array, a pixel count other than the point count or one key for two
    variables is one ValueError naming it (a transposed (2, N) array used to be reshaped
    silently, pairing the wrong pixels with the points)."""
    camera = CAMERAS[0]
    cal = camera.calibration()
    sc, pts = scene(camera, 1)
    z = np.array(list(sc.observations[0].values()))
    noise = gtsam.noiseModel.Isotropic.Sigma(2 * len(z), 1.0)
    cases = [
        ((z.T, noise, X(0), M(0), pts, cal), r"measured .*\(2, 4\) .*transposed.*measured\.T"),
        ((z, noise, X(0), M(0), pts.T, cal), r"points_in_base .*\(3, 4\).*transposed"),
        ((z[:3], gtsam.noiseModel.Isotropic.Sigma(6, 1.0), X(0), M(0), pts, cal),
         "3 pixels in measured for 4 points"),
        ((z, noise, X(0), X(0), pts, cal), "cam_from_base_key and mirror_key are the same "
                                           "key x0"),
        ((z, gtsam.noiseModel.Isotropic.Sigma(6, 1.0), X(0), M(0), pts, cal),
         "dimension 6, the factor needs 8"),
    ]
    for args, message in cases:
        with pytest.raises(ValueError, match=message):
            MirrorImageFactor(*args)
    with pytest.raises(ValueError, match="mirror_key and point_key are the same key m0"):
        MirrorLandmarkFactor(z[0], UNIT2, X(0), M(0), M(0), cal)
    with pytest.raises(ValueError, match="one row"):
        MirrorProjectionFactor(z, UNIT2, X(0), M(0), pts[0], cal)
    with pytest.raises(ValueError, match="intrinsics_key are the same key"):
        from mirror_factors.core.intrinsics import IntrinsicsModel

        MirrorImageFactor(z, noise, X(0), M(0), pts, cal,
                          intrinsics=IntrinsicsModel(camera, ["focal"]), intrinsics_key=M(0))


def test_a_camera_is_accepted_as_the_calibration_and_factors_name_themselves():
    camera = CAMERAS[1]
    sc, pts = scene(camera, 2)
    z = np.array(list(sc.observations[0].values())) + 0.3
    v = values_for(sc.cam_from_base, sc.mirrors[0])
    noise = gtsam.noiseModel.Isotropic.Sigma(2 * len(z), 1.0)
    by_camera = MirrorImageFactor(z, noise, X(0), M(0), pts, camera)
    by_calibration = MirrorImageFactor(z, noise, X(0), M(0), pts, camera.calibration())
    np.testing.assert_allclose(by_camera.unwhitenedError(v), by_calibration.unwhitenedError(v))
    # one calibration per camera: factors of one camera share a projector (batched together)
    assert MirrorImageFactor(z, noise, X(0), M(1), pts, camera).projector() \
        is by_camera.projector()
    with pytest.raises(TypeError, match="must be a mirror_factors.Camera"):
        MirrorImageFactor(z, noise, X(0), M(0), pts, "camera.txt")
    assert repr(by_camera) == "MirrorImageFactor(x0, m0: 4 pixel(s))"
    assert repr(MirrorLandmarkFactor(z[0], UNIT2, X(0), M(0), P(0), camera)) == \
        "MirrorLandmarkFactor(x0, m0, p0: 1 pixel(s))"
    assert "Overloaded function" not in MirrorImageFactor.__init__.__doc__
