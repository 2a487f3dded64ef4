"""Body points unknown in the base frame, triangulated from their mirror views (Appendix 2).

Eq. (25): ``beta (I - 2 n n^T) u = R p_u + t - 2 d n`` for the unit ray ``u`` of the
reflection, so each view constrains ``p_u`` to the base-frame line with origin
``R^T (2 d n - t)`` (the virtual camera centre) and direction ``R^T (I - 2 n n^T) u``.
Two or more views with distinct virtual centres fix it (linear least squares).
"""

from __future__ import annotations

import gtsam
import numpy as np
from numpy.typing import NDArray

from mirror_factors.core.geometry import normal_distance_from_plane, reflection_matrix

FloatArray = NDArray[np.float64]


def mirror_rays_in_base(cam_from_base: gtsam.Pose3, mirror: gtsam.OrientedPlane3,
                        normalized: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Origin (3,) and unit directions (k, 3) in the base frame of rays (k, 2) normalised."""
    R = cam_from_base.rotation().matrix()
    t = cam_from_base.translation()
    n, d = normal_distance_from_plane(mirror)
    u = np.column_stack([np.atleast_2d(normalized), np.ones(len(np.atleast_2d(normalized)))])
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    origin = R.T @ (2.0 * d * n - t)
    return origin, u @ (reflection_matrix(n) @ R)  # rows of R^T M u, M symmetric


def triangulate(origins: FloatArray, directions: FloatArray,
                min_baseline: float) -> tuple[FloatArray | None, str]:
    """Least-squares point nearest to lines (k, 3), (k, 3); None and a reason if ill-posed.

    Ill-posed: fewer than two lines, or virtual camera centres closer than ``min_baseline``
    (the same virtual camera), or a solution behind the rays.
    """
    if len(origins) < 2:
        return None, f"seen in {len(origins)} usable image(s), needs 2"
    spread = np.linalg.norm(origins - origins.mean(axis=0), axis=1).max()
    if spread < min_baseline:
        return None, "all its views share the same virtual camera centre"
    P = np.eye(3) - directions[:, :, None] * directions[:, None, :]  # (k, 3, 3)
    A = P.sum(axis=0)
    b = np.einsum("kij,kj->i", P, origins)
    if np.linalg.cond(A) > 1e8:
        return None, "its mirror views are (nearly) parallel rays"
    p = np.linalg.solve(A, b)
    if np.any(np.einsum("ki,ki->k", p - origins, directions) <= 0):
        return None, "the triangulated position lies behind the mirror views"
    return p, ""
