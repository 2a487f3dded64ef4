"""Mirror constraints inside a user's own factor graph (SLAM, odometry, IMU, ...).

Conventions (the keys are the user's; any ``gtsam.symbol_shorthand`` will do):

* ``cam_from_base_key``: a ``gtsam.Pose3`` mapping base (body) coordinates into the camera's
  optical frame (z forward, x right, y down): ``p_C = R p_B + t``. One per camera.
* ``mirror_key``: a ``gtsam.OrientedPlane3``, the mirror of one image in that camera's frame,
  GTSAM's ``n . x + d = 0`` with ``d > 0`` for a mirror in front of the camera. One per image.
* ``point_keys``: ``gtsam.Point3`` variables for body points unknown in the base frame.
* ``world_from_body_key`` (:class:`ExtrinsicProjectionFactor`): the body's pose in a world
  frame, the usual SLAM pose variable; the camera's world pose is then
  ``world_from_body * cam_from_base^-1``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import gtsam
import numpy as np
from numpy.typing import ArrayLike, NDArray

from mirror_factors.core.cameras import Calibration
from mirror_factors.core.factors import (
    MirrorImageFactor,
    MirrorLandmarkFactor,
    VectorKernel,
    isotropic_noise,
)
from mirror_factors.core.geometry import plane_from_normal_distance, transform_points
from mirror_factors.core.intrinsics import IntrinsicsModel
from mirror_factors.core.mirror_fit import ray_residuals, robust_mirror

FloatArray = NDArray[np.float64]

_CAMERAS = {gtsam.Cal3_S2: gtsam.PinholeCameraCal3_S2, gtsam.Cal3DS2: gtsam.PinholeCameraCal3DS2,
            gtsam.Cal3Fisheye: gtsam.PinholeCameraCal3Fisheye}


def initial_mirror(cam_from_base: gtsam.Pose3, pixels: ArrayLike, points_in_base: ArrayLike,
                   calibration: Calibration) -> gtsam.OrientedPlane3 | None:
    """A mirror for one image from a cam_from_base guess, in closed form (>= 2 points).

    Of the least-squares fit to all points and the fits to each pair, the one with the least
    squared ray residual among those that respect cheirality (camera and points on the
    mirror's front side, reflections in front of the camera). When none does (a rough guess),
    a plane across the mean viewing ray beyond the points, which does; None when even that
    is not physical (the guess puts the points behind the camera).
    """
    px = np.atleast_2d(np.asarray(pixels, dtype=float))
    xy = np.array([calibration.calibrate(p) for p in px])
    pts = transform_points(cam_from_base, points_in_base)

    def cost(r: FloatArray) -> float:
        return float(np.sum(r**2)) if np.all(np.isfinite(r)) else np.inf

    fit = robust_mirror(pts, xy, cost)
    if fit is not None and np.isfinite(cost(ray_residuals(pts, xy, *fit))):
        return plane_from_normal_distance(*fit)
    # No closed-form fit is physical from this guess: a plane across the mean viewing ray,
    # just beyond the farthest point, keeps every point valid so that the optimizer has a
    # gradient to follow (a start, not a fit).
    u = np.column_stack([xy, np.ones(len(xy))])
    n = (u / np.linalg.norm(u, axis=1, keepdims=True)).mean(axis=0)
    n /= np.linalg.norm(n)
    reach = pts @ n
    d = max(float(reach.max()), 0.0) + 0.5 * max(float(np.ptp(reach)),
                                               float(np.linalg.norm(pts, axis=1).max()), 1e-9)
    if not np.all(np.isfinite(ray_residuals(pts, xy, n, d))):
        return None
    return plane_from_normal_distance(n, d)


def add_mirror_image(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values,
                     pixels: ArrayLike, points_in_base: ArrayLike, calibration: Calibration,
                     noise_model: gtsam.noiseModel.Base, cam_from_base_key: int,
                     mirror_key: int, unknown_pixels: Sequence[ArrayLike] = (),
                     point_keys: Sequence[int] = (),
                     mirror: gtsam.OrientedPlane3 | None = None,
                     point_kernel: gtsam.noiseModel.mEstimator.Base | VectorKernel | None = None,
                     points_initial: Mapping[int, ArrayLike] | None = None,
                     intrinsics: IntrinsicsModel | None = None,
                     intrinsics_key: int | None = None) -> None:
    """Add the mirror measurements of one image to ``graph`` and its mirror to ``values``.

    ``pixels`` (N, 2) raw pixels of known base points ``points_in_base`` (N, 3) go into one
    :class:`MirrorImageFactor` (``noise_model`` is a 2-dimensional isotropic model per
    pixel); ``unknown_pixels[i]`` is the pixel of the unknown point ``point_keys[i]``, each a
    :class:`MirrorLandmarkFactor`. The mirror variable is inserted when absent: ``mirror``
    if given, else fitted in closed form to the known points from the ``cam_from_base_key``
    value already in ``values``. ``points_initial`` inserts unknown points that are absent.
    ``intrinsics`` / ``intrinsics_key``: the camera's free intrinsics as a variable
    (:class:`MirrorImageFactor`); not with unknown points.
    """
    px = np.asarray(pixels, dtype=float).reshape(-1, 2)
    pts = np.asarray(points_in_base, dtype=float).reshape(-1, 3)
    if len(unknown_pixels) != len(point_keys):
        raise ValueError("unknown_pixels and point_keys must have the same length")
    sigma = float(np.asarray(noise_model.sigmas())[0])
    if len(px):
        image_noise = isotropic_noise(2 * len(px), sigma)
        graph.add(MirrorImageFactor(px, image_noise, cam_from_base_key, mirror_key, pts,
                                    calibration, point_kernel=point_kernel,
                                    intrinsics=intrinsics, intrinsics_key=intrinsics_key))
    if intrinsics is not None and len(point_keys):
        raise ValueError("free intrinsics with unknown points are not supported")
    for z, key in zip(unknown_pixels, point_keys, strict=True):
        noise = noise_model
        if point_kernel is not None:
            gk = getattr(point_kernel, "gtsam_kernel", point_kernel)
            noise = gtsam.noiseModel.Robust.Create(gk, noise_model)
        graph.add(MirrorLandmarkFactor(z, noise, cam_from_base_key, mirror_key, key,
                                       calibration))
        if points_initial is not None and key in points_initial and not values.exists(key):
            values.insert(key, np.asarray(points_initial[key], dtype=float))
    if not values.exists(mirror_key):
        if mirror is None:
            if not values.exists(cam_from_base_key) or len(px) < 2:
                raise ValueError("no mirror given and none can be fitted: needs a "
                                 "cam_from_base value and at least 2 known points")
            mirror = initial_mirror(values.atPose3(cam_from_base_key), px, pts, calibration)
            if mirror is None:
                raise ValueError(
                    "no mirror in front of the camera explains this image's known points "
                    "from the current cam_from_base value: improve that guess (e.g. with "
                    "mirror_factors.calibrate on a few images) or pass mirror=")
        values.insert(mirror_key, mirror)


class ExtrinsicProjectionFactor(gtsam.CustomFactor):
    """A world landmark seen directly by a camera on a moving body with unknown extrinsic.

    Keys: ``world_from_body_key`` (Pose3), ``cam_from_base_key`` (Pose3, base = body),
    ``landmark_key`` (Point3 in the world). Error: projected minus measured pixel. The
    Jacobians are GTSAM's own (``compose``, ``inverse``, ``PinholeCamera.project``).
    """

    def __init__(self, measured: ArrayLike, noise_model: gtsam.noiseModel.Base,
                 world_from_body_key: int, cam_from_base_key: int, landmark_key: int,
                 calibration: Calibration) -> None:
        self._measured = np.asarray(measured, dtype=float).reshape(2)
        self._calibration = calibration
        self._camera = _CAMERAS[type(calibration)]
        super().__init__(noise_model, [world_from_body_key, cam_from_base_key, landmark_key],
                         self._error)

    def _error(self, this: gtsam.CustomFactor, values: gtsam.Values,
               jacobians: gtsam.JacobianVector | None) -> FloatArray:
        k_body, k_ext, k_pt = self.keys()
        body = values.atPose3(k_body)
        ext = values.atPose3(k_ext)
        point = values.atPoint3(k_pt)
        H_inv = np.zeros((6, 6), order="F")
        base_from_cam = ext.inverse(H_inv)
        H_b, H_c = np.zeros((6, 6), order="F"), np.zeros((6, 6), order="F")
        world_from_cam = body.compose(base_from_cam, H_b, H_c)
        camera = self._camera(world_from_cam, self._calibration)
        D_pose, D_point = np.zeros((2, 6), order="F"), np.zeros((2, 3), order="F")
        try:
            uv = camera.project(point, D_pose, D_point)
        except RuntimeError:  # gtsam's CheiralityException: GenericProjectionFactor's habit
            if jacobians is not None:
                jacobians[0], jacobians[1] = np.zeros((2, 6)), np.zeros((2, 6))
                jacobians[2] = np.zeros((2, 3))
            return np.full(2, 2.0 * self._calibration.fx())
        if jacobians is not None:
            jacobians[0] = D_pose @ H_b
            jacobians[1] = D_pose @ H_c @ H_inv
            jacobians[2] = D_point
        return uv - self._measured
