"""Planar-mirror geometry of Hesch et al., eq. (1)-(6), as vectorised numpy functions.

Two plane conventions meet here:

* the paper's (and the result file's): ``{x : normal . x = distance}`` in the camera frame
  {C}, ``normal`` a unit vector pointing from the camera towards the mirror, ``distance > 0``;
* GTSAM's ``OrientedPlane3``: ``{x : m . x + delta = 0}``. A mirror in front of the camera is
  stored with ``m = -normal`` (pointing from the mirror back towards the camera) and
  ``delta = distance > 0``, so that the camera centre lies on the positive side.

The reflection itself does not depend on the orientation of the plane:
``p' = p - 2 (m . p + delta) m = (I - 2 n n^T) p + 2 d n`` (eq. 4).
"""

from __future__ import annotations

import gtsam
import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


def reflection_matrix(normal: ArrayLike) -> FloatArray:
    """``I - 2 n n^T`` for a unit normal ``n`` (3,), or a stack (..., 3) -> (..., 3, 3)."""
    n = np.asarray(normal, dtype=float)
    return np.eye(3) - 2.0 * n[..., :, None] * n[..., None, :]


def mirror_matrix(normal: ArrayLike, distance: float) -> FloatArray:
    """The 4x4 homogeneous reflection of eq. (5) for the plane ``{x : n . x = d}``."""
    n = np.asarray(normal, dtype=float)
    T = np.eye(4)
    T[:3, :3] = reflection_matrix(n)
    T[:3, 3] = 2.0 * distance * n
    return T


def reflect_points(points: ArrayLike, normal: ArrayLike, distance: float) -> FloatArray:
    """Reflect points (N, 3) about ``{x : n . x = d}`` (eq. 4); returns (N, 3)."""
    p = np.atleast_2d(np.asarray(points, dtype=float))
    n = np.asarray(normal, dtype=float)
    signed = distance - p @ n  # d_p of eq. (2)
    return p + 2.0 * signed[:, None] * n


def transform_points(cam_from_base: gtsam.Pose3, points_in_base: ArrayLike) -> FloatArray:
    """``p_C = R p_B + t`` (eq. 3) for points (N, 3) in the base frame; returns (N, 3)."""
    T = cam_from_base.matrix()
    p = np.atleast_2d(np.asarray(points_in_base, dtype=float))
    return p @ T[:3, :3].T + T[:3, 3]


def plane_from_normal_distance(normal: ArrayLike, distance: float) -> gtsam.OrientedPlane3:
    """GTSAM plane for the paper's ``{x : normal . x = distance}``, camera on its + side.

    ``normal`` need not be unit length; a negative distance flips the orientation so that the
    returned plane always has ``distance() > 0`` (the camera-facing convention above).
    """
    n = np.asarray(normal, dtype=float)
    norm = float(np.linalg.norm(n))
    if not np.isfinite(norm) or norm == 0.0 or not np.isfinite(distance):
        raise ValueError(f"invalid mirror plane: normal={n.tolist()}, distance={distance}")
    n = n / norm
    d = float(distance) / norm
    if d < 0.0:
        n, d = -n, -d
    return gtsam.OrientedPlane3(gtsam.Unit3(-n), d)


def normal_distance_from_plane(plane: gtsam.OrientedPlane3) -> tuple[FloatArray, float]:
    """Inverse of :func:`plane_from_normal_distance`: ``(normal (3,), distance >= 0)``."""
    m = plane.normal().point3()
    delta = float(plane.distance())
    if delta < 0.0:
        return m, -delta
    return -m, delta


