"""SLAM use: a mirror fitted from a rough cam_from_base respects cheirality; the factors
inside ISAM2 beside standard GTSAM factors."""

import gtsam
import numpy as np
import pytest
from conftest import CAMERAS
from factor_scenes import scene
from gtsam.symbol_shorthand import B, M, X

from mirror_factors import (
    MirrorProjectionFactor,
    add_mirror_image,
    initial_mirror,
    normal_distance_from_plane,
)
from mirror_factors.core.geometry import transform_points
from mirror_factors.core.simulation import perturbed, simulate


def test_initial_mirror_from_rough_guesses_faces_the_camera():
    sc = simulate(np.random.default_rng(0), n_images=40)
    cal = sc.camera.calibration()
    rng = np.random.default_rng(1)
    pts = np.array(list(sc.points_in_base.values()))
    fitted = 0
    for obs in sc.observations:
        guess = perturbed(sc.cam_from_base, rng, 20.0, 0.2)
        plane = initial_mirror(guess, np.array(list(obs.values())), pts, cal)
        if plane is None:
            continue
        fitted += 1
        n, d = normal_distance_from_plane(plane)
        p = transform_points(guess, pts)
        assert d > 0 and np.all(p @ n < d)  # camera and points on the mirror's front side
    assert fitted >= 30


def test_add_mirror_image_without_a_fit_says_what_to_do():
    sc = simulate(np.random.default_rng(2), n_images=3)
    cal = sc.camera.calibration()
    pts = np.array(list(sc.points_in_base.values()))
    values = gtsam.Values()
    # a guess that puts the points behind the camera: no mirror can explain them
    values.insert(0, gtsam.Pose3(gtsam.Rot3.Ypr(0.0, np.pi, 0.0), np.array([0, 0, -1.0])))
    graph = gtsam.NonlinearFactorGraph()
    try:
        add_mirror_image(graph, values, np.array(list(sc.observations[0].values())), pts, cal,
                         gtsam.noiseModel.Isotropic.Sigma(2, 1.0), 0, 1)
    except ValueError as e:
        assert "improve that guess" in str(e)
    else:
        n, d = normal_distance_from_plane(values.atOrientedPlane3(1))
        assert d > 0


def test_isam2_two_batches_beside_standard_factors_and_marginals():
    """Mirror factors with a robust kernel, a Between and a Prior factor, solved by ISAM2."""
    cam = CAMERAS[4]
    cal = cam.calibration()
    sc, pts = scene(cam, 7, n_images=10)
    # A standard chain: body pose B(0) in a world, cam_from_base tied to a second variable
    # B(1) by an exactly known BetweenFactor: plain GTSAM factors beside ours.
    world_from_body = gtsam.Pose3(gtsam.Rot3.Ypr(0.3, -0.1, 0.2), [1.0, 2.0, 0.5])
    rel = world_from_body.between(sc.cam_from_base)
    noise = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(1.345),
                                           gtsam.noiseModel.Isotropic.Sigma(2, 0.5))
    params = gtsam.ISAM2Params()
    params.setRelinearizeThreshold(1e-8)  # relinearise every step: converge to the truth
    params.relinearizeSkip = 1
    isam = gtsam.ISAM2(params)
    truth = {X(0): sc.cam_from_base}
    rng = np.random.default_rng(1)
    full = gtsam.NonlinearFactorGraph()
    for batch in (range(0, 5), range(5, 10)):
        graph = gtsam.NonlinearFactorGraph()
        init = gtsam.Values()
        if batch.start == 0:
            graph.add(gtsam.PriorFactorPose3(B(0), world_from_body,
                                             gtsam.noiseModel.Isotropic.Sigma(6, 1e-6)))
            graph.add(gtsam.BetweenFactorPose3(B(0), X(0), rel,
                                               gtsam.noiseModel.Isotropic.Sigma(6, 10.0)))
            init.insert(B(0), world_from_body.retract(1e-3 * rng.normal(size=6)))
            init.insert(X(0), sc.cam_from_base.retract(2e-2 * rng.normal(size=6)))
        for j in batch:
            for i, pid in enumerate(sc.observations[j]):
                graph.add(MirrorProjectionFactor(sc.observations[j][pid], noise, X(0), M(j),
                                                 pts[i], cal))
            init.insert(M(j), sc.mirrors[j].retract(1e-2 * rng.normal(size=3)))
        isam.update(graph, init)
        for _ in range(5):
            isam.update()
        full.push_back(graph)
    est = isam.calculateEstimate()
    pose = est.atPose3(X(0))
    assert pose.equals(truth[X(0)], 1e-6)
    for j in range(10):
        assert est.atOrientedPlane3(M(j)).equals(sc.mirrors[j], 1e-6)
    cov = gtsam.Marginals(full, est).marginalCovariance(X(0))
    assert cov.shape == (6, 6) and np.all(np.linalg.eigvalsh(cov) > 0)


