"""The bulk elimination of the mirrors says when the system is singular."""

import gtsam
import numpy as np
import pytest
from conftest import CAMERAS
from factor_scenes import scene
from gtsam.symbol_shorthand import M, X

from mirror_factors import MirrorImageFactor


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


def test_holding_a_shared_variable_gives_the_others_linear_conditional():
    """With cam_from_base held at a step, the bulk-eliminated step of the rest equals the
    dense normal equations' conditional solution ``H_rr d_r = g_r - H_rx d_x``."""
    from mirror_factors.core.batch import BatchedGraph

    camera = CAMERAS[0]
    cal = camera.calibration()
    sc, pts = scene(camera, 3, n_images=4)
    v = gtsam.Values()
    v.insert(X(0), sc.cam_from_base.retract(np.full(6, 1e-3)))
    graph = gtsam.NonlinearFactorGraph()
    for j, plane in enumerate(sc.mirrors):
        v.insert(M(j), plane)
        z = np.array(list(sc.observations[j].values()))
        graph.add(MirrorImageFactor(z, gtsam.noiseModel.Unit.Create(z.size), X(0), M(j), pts,
                                    cal))
    system = BatchedGraph(graph).reduced(v)
    M_, D = len(system.mirror_keys), len(system.g_o)
    H = np.zeros((3 * M_ + D, 3 * M_ + D))
    for m in range(M_):
        H[3 * m:3 * m + 3, 3 * m:3 * m + 3] = system.H_mm[m]
        H[3 * m:3 * m + 3, 3 * M_:] = system.H_mo[m]
        H[3 * M_:, 3 * m:3 * m + 3] = system.H_mo[m].T
    H[3 * M_:, 3 * M_:] = system.H_oo
    g = np.concatenate([system.g_m.ravel(), system.g_o])
    d_x = np.array([1e-3, -2e-3, 5e-4, 1e-2, -3e-3, 2e-3])
    d_m, d_o = system.holding({X(0): d_x}).step()
    r = slice(0, 3 * M_)
    dense = np.linalg.solve(H[r, r], g[r] - H[r, 3 * M_:] @ d_x)
    np.testing.assert_allclose(d_m.ravel(), dense, rtol=1e-9, atol=1e-12)
    assert d_o.shape == (0,)
    free_m, free_o = system.step()  # nothing held: the full step
    full = np.linalg.solve(H, g)
    np.testing.assert_allclose(np.concatenate([free_m.ravel(), free_o]), full, rtol=1e-8,
                               atol=1e-12)


def test_holding_the_middle_of_three_shared_variables_and_the_response_match_dense():
    """A random arrow system (5 mirrors; shared variables of 6, 4 and 3 dimensions): holding
    the middle one keeps the others' layout and gives the dense conditional; the response
    ``-S_rr^-1 S_rk`` of :meth:`shared_information` is the dense conditional's shared part
    (the intrinsics sensitivity's linear algebra)."""
    from mirror_factors.core.schur import ReducedSystem

    rng = np.random.default_rng(0)
    n_m, dims, keys = 5, [6, 4, 3], [10, 20, 30]
    system = ReducedSystem.empty(list(range(n_m)), keys, dims)
    n = 3 * n_m + sum(dims)
    A = rng.normal(size=(3 * n, n))
    H, g = A.T @ A, rng.normal(size=n)
    for i in range(n_m):  # an arrow: no mirror sees another
        for j in range(n_m):
            if i != j:
                H[3 * i:3 * i + 3, 3 * j:3 * j + 3] = 0.0
        system.H_mm[i] = H[3 * i:3 * i + 3, 3 * i:3 * i + 3]
        system.H_mo[i] = H[3 * i:3 * i + 3, 3 * n_m:]
        system.g_m[i] = g[3 * i:3 * i + 3]
    system.H_oo, system.g_o = H[3 * n_m:, 3 * n_m:].copy(), g[3 * n_m:].copy()
    d = rng.normal(size=4)
    held = system.holding({20: d})
    assert held.keys == [10, 30] and held.dims == [6, 3] and list(held.offsets) == [0, 6]
    d_m, d_o = held.step()
    fixed = np.arange(3 * n_m + 6, 3 * n_m + 10)
    rest = np.setdiff1d(np.arange(n), fixed)
    dense = np.linalg.solve(H[np.ix_(rest, rest)], g[rest] - H[np.ix_(rest, fixed)] @ d)
    np.testing.assert_allclose(np.concatenate([d_m.ravel(), d_o]), dense, rtol=1e-9,
                               atol=1e-12)
    S, k = system.shared_information(), system.slice_of(20)
    r = np.r_[0:k.start, k.stop:len(S)]
    response = -np.linalg.solve(S[np.ix_(r, r)], S[r, k])
    conditional = -np.linalg.solve(H[np.ix_(rest, rest)], H[np.ix_(rest, fixed)])
    np.testing.assert_allclose(response, conditional[3 * n_m:], rtol=1e-9, atol=1e-12)
