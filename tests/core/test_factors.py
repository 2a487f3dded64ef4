"""The factors inside plain GTSAM machinery, against an independent measurement model."""

import gtsam
import numpy as np
import pytest
from conftest import CAMERAS
from gtsam.symbol_shorthand import B, M, P, X
from gtsam.utils.numerical_derivative import numericalDerivative11

from mirror_factors import (
    CheiralityError,
    MirrorImageFactor,
    MirrorLandmarkFactor,
    MirrorProjectionFactor,
    VectorKernel,
)
from mirror_factors.core.geometry import mirror_matrix, normal_distance_from_plane
from mirror_factors.core.simulation import simulate

UNIT2 = gtsam.noiseModel.Unit.Create(2)


def independent_pixels(camera, pose, plane, points):
    """Eq. (5) with 4x4 matrices, then pycolmap's projection: shares no code with the factor."""
    n, d = normal_distance_from_plane(plane)
    T = mirror_matrix(n, d) @ pose.matrix()
    ph = np.column_stack([points, np.ones(len(points))]) @ T.T
    return camera.colmap.img_from_cam(np.ascontiguousarray(ph[:, :3]))


def scene(camera, seed, n_images=4):
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-0.1, 0.1, (4, 3))
    sc = simulate(rng, n_images=n_images, pixel_sigma=0.0, camera=camera, points_in_base=pts,
                  rotation_deg=20.0)
    return sc, np.array(list(sc.points_in_base.values()))


def values_for(pose, plane, point=None):
    v = gtsam.Values()
    v.insert(X(0), pose)
    v.insert(M(0), plane)
    if point is not None:
        v.insert(P(0), point)
    return v


def rel_err(a, b):
    return np.abs(a - b).max() / max(np.abs(b).max(), 1e-12)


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