def test_add_mirror_image_checks_everything_before_adding_anything():
    camera = CAMERAS[0]
    sc, pts = scene(camera, 3)  # 4 points: a transposed (3, 4) array is recognisable
    cal = camera.calibration()
    z = np.array(list(sc.observations[0].values()))
    pixel = gtsam.noiseModel.Isotropic.Sigma(2, 1.0)
    robust = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(1.345),
                                            pixel)
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    values.insert(X(0), sc.cam_from_base)
    cases = [
        ((z.T, pts, cal, pixel, X(0), M(0)), "transposed"),
        ((z, pts.T, cal, pixel, X(0), M(0)), "transposed"),
        ((z[:2], pts, cal, pixel, X(0), M(0)), "2 pixels in pixels for 4 points"),
        ((z, pts, cal, pixel, X(0), X(0)), "same key x0"),
        ((z, pts, cal, robust, X(0), M(0)), "point_kernel="),
        ((z, pts, cal, gtsam.noiseModel.Isotropic.Sigma(6, 1.0), X(0), M(0)), "dimension 2"),
    ]
    for args, message in cases:
        with pytest.raises(ValueError, match=message):
            add_mirror_image(graph, values, *args)
    with pytest.raises(ValueError, match="point_keys\\[0\\] are the same key m0"):
        add_mirror_image(graph, values, z, pts, cal, pixel, X(0), M(0),
                         unknown_pixels=[z[0]], point_keys=[M(0)])
    # a failure after the factors were built (no cam_from_base to fit the mirror from)
    with pytest.raises(ValueError, match="needs a cam_from_base value"):
        add_mirror_image(graph, values, z, pts, cal, pixel, X(1), M(0))
    assert graph.size() == 0 and values.size() == 1  # nothing added on the way
    added = add_mirror_image(graph, values, z, pts, camera, pixel, X(0), M(0))
    assert graph.size() == 1 and added.factors[0] is graph.at(0)
    assert added.inserted == (M(0),) and values.atOrientedPlane3(M(0)).equals(added.mirror, 1e-12)


def test_extrinsic_projection_factor_checks_its_calibration_and_keys():
    from mirror_factors import ExtrinsicProjectionFactor

    pixel = gtsam.noiseModel.Isotropic.Sigma(2, 1.0)
    fov = next(c for c in CAMERAS if c.model == "FOV")  # no GTSAM camera for it
    with pytest.raises(ValueError, match="Cal3_S2, Cal3DS2 or Cal3Fisheye"):
        ExtrinsicProjectionFactor([1.0, 2.0], pixel, B(0), X(0), 5, fov)
    with pytest.raises(ValueError, match="same key"):
        ExtrinsicProjectionFactor([1.0, 2.0], pixel, B(0), B(0), 5, CAMERAS[0])
    ExtrinsicProjectionFactor([1.0, 2.0], pixel, B(0), X(0), 5, CAMERAS[0])  # a Camera


def test_add_mirror_image_for_an_incremental_solver_reads_the_current_estimate():
    """ISAM2's new-values container must not hold variables the solver has: cam_from_base
    comes from ``estimate``, only the new mirror goes into ``values``."""
    from mirror_factors import isam2_params, isam2_relinearize

    camera = CAMERAS[0]
    sc, pts = scene(camera, 4, n_images=6)
    pixel = gtsam.noiseModel.Isotropic.Sigma(2, 1.0)
    isam = gtsam.ISAM2(isam2_params())
    estimate = gtsam.Values()
    for j, obs in enumerate(sc.observations):
        graph, new = gtsam.NonlinearFactorGraph(), gtsam.Values()
        if j == 0:  # a rough prior: one image alone does not fix cam_from_base
            guess = sc.cam_from_base.retract(np.full(6, 1e-3))
            new.insert(X(0), guess)
            graph.add(gtsam.PriorFactorPose3(X(0), guess,
                                             gtsam.noiseModel.Isotropic.Sigma(6, 1.0)))
        added = add_mirror_image(graph, new, np.array(list(obs.values())), pts, camera, pixel,
                                 X(0), M(j), estimate=estimate)
        assert added.inserted == (M(j),) and new.size() == (2 if j == 0 else 1)
        assert graph.size() == (2 if j == 0 else 1)
        isam.update(graph, new)
        estimate = isam.calculateEstimate()
    # a second image of a mirror the solver already has: nothing new to insert
    again = add_mirror_image(gtsam.NonlinearFactorGraph(), gtsam.Values(),
                             np.array(list(sc.observations[0].values())), pts, camera, pixel,
                             X(0), M(0), estimate=estimate)
    assert again.inserted == () and again.mirror.equals(estimate.atOrientedPlane3(M(0)), 1e-12)
    assert isam2_relinearize(isam).atPose3(X(0)).equals(sc.cam_from_base, 1e-4)
