"""The calibration's graph: the evaluator built from the observations equals the one built
from GTSAM factors, and calibrating leaves no factor objects behind."""

import gc
from dataclasses import replace

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import K, L, M, X

from mirror_factors.calibration import _robust
from mirror_factors.calibration.observations import parse_observations
from mirror_factors.calibration.pipeline import calibrate
from mirror_factors.calibration.problem import Problem, build_batched, build_graph, restrict
from mirror_factors.core.batch import BatchedGraph
from mirror_factors.core.factors import MirrorImageFactor, MirrorLandmarkFactor
from mirror_factors.core.intrinsics import IntrinsicsModel
from mirror_factors.core.simulation import simulate


def _problem_and_values(n_unknown: int, intrinsics: bool):
    sc = simulate(np.random.default_rng(5), n_images=12, pixel_sigma=1.0, n_unknown=n_unknown)
    problem = Problem.of(sc.observation_set())
    rng = np.random.default_rng(6)
    v = gtsam.Values()
    v.insert(X(0), sc.cam_from_base.retract(1e-3 * rng.normal(size=6)))
    for j, plane in enumerate(sc.mirrors):
        v.insert(M(j), plane.retract(1e-3 * rng.normal(size=3)))
    for pid, i in problem.unknown_index.items():
        v.insert(L(i), sc.points_in_base[pid] + 1e-3)
    if intrinsics:
        problem = replace(problem, intrinsics=IntrinsicsModel(problem.camera,
                                                              ("focal", "principal")))
        v.insert(K(0), problem.intrinsics.initial() + 0.5)
    return problem, v


@pytest.mark.parametrize("robust", [False, True])
@pytest.mark.parametrize("n_unknown, intrinsics", [(0, False), (2, False), (0, True)])
def test_batched_from_observations_equals_batched_from_factors(n_unknown, intrinsics, robust):
    problem, v = _problem_and_values(n_unknown, intrinsics)
    kernel = _robust.robust_kernel("auto") if robust else None
    direct = build_batched(problem, kernel)
    assert direct.graph is None
    graph = build_graph(problem, kernel, v)
    from_factors = BatchedGraph(graph)
    assert direct.batched_factors == from_factors.batched_factors == graph.size()
    assert np.isclose(direct.error(v), graph.error(v), rtol=1e-12)
    H, eta = direct.linearize(v).hessian()
    H0, eta0 = graph.linearize(v).hessian()
    np.testing.assert_allclose(H, H0, rtol=1e-10, atol=1e-8 * np.abs(H0).max())
    np.testing.assert_allclose(eta, eta0, rtol=1e-10, atol=1e-8 * np.abs(eta0).max())
    a, b = direct.reduced(v).solve(1e-3), from_factors.reduced(v).solve(1e-3)
    np.testing.assert_allclose(a.at(X(0)), b.at(X(0)), rtol=1e-9, atol=1e-15)


def test_calibrating_leaves_no_factor_objects_behind():
    """A Python factor and its GTSAM callback form a cycle through C++ that the collector
    cannot free: the pipeline must not make factor objects (one calibration of 100 000
    images would otherwise keep ~1 kB per image, every further one as much again)."""
    sc = simulate(np.random.default_rng(9), n_images=30, pixel_sigma=1.0, n_unknown=1)
    obs = sc.observation_set()

    def alive() -> int:
        gc.collect()
        return sum(isinstance(o, (MirrorImageFactor, MirrorLandmarkFactor))
                   for o in gc.get_objects())

    before = alive()
    for _ in range(2):
        calibrate(obs)
    assert alive() == before


