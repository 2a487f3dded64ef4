"""The project's Levenberg-Marquardt: what its result says about itself."""

import gtsam
import numpy as np
from conftest import CAMERAS
from factor_scenes import scene
from gtsam.symbol_shorthand import M, X

from mirror_factors import MirrorImageFactor, Status, levenberg_marquardt


def test_result_repr_is_one_short_line():
    camera = CAMERAS[0]
    sc, pts = scene(camera, 5, n_images=200)
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    values.insert(X(0), sc.cam_from_base.retract(np.full(6, 1e-3)))
    for j, obs in enumerate(sc.observations):
        z = np.array(list(obs.values()))
        graph.add(MirrorImageFactor(z, gtsam.noiseModel.Unit.Create(2 * len(z)), X(0), M(j),
                                    pts, camera))
        values.insert(M(j), sc.mirrors[j])
    result = levenberg_marquardt(graph, values)
    assert result.status is Status.CONVERGED
    text = repr(result)
    assert "\n" not in text and len(text) < 150, text  # the values are counted, not shown
    assert text.startswith("OptimizerResult(status=converged, iterations=") and \
        "201 values" in text
