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