def test_points_far_off_in_millimetres_are_not_called_indeterminate():
    """Radians against millimetres 30 m away scale the information matrix by ~1e9: the
    bulk elimination must judge determinacy on the unit-diagonal scaling (as GTSAM's
    elimination effectively does), not call this well-posed problem singular."""
    sc = simulate(np.random.default_rng(21), n_images=200, pixel_sigma=1.0)
    data = sc.observation_set().to_dict()
    offset = np.full(3, -30.0)
    data["points"] = {k: (1000.0 * (np.array(p) + offset)).tolist()
                      for k, p in data["points"].items()}
    res = calibrate(parse_observations(data))
    R = sc.cam_from_base.rotation().matrix()
    t_mm = 1000.0 * (sc.cam_from_base.translation() - R @ offset)
    err_deg = np.degrees(np.linalg.norm(gtsam.Rot3.Logmap(
        res.cam_from_base.rotation().between(sc.cam_from_base.rotation()))))
    sd_deg = np.degrees(np.sqrt(np.trace(res.covariance[:3, :3])))
    assert err_deg < 5 * sd_deg
    assert np.linalg.norm(res.cam_from_base.translation() - t_mm) < 5 * np.sqrt(
        np.trace(res.covariance[3:, 3:]))


def test_bulk_and_sparse_elimination_give_the_same_calibration(monkeypatch):
    """The pipeline through the bulk elimination and through GTSAM's sparse elimination
    (forced: no bulk above 0 shared dimensions) reaches the same pose, covariance and
    reconstructed point."""
    sc = simulate(np.random.default_rng(17), n_images=40, pixel_sigma=1.0, n_unknown=1)
    obs = sc.observation_set()
    bulk = calibrate(obs)
    monkeypatch.setattr("mirror_factors.core.batch.MAX_SHARED_DIMS", 0)
    sparse = calibrate(obs)
    assert bulk.cam_from_base.equals(sparse.cam_from_base, 1e-7)
    np.testing.assert_allclose(bulk.covariance, sparse.covariance, rtol=1e-5,
                               atol=1e-9 * np.abs(bulk.covariance).max())
    assert list(bulk.estimate.points) == list(sparse.estimate.points)
    assert len(bulk.estimate.points) == 1
    (pb, cb), (ps, cs) = ((next(iter(r.estimate.points.values())),
                           next(iter(r.uncertainty.points.values()))) for r in (bulk, sparse))
    np.testing.assert_allclose(pb, ps, atol=1e-7)
    np.testing.assert_allclose(cb, cs, rtol=1e-5, atol=1e-12)


def test_image_residuals_of_known_points_equal_the_general_path():
    """With every point known the residuals come from one padded array kept by the problem;
    they equal the per-image path taken when some point is unknown."""
    from mirror_factors.calibration.problem import image_residuals

    sc = simulate(np.random.default_rng(4), n_images=30, pixel_sigma=1.0, outlier_fraction=0.05)
    data = sc.observation_set().to_dict()
    data["images"][3]["observations"].pop(next(iter(data["images"][3]["observations"])))
    known = Problem.of(parse_observations(data))
    with_unknown_id = parse_observations(data)
    with_unknown_id.points_in_base["never_seen"] = None
    general = Problem.of(with_unknown_id)
    known, general = (p.with_used(5, False) for p in (known, general))
    fast, slow = image_residuals(known, sc.values()), image_residuals(general, sc.values())
    assert len(fast) == len(slow) == 30 and np.isnan(fast[5]).all()
    for a, b in zip(fast, slow, strict=True):
        np.testing.assert_array_equal(a, b)


def test_restrict_keeps_the_pose_used_mirrors_placed_points_and_intrinsics():
    problem, v = _problem_and_values(2, True)
    problem = problem.with_used(3, False).with_used(7, False)
    index = dict(problem.unknown_index)
    gone = L(index.pop(next(iter(index))))
    problem = replace(problem, unknown_index=index)
    out = restrict(v, problem)
    assert set(out.keys()) == set(v.keys()) - {M(3), M(7), gone}
    assert np.array_equal(out.atOrientedPlane3(M(0)).planeCoefficients(),
                          v.atOrientedPlane3(M(0)).planeCoefficients())
    assert np.array_equal(out.atPose3(X(0)).matrix(), v.atPose3(X(0)).matrix())
    assert v.exists(M(3)) and v.exists(gone)  # the input is left alone
