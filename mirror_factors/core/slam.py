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
from dataclasses import dataclass
from typing import Any

import gtsam
import numpy as np
from numpy.typing import ArrayLike, NDArray

from mirror_factors.core.cameras import Calibration, as_calibration
from mirror_factors.core.factors import (
    MirrorImageFactor,
    MirrorLandmarkFactor,
    VectorKernel,
    as_pixels,
    as_points,
    check_keys,
    isotropic_noise,
    key_name,
    matched_pixels,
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
    calibration = as_calibration(calibration)
    px, points = matched_pixels(pixels, points_in_base, "pixels", "points_in_base")
    if not len(px):
        raise ValueError("a mirror needs known points: pixels and points_in_base are empty")
    xy = np.array([calibration.calibrate(p) for p in px])
    pts = transform_points(cam_from_base, points)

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


@dataclass(frozen=True)
class AddedImage:
    """What :func:`add_mirror_image` added: ``factors`` (to the graph, in that order),
    ``inserted`` (the keys it inserted into ``values``: the mirror when it was absent, and
    unknown points from ``points_initial``) and ``mirror``, the mirror's value (inserted,
    or the one already there)."""

    factors: tuple[gtsam.NonlinearFactor, ...]
    inserted: tuple[int, ...]
    mirror: gtsam.OrientedPlane3


def pixel_noise_sigma(noise_model: gtsam.noiseModel.Base) -> float:
    """The sigma (px) of a 2-dimensional isotropic Gaussian pixel model; a ``ValueError``
    saying what to pass for any other (a robust model: its kernel goes to ``point_kernel``,
    where it weights each point, not the image as one)."""
    if isinstance(noise_model, gtsam.noiseModel.Robust):
        raise ValueError("noise_model must be Gaussian; pass the robust kernel as "
                         "point_kernel= (e.g. VectorKernel('cauchy', 2.3849)), which weights "
                         "each point separately")
    if not isinstance(noise_model, gtsam.noiseModel.Base) or noise_model.dim() != 2:
        dim = noise_model.dim() if isinstance(noise_model, gtsam.noiseModel.Base) else None
        raise ValueError("noise_model must be the model of one pixel, dimension 2 (e.g. "
                         f"gtsam.noiseModel.Isotropic.Sigma(2, 1.0)); got "
                         f"{'dimension ' + str(dim) if dim else type(noise_model).__name__}")
    sigmas = np.asarray(noise_model.sigmas(), dtype=float)
    if not (np.isfinite(sigmas).all() and sigmas[0] > 0 and np.isclose(sigmas[0], sigmas[1])):
        raise ValueError(f"noise_model must be isotropic (one positive sigma for u and v); "
                         f"got sigmas {sigmas.tolist()}")
    return float(sigmas[0])


def _lookup(key: int, values: gtsam.Values, estimate: gtsam.Values | None) -> bool:
    return values.exists(key) or (estimate is not None and estimate.exists(key))


def _unknown_rows(unknown_pixels: Sequence[ArrayLike], point_keys: Sequence[int]
                  ) -> list[FloatArray]:
    """The (2,) pixel of each unknown point, checked: one per key, one row each."""
    if len(unknown_pixels) != len(point_keys):
        raise ValueError(f"{len(unknown_pixels)} unknown_pixels for {len(point_keys)} "
                         "point_keys: one pixel per unknown point")
    unknown = []
    for i, z in enumerate(unknown_pixels):
        rows = as_pixels(z, f"unknown_pixels[{i}]")
        if len(rows) != 1:
            raise ValueError(f"unknown_pixels[{i}] must be one pixel [u, v], got "
                             f"{len(rows)} rows")
        unknown.append(rows[0])
    return unknown


def _mirror_of(values: gtsam.Values, estimate: gtsam.Values | None, mirror_key: int,
               cam_from_base_key: int, mirror: gtsam.OrientedPlane3 | None, px: FloatArray,
               pts: FloatArray, calibration: Any) -> tuple[gtsam.OrientedPlane3, bool]:
    """The image's mirror and whether it is new: the one in ``values`` or ``estimate``, else
    ``mirror``, else fitted in closed form from the cam_from_base value in either."""
    if values.exists(mirror_key):
        return values.atOrientedPlane3(mirror_key), False
    if estimate is not None and estimate.exists(mirror_key):
        return estimate.atOrientedPlane3(mirror_key), False
    if mirror is not None:
        return mirror, True
    source = values if values.exists(cam_from_base_key) else estimate
    if source is None or not source.exists(cam_from_base_key) or len(px) < 2:
        raise ValueError(
            f"no mirror given for {key_name(mirror_key)} and none can be fitted: "
            f"that needs a cam_from_base value ({key_name(cam_from_base_key)}) in "
            "values or estimate, and at least 2 known points")
    fitted = initial_mirror(source.atPose3(cam_from_base_key), px, pts, calibration)
    if fitted is None:
        raise ValueError(
            "no mirror in front of the camera explains this image's known points "
            "from the current cam_from_base value: improve that guess (e.g. with "
            "mirror_factors.calibrate on a few images) or pass mirror=")
    return fitted, True


def add_mirror_image(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values,
                     pixels: ArrayLike, points_in_base: ArrayLike, calibration: Calibration,
                     noise_model: gtsam.noiseModel.Base, cam_from_base_key: int,
                     mirror_key: int, unknown_pixels: Sequence[ArrayLike] = (),
                     point_keys: Sequence[int] = (),
                     mirror: gtsam.OrientedPlane3 | None = None,
                     point_kernel: gtsam.noiseModel.mEstimator.Base | VectorKernel | None = None,
                     points_initial: Mapping[int, ArrayLike] | None = None,
                     intrinsics: IntrinsicsModel | None = None,
                     intrinsics_key: int | None = None,
                     estimate: gtsam.Values | None = None) -> AddedImage:
    """Add the mirror measurements of one image to ``graph`` and its mirror to ``values``.

    ``pixels`` (N, 2) raw pixels ``[u, v]`` of known base points ``points_in_base`` (N, 3),
    in the same order, go into one :class:`MirrorImageFactor` (``noise_model``: the
    2-dimensional isotropic Gaussian model of one pixel); ``unknown_pixels[i]`` (2,) is the
    pixel of the unknown point ``point_keys[i]``, each a :class:`MirrorLandmarkFactor`.
    ``calibration``: a GTSAM calibration or a :class:`~mirror_factors.core.cameras.Camera`.

    The mirror variable is inserted into ``values`` when it is in neither ``values`` nor
    ``estimate``: ``mirror`` if given, else fitted in closed form (:func:`initial_mirror`)
    to the known points from the cam_from_base value in ``values`` or, failing that, in
    ``estimate``. ``points_initial`` inserts the unknown points found in neither.

    ``estimate`` is for incremental solvers: the solver's current estimate (e.g.
    ``isam.calculateEstimate()``), read only, so that ``values`` can be the new-values
    container of ``ISAM2.update`` (which must not hold variables the solver already has)::

        graph, new = gtsam.NonlinearFactorGraph(), gtsam.Values()
        add_mirror_image(graph, new, pixels, points, camera, pixel_noise, X(0), M(k),
                         estimate=isam.calculateEstimate())
        isam.update(graph, new)

    ``intrinsics`` / ``intrinsics_key``: the camera's free intrinsics as a variable
    (:class:`MirrorImageFactor`); not with unknown points.

    Everything is checked before anything is added (a ``ValueError`` leaves ``graph`` and
    ``values`` as they were). Returns the :class:`AddedImage`.
    """
    calibration = as_calibration(calibration)
    px, pts = matched_pixels(pixels, points_in_base, "pixels", "points_in_base")
    unknown = _unknown_rows(unknown_pixels, point_keys)
    if not len(px) and not unknown:
        raise ValueError("no pixels: give the pixels of known points and/or unknown_pixels")
    roles = {"cam_from_base_key": cam_from_base_key, "mirror_key": mirror_key,
             "intrinsics_key": intrinsics_key}
    check_keys(**roles, **{f"point_keys[{i}]": k for i, k in enumerate(point_keys)})
    if intrinsics is not None and len(point_keys):
        raise ValueError("free intrinsics with unknown points are not supported")
    sigma = pixel_noise_sigma(noise_model)
    factors: list[gtsam.NonlinearFactor] = []
    if len(px):
        factors.append(MirrorImageFactor(
            px, isotropic_noise(2 * len(px), sigma), cam_from_base_key, mirror_key, pts,
            calibration, point_kernel=point_kernel, intrinsics=intrinsics,
            intrinsics_key=intrinsics_key))
    landmark_noise = noise_model
    if point_kernel is not None and unknown:
        gk = getattr(point_kernel, "gtsam_kernel", point_kernel)
        landmark_noise = gtsam.noiseModel.Robust.Create(gk, noise_model)
    for z, key in zip(unknown, point_keys, strict=True):
        factors.append(MirrorLandmarkFactor(z, landmark_noise, cam_from_base_key, mirror_key,
                                            key, calibration))
    new: list[tuple[int, Any]] = []
    mirror, inserted = _mirror_of(values, estimate, mirror_key, cam_from_base_key, mirror, px,
                                  pts, calibration)
    if inserted:
        new.append((mirror_key, mirror))
    if points_initial is not None:
        for key in point_keys:
            # check_keys refused a point key twice or equal to the mirror's: none is in new
            if key in points_initial and not _lookup(key, values, estimate):
                new.append((key, as_points(points_initial[key], f"points_initial[{key}]")[0]))
    for f in factors:
        graph.add(f)
    for key, value in new:
        values.insert(key, value)
    return AddedImage(tuple(factors), tuple(k for k, _ in new), mirror)


ISAM2_RELINEARIZE_THRESHOLD = 1e-3  # rad and length units: GTSAM's default is 0.1


def isam2_params(relinearize_threshold: float = ISAM2_RELINEARIZE_THRESHOLD
                 ) -> gtsam.ISAM2Params:
    """``gtsam.ISAM2Params`` that reach the batch optimum with the mirror factors.

    GTSAM's default relinearisation threshold (0.1: a variable is relinearised only once its
    update exceeds 0.1 rad or 0.1 length units) leaves the mirror images linearised far from
    the solution: on ``examples/robot_isam2.py`` (60 steps) the final graph error was 1036.7
    against the batch optimum's 663.7. With 1e-3 (GTSAM's other defaults kept, including
    ``relinearizeSkip`` 10) and :func:`isam2_relinearize` before the estimate is read, the
    errors equal the batch optimum's to 0.1 in 3 of 3 seeds at 20 and at 60 steps, attitude
    and translation the batch's to 0.001 deg and 0.01 cm. The threshold is in the graph's
    units: 1e-3 suits metres (1 mm); scale it with a millimetre graph.
    """
    params = gtsam.ISAM2Params()
    params.setRelinearizeThreshold(relinearize_threshold)
    return params


def isam2_relinearize(isam: gtsam.ISAM2, rounds: int = 2) -> gtsam.Values:
    """``rounds`` ISAM2 updates that relinearise every variable past the threshold, whatever
    ``relinearizeSkip`` says (``ISAM2UpdateParams.force_relinearize``), then the estimate:
    call it before reading a result that matters (the extrinsic at the end of a run)."""
    for _ in range(rounds):
        update = gtsam.ISAM2UpdateParams()
        update.force_relinearize = True
        isam.update(gtsam.NonlinearFactorGraph(), gtsam.Values(), update)
    return isam.calculateEstimate()


class ExtrinsicProjectionFactor(gtsam.CustomFactor):
    """A world landmark seen directly by a camera on a moving body with unknown extrinsic.

    Keys: ``world_from_body_key`` (Pose3), ``cam_from_base_key`` (Pose3, base = body),
    ``landmark_key`` (Point3 in the world). Error: projected minus measured pixel. The
    Jacobians are GTSAM's own (``compose``, ``inverse``, ``PinholeCamera.project``).
    """

    def __init__(self, measured: ArrayLike, noise_model: gtsam.noiseModel.Base,
                 world_from_body_key: int, cam_from_base_key: int, landmark_key: int,
                 calibration: Calibration) -> None:
        check_keys(world_from_body_key=world_from_body_key,
                   cam_from_base_key=cam_from_base_key, landmark_key=landmark_key)
        rows = as_pixels(measured)
        if len(rows) != 1:
            raise ValueError(f"measured must be one pixel [u, v], got {len(rows)} rows")
        self._measured = rows[0]
        calibration = as_calibration(calibration)
        if type(calibration) not in _CAMERAS:
            raise ValueError("ExtrinsicProjectionFactor projects with GTSAM's cameras: the "
                             "calibration must be a Cal3_S2, Cal3DS2 or Cal3Fisheye (camera "
                             "models PINHOLE, OPENCV, OPENCV_FISHEYE and their simpler forms), "
                             f"got {type(calibration).__name__}")
        if noise_model.dim() != 2:
            raise ValueError(f"noise model has dimension {noise_model.dim()}, the factor "
                             "needs 2 (one pixel)")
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
