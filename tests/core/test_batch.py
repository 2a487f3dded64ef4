"""BatchedGraph: the mirror factors evaluated in bulk equal GTSAM's own evaluation."""

import gtsam
import numpy as np
import pytest
from conftest import CAMERAS
from factor_scenes import UNIT2, scene
from gtsam.symbol_shorthand import M, P, X

from mirror_factors import MirrorImageFactor, MirrorLandmarkFactor, MirrorProjectionFactor
from mirror_factors.core.geometry import normal_distance_from_plane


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


def test_terms_built_directly_are_checked():
    from mirror_factors.core.batch import MirrorTerm
    from mirror_factors.core.factors import shared_projector

    cal = CAMERAS[0].calibration()
    z, pts = np.zeros((4, 2)), np.ones((4, 3))
    noise = gtsam.noiseModel.Unit.Create(8)
    args = (cal, shared_projector(cal))
    MirrorTerm(MirrorImageFactor, z, pts, (X(0), M(0)), noise, *args)
    for bad, message in [((z.T, pts, (X(0), M(0)), noise), "measured"),
                         ((z, pts[:3], (X(0), M(0)), noise), "points"),
                         ((z, pts, (X(0), X(0)), noise), "distinct"),
                         ((z, pts, (X(0), M(0)), gtsam.noiseModel.Unit.Create(6)), "dimension 8")]:
        with pytest.raises(ValueError, match=message):
            MirrorTerm(MirrorImageFactor, *bad, *args)
