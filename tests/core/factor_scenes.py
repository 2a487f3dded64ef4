"""Small simulated scenes and an independent measurement model for the factor tests."""

import gtsam
import numpy as np
from gtsam.symbol_shorthand import M, P, X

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
