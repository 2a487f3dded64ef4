"""Shared by the benchmarks: the Cramer-Rao bound of a simulated scene."""

from __future__ import annotations

import gtsam
import numpy as np
from gtsam.symbol_shorthand import M, X

from mirror_factors import MirrorImageFactor
from mirror_factors.geometry import tangent_to_camera_frame
from mirror_factors.simulation import Scenario


def cramer_rao(sc: Scenario, sigma: float) -> np.ndarray:
    """6x6 bound for [d_theta; d_t] (camera frame): the inverse Fisher information at the
    truth, mirrors marginalised, computed by gtsam.Marginals on the factor graph."""
    cal = sc.camera.calibration()
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    values.insert(X(0), sc.cam_from_base)
    for j, (plane, obs) in enumerate(zip(sc.mirrors, sc.observations, strict=True)):
        pts = np.array([sc.points_in_base[k] for k in obs])
        z = np.array(list(obs.values()))
        graph.add(MirrorImageFactor(z, gtsam.noiseModel.Isotropic.Sigma(2 * len(z), sigma),
                                    X(0), M(j), pts, cal))
        values.insert(M(j), plane)
    J = tangent_to_camera_frame(sc.cam_from_base)
    return J @ gtsam.Marginals(graph, values).marginalCovariance(X(0)) @ J.T