def unit3_bases(m: FloatArray) -> FloatArray:
    """``gtsam.Unit3(m).basis()`` for many unit vectors ``m`` (..., 3) at once: (..., 3, 2).

    GTSAM's construction (``Unit3::basis``): ``b1`` is ``m`` crossed with the coordinate
    axis of its smallest absolute component (ties to x, then y), normalised; ``b2 = m x
    b1``. The tangent coordinates of an ``OrientedPlane3`` normal are in this basis; built in
    bulk it saves two binding calls per mirror at every linearisation.
    """
    a = np.abs(m)
    x = (a[..., 0] <= a[..., 1]) & (a[..., 0] <= a[..., 2])
    y = ~x & (a[..., 1] <= a[..., 0]) & (a[..., 1] <= a[..., 2])
    axis = np.zeros_like(m)
    axis[..., 0], axis[..., 1], axis[..., 2] = x, y, ~(x | y)
    b1 = np.cross(m, axis)
    b1 /= np.sqrt((b1 * b1).sum(axis=-1, keepdims=True))
    return np.stack([b1, np.cross(m, b1)], axis=-1)


def rotation_angle_deg(R_a: ArrayLike, R_b: ArrayLike) -> float:
    """Angle in degrees of the relative rotation ``R_a R_b^T`` (log map: exact near 0)."""
    Q = gtsam.Rot3(np.asarray(R_a) @ np.asarray(R_b).T)
    return float(np.degrees(np.linalg.norm(gtsam.Rot3.Logmap(Q))))


def pose_error(estimate: gtsam.Pose3, truth: gtsam.Pose3) -> FloatArray:
    """Error ``[d_theta; d_t]`` (6,) with ``R_true = Exp(d_theta) R`` and ``t_true = t + d_t``.

    Both parts are in the camera frame, rotation in radians first: the convention of the
    result file's covariance (the *left*, camera-frame perturbation). GTSAM's covariances
    (``gtsam.Marginals``, ``ISAM2.marginalCovariance``,
    :meth:`BatchedGraph.marginal_covariances
    <mirror_factors.core.batch.BatchedGraph.marginal_covariances>`) are of the *right*
    tangent instead: convert them with :func:`camera_frame_covariance` before comparing an
    error with them (a NEES of the raw covariance is meaningless).
    """
    R = estimate.rotation().matrix()
    d_theta = gtsam.Rot3.Logmap(gtsam.Rot3(truth.rotation().matrix() @ R.T))
    d_t = truth.translation() - estimate.translation()
    return np.concatenate([d_theta, d_t])


def tangent_to_camera_frame(cam_from_base: gtsam.Pose3) -> FloatArray:
    """Jacobian (6, 6) from GTSAM's Pose3 tangent ``[w; v]`` to ``[d_theta; d_t]`` above
    (:func:`camera_frame_covariance` applies it to a covariance).

    GTSAM retracts on the right: ``R' = R Exp(w) = Exp(R w) R`` and ``t' = t + R v`` to first
    order, so ``d_theta = R w`` and ``d_t = R v``.
    """
    R = cam_from_base.rotation().matrix()
    J = np.zeros((6, 6))
    J[:3, :3] = R
    J[3:, 3:] = R
    return J


def camera_frame_covariance(cam_from_base: gtsam.Pose3, covariance: ArrayLike) -> FloatArray:
    """GTSAM's Pose3 covariance (6, 6) converted to the convention of :func:`pose_error`.

    GTSAM (``gtsam.Marginals``, ``ISAM2.marginalCovariance``,
    :meth:`BatchedGraph.marginal_covariances
    <mirror_factors.core.batch.BatchedGraph.marginal_covariances>`) gives the covariance of
    the right tangent ``[w; v]``: ``cam_from_base_true = cam_from_base * Exp([w; v])``, in
    the base frame's axes as seen from the estimate. :func:`pose_error` and the result
    file's ``covariance`` use ``[d_theta; d_t]``, both in the camera frame, rotation (rad)
    first. Returns ``J C J^T`` with ``J`` = :func:`tangent_to_camera_frame` at
    ``cam_from_base`` (the estimate the covariance was computed at). Then
    ``e = pose_error(estimate, truth)`` has NEES ``e @ inv(camera_frame_covariance(...)) @ e``
    distributed as chi-square with 6 degrees of freedom for a consistent estimator.
    """
    C = np.asarray(covariance, dtype=float)
    if C.shape != (6, 6):
        raise ValueError(f"covariance must be (6, 6) (a Pose3 marginal), got {C.shape}")
    J = tangent_to_camera_frame(cam_from_base)
    return J @ C @ J.T