@pytest.mark.parametrize("name, k", [("cauchy", 2.3849), ("huber", 1.345)])
def test_vector_kernel_matches_gtsam_and_robust_factor_cost(name, k):
    from mirror_factors.core.kernels import VectorKernel

    vk = VectorKernel(name, k)
    u = np.array([0.0, 1e-4, 0.5, 1.3, 2.0, 7.5, 40.0])
    np.testing.assert_allclose(vk.loss(u), [vk.gtsam_kernel.loss(x) for x in u], rtol=1e-12)
    np.testing.assert_allclose(vk.weight(u), [vk.gtsam_kernel.weight(x) for x in u],
                               rtol=1e-12)
    cam = CAMERAS[4]
    cal = cam.calibration()
    sc, pts = scene(cam, 5)
    z = np.array(list(sc.observations[0].values()))
    z[1] += [30.0, -20.0]  # one gross outlier
    v = values_for(sc.cam_from_base, sc.mirrors[0])
    for kernel in (vk, vk.gtsam_kernel):
        f = MirrorImageFactor(z, gtsam.noiseModel.Isotropic.Sigma(2 * len(z), 1.5), X(0), M(0),
                              pts, cal, point_kernel=kernel)
        # the cost is the sum of the kernel's losses of the whitened point residuals
        plain = MirrorImageFactor(z, gtsam.noiseModel.Isotropic.Sigma(2 * len(z), 1.5), X(0),
                                  M(0), pts, cal)
        u_pts = np.linalg.norm(plain.unwhitenedError(v).reshape(-1, 2) / 1.5, axis=1)
        assert np.isclose(f.error(v), sum(vk.gtsam_kernel.loss(x) for x in u_pts))
        # and the linearisation is GTSAM's Robust reweighting of the plain one
        A, b = f.linearize(v).jacobian()
        A0, b0 = plain.linearize(v).jacobian()
        sw = np.repeat(np.sqrt([vk.gtsam_kernel.weight(x) for x in u_pts]), 2)
        np.testing.assert_allclose(A, sw[:, None] * A0, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(b, sw * b0, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("camera", CAMERAS[:2] + CAMERAS[4:6] + CAMERAS[8:9] + CAMERAS[14:15],
                         ids=lambda c: c.model)
def test_batched_graph_equals_plain_evaluation(camera):
    """BatchedGraph: same error, same linear system, same marginals as GTSAM's own calls, for
    images with different point counts, two poses, robust and plain factors, an invalid
    point, landmark and single-point factors (with GTSAM robust noise), and factors it must
    leave alone (throw_cheirality, a gtsam m-estimator as point_kernel, a prior)."""
    from mirror_factors.core.batch import BatchedGraph
    from mirror_factors.core.kernels import VectorKernel

    cal = camera.calibration()
    sc, pts = scene(camera, 7, n_images=6)
    rng = np.random.default_rng(8)
    v = gtsam.Values()
    v.insert(X(0), sc.cam_from_base.retract(1e-3 * rng.normal(size=6)))
    v.insert(X(1), sc.cam_from_base.retract(1e-3 * rng.normal(size=6)))
    v.insert(P(0), pts[0] + 1e-3)
    cauchy = VectorKernel("cauchy", 2.3849)
    graph = gtsam.NonlinearFactorGraph()
    n, d = normal_distance_from_plane(sc.mirrors[0])
    beyond = sc.cam_from_base.transformTo((d + 0.2) * n)  # behind the mirror: invalid
    for j, plane in enumerate(sc.mirrors):
        v.insert(M(j), plane.retract(1e-3 * rng.normal(size=3)))
        k = 4 - j % 3
        z = np.array(list(sc.observations[j].values()))[:k] + rng.normal(size=(k, 2))
        p = pts[:k].copy()
        if j == 0:
            z[1] += [40.0, -25.0]
            p[-1] = beyond
        noise = gtsam.noiseModel.Isotropic.Sigma(2 * k, 1.5)
        kernel = cauchy if j % 2 else None
        graph.add(MirrorImageFactor(z, noise, X(j % 2), M(j), p, cal, point_kernel=kernel))
    graph.add(MirrorImageFactor(z, noise, X(0), M(5), p, cal, throw_cheirality=True))
    graph.add(MirrorImageFactor(z, noise, X(1), M(4), p, cal, point_kernel=cauchy.gtsam_kernel))
    graph.add(MirrorLandmarkFactor(z[0], UNIT2, X(0), M(3), P(0), cal))
    robust2 = gtsam.noiseModel.Robust.Create(cauchy.gtsam_kernel, UNIT2)
    graph.add(MirrorLandmarkFactor(z[1] + 30.0, robust2, X(1), M(2), P(0), cal))
    graph.add(MirrorProjectionFactor(z[1] - 20.0, robust2, X(1), M(1), pts[1], cal))
    graph.add(MirrorLandmarkFactor(z[0], UNIT2, X(0), M(3), P(0), cal, throw_cheirality=True))
    graph.add(gtsam.PriorFactorPose3(X(1), sc.cam_from_base,
                                     gtsam.noiseModel.Isotropic.Sigma(6, 1e-2)))
    graph.add(gtsam.PriorFactorPoint3(P(0), pts[0], gtsam.noiseModel.Isotropic.Sigma(3, 1e-2)))
    batched = BatchedGraph(graph)
    assert batched.batched_factors == len(sc.mirrors) + 3
    assert np.isclose(batched.error(v), graph.error(v), rtol=1e-12)
    # the same linear system (the factors' order differs: compare the information form)
    H, eta = batched.linearize(v).hessian()
    H0, eta0 = graph.linearize(v).hessian()
    np.testing.assert_allclose(H, H0, rtol=1e-10, atol=1e-8 * np.abs(H0).max())
    np.testing.assert_allclose(eta, eta0, rtol=1e-10, atol=1e-8 * np.abs(eta0).max())
    # the same linear factors one by one, whitened as NoiseModelFactor::linearize does
    mine = batched.linearize(v)
    blocks = sorted(np.round(mine.at(i).augmentedJacobian(), 6).tobytes()
                    for i in range(mine.size()))
    theirs = graph.linearize(v)
    assert blocks == sorted(np.round(theirs.at(i).augmentedJacobian(), 6).tobytes()
                            for i in range(theirs.size()))
    cov = batched.marginals(v).marginalCovariance(X(0))
    np.testing.assert_allclose(cov, gtsam.Marginals(graph, v).marginalCovariance(X(0)),
                               rtol=1e-9)
    # nothing is cached: other values give the other values' answers
    moved = gtsam.Values(v)
    moved.update(X(0), v.atPose3(X(0)).retract(np.full(6, 1e-2)))
    assert np.isclose(batched.error(moved), graph.error(moved), rtol=1e-12)
    assert not np.isclose(graph.error(moved), graph.error(v))
    H1, _ = batched.linearize(moved).hessian()
    np.testing.assert_allclose(H1, graph.linearize(moved).hessian()[0], rtol=1e-10,
                               atol=1e-8 * np.abs(H0).max())


@pytest.mark.parametrize("chunk", [4096, 2])
@pytest.mark.parametrize("camera", CAMERAS[:2], ids=lambda c: c.model)
def test_mirrors_eliminated_in_bulk_equal_gtsam_elimination(camera, chunk, monkeypatch):
    """BatchedGraph.reduced: the damped step and the marginal covariances of the shared
    variables equal GTSAM's elimination of the same linear graph, with images of different
    point counts on two poses, robust kernels, projection factors sharing a mirror,
    landmark factors sharing a point, and priors on shared variables; not offered where a
    mirror is touched by another factor."""
    from mirror_factors.core.batch import BatchedGraph
    from mirror_factors.core.kernels import VectorKernel
    from mirror_factors.core.optimize import levenberg_marquardt

    monkeypatch.setattr("mirror_factors.core.batch.CHUNK_FACTORS", chunk)  # 2: many chunks
    monkeypatch.setattr("mirror_factors.core.schur.BLOCK_MIRRORS", chunk)
    cal = camera.calibration()
    sc, pts = scene(camera, 11, n_images=6)
    rng = np.random.default_rng(12)
    v = gtsam.Values()
    for x in (0, 1):
        v.insert(X(x), sc.cam_from_base.retract(1e-3 * rng.normal(size=6)))
    v.insert(P(0), pts[0] + 1e-3)
    cauchy = VectorKernel("cauchy", 2.3849)
    graph = gtsam.NonlinearFactorGraph()
    for j, plane in enumerate(sc.mirrors):
        v.insert(M(j), plane.retract(1e-3 * rng.normal(size=3)))
        k = 4 - j % 2
        z = np.array(list(sc.observations[j].values()))[:k] + rng.normal(size=(k, 2))
        noise = gtsam.noiseModel.Isotropic.Sigma(2 * k, 1.5)
        graph.add(MirrorImageFactor(z, noise, X(j % 2), M(j), pts[:k], cal,
                                    point_kernel=cauchy if j % 3 == 0 else None))
        if j >= 4:  # extra single-point factors on the same mirror
            graph.add(MirrorProjectionFactor(z[0] + 2.0, UNIT2, X(j % 2), M(j), pts[0], cal))
            graph.add(MirrorLandmarkFactor(z[0], UNIT2, X(j % 2), M(j), P(0), cal))
    graph.add(gtsam.PriorFactorPose3(X(1), sc.cam_from_base,
                                     gtsam.noiseModel.Isotropic.Sigma(6, 1e-2)))
    batched = BatchedGraph(graph)
    system = batched.reduced(v)
    assert system is not None
    # the error it carries is the graph's (the robust losses, not the reweighted residuals)
    assert np.isclose(system.error, graph.error(v), rtol=1e-12)
    dims = {int(k): int(d) for k, d in v.dims().items()}
    for lam in (0.0, 1e-3, 10.0):
        linear = batched.linearize(v)
        for key, dim in dims.items():
            if lam:
                linear.add(gtsam.JacobianFactor(key, np.sqrt(lam) * np.eye(dim), np.zeros(dim),
                                                gtsam.noiseModel.Unit.Create(dim)))
        expected = linear.optimize()
        delta = system.solve(lam)
        for key in dims:
            np.testing.assert_allclose(delta.at(key), expected.at(key), rtol=1e-6,
                                       atol=1e-9 * np.abs(expected.at(key)).max() + 1e-14)
    marginals = gtsam.Marginals(graph, v)
    for key, cov in batched.marginal_covariances(v, [X(0), X(1), P(0)]).items():
        np.testing.assert_allclose(cov, marginals.marginalCovariance(key), rtol=1e-6,
                                   atol=1e-9 * np.abs(cov).max())
    # the optimizer's two paths (bulk and GTSAM's sparse elimination) reach the same optimum
    ordering = batched.elimination_ordering(batched.linearize(v))
    bulk = levenberg_marquardt(graph, v, batched=batched)
    sparse = levenberg_marquardt(graph, v, batched=batched, ordering=ordering)
    assert bulk.iterations > 0 and np.isclose(bulk.error, sparse.error, rtol=1e-8)
    assert bulk.values.atPose3(X(0)).equals(sparse.values.atPose3(X(0)), 1e-8)
    # a mirror another factor touches is a shared variable: no bulk elimination
    graph.add(MirrorProjectionFactor(sc.observations[2][next(iter(sc.observations[2]))],
                                     UNIT2, X(0), M(2), pts[0], cal, throw_cheirality=True))
    assert BatchedGraph(graph).reduced(v) is None


def test_singular_reduced_system_is_indeterminate():
    """A mirror seen by two points only leaves its distance-normal direction free: the bulk
    elimination says so (the LM then damps more; the marginals raise)."""
    from mirror_factors.core.batch import BatchedGraph
    from mirror_factors.core.schur import IndeterminateSystemError

    camera = CAMERAS[0]
    cal = camera.calibration()
    sc, pts = scene(camera, 3, n_images=3)
    v = gtsam.Values()
    v.insert(X(0), sc.cam_from_base)
    graph = gtsam.NonlinearFactorGraph()
    for j, plane in enumerate(sc.mirrors):
        v.insert(M(j), plane)
        z = np.array(list(sc.observations[j].values()))[:1]
        graph.add(MirrorImageFactor(z, gtsam.noiseModel.Unit.Create(2), X(0), M(j), pts[:1],
                                    cal))
    system = BatchedGraph(graph).reduced(v)
    with pytest.raises(IndeterminateSystemError, match="not determined"):
        system.solve(0.0)
    system.solve(1e-3)  # damped: solvable
    with pytest.raises(RuntimeError):
        BatchedGraph(graph).marginal_covariances(v, [X(0)])
