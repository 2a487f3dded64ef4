"""Initial intrinsics from a planar target seen in several mirror poses (Zhang's method).

The camera sees the board's reflection. A planar point set reflected in space is congruent,
by a proper motion, to the same set mirrored in its own plane: the virtual board is
``(M R F)(F p) + M t`` with ``F = diag(-1, 1, 1)`` and ``M R F`` a rotation. So the mirror
views are ordinary views of the board with its x coordinates negated, and
``cv2.calibrateCameraExtended`` on those object points gives the real camera's intrinsics
(OpenCV's 4-coefficient model, ``OPENCV`` in COLMAP's names). ``cv2.fisheye.calibrate`` fits
the same views in the equidistant model (``OPENCV_FISHEYE``); it is kept where it fits them
clearly better: a wide-angle lens is not an ``OPENCV`` one, and the pixel sigma estimated
later would absorb the misfit (rendered 1280x960 fisheye, f 380 px: 0.50 px against 0.03 px,
and a calibration 2-11x beyond its 3-sigma called good).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import NDArray

from mirror_factors.core.cameras import Camera
from mirror_factors.errors import DegenerateGeometryError, InputError, first_line

FloatArray = NDArray[np.float64]
MIN_VIEWS = 3
_MIN_TILT_DEG = 10.0  # spread of the board normals below which the focal length is weak
FISHEYE_GAIN = 0.7  # the fisheye model is kept where its RMS is below this of OPENCV's
FISHEYE_VIEWS = 4  # and tried from this many views


@dataclass
class ZhangResult:
    """The estimated camera, the RMS reprojection error (px), the parameters held fixed
    (with why) and warnings."""

    camera: Camera
    rms_px: float
    fixed: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)


def rough_camera(width: int, height: int) -> Camera:
    """A guess good enough to tell mirror-handed orderings apart: 55 deg horizontal field of
    view, centred principal point, no distortion."""
    f = 0.5 * width / math.tan(math.radians(27.5))
    return Camera("PINHOLE", width, height, (f, f, 0.5 * width, 0.5 * height))


def intrinsics_from_mirror_views(points_in_base: Sequence[FloatArray],
                                 views: Sequence[FloatArray], width: int, height: int
                                 ) -> ZhangResult:
    """Intrinsics from ``views`` (view i: (N_i, 2) raw pixels of ``points_in_base[i]``
    (N_i, 3), points of one planar target with z = 0) seen through a mirror.

    Few or little-tilted views cannot determine every parameter: with fewer than 5 views
    the tangential and higher radial terms are fixed at zero, with fewer than 4 also k2,
    and the warnings say so; a focal length whose standard deviation exceeds 5 % is
    reported as weak.
    """
    if len(views) < MIN_VIEWS:
        raise DegenerateGeometryError(
            f"estimating the intrinsics needs the board in at least {MIN_VIEWS} mirror poses, "
            f"found {len(views)}; give the camera's intrinsics instead")
    allpts = np.concatenate([np.asarray(p, dtype=float) for p in points_in_base])
    if np.ptp(allpts[:, 2]) > 1e-9 * max(np.ptp(allpts[:, :2]), 1e-12):
        raise DegenerateGeometryError("estimating the intrinsics needs a planar target")
    obj = [(np.asarray(p, dtype=float) * [-1.0, 1.0, 0.0]).astype(np.float32)
           for p in points_in_base]
    flags = cv2.CALIB_FIX_K3
    fixed: list[str] = ["k3 (OpenCV's 4-coefficient model)"]
    if len(views) < 5:
        flags |= cv2.CALIB_ZERO_TANGENT_DIST
        fixed.append(f"p1, p2 = 0 ({len(views)} views)")
    if len(views) < 4:
        flags |= cv2.CALIB_FIX_K2
        fixed.append(f"k2 = 0 ({len(views)} views)")
    guess = rough_camera(width, height)
    K0 = np.array([[guess.params[0], 0, guess.params[2]], [0, guess.params[1], guess.params[3]],
                   [0, 0, 1.0]])
    try:
        rms, K, dist, rvecs, _, std, _, _ = cv2.calibrateCameraExtended(
            obj, [np.asarray(v, dtype=np.float32).reshape(-1, 1, 2)
                                 for v in views],
            (width, height), K0, np.zeros(5), flags=flags | cv2.CALIB_USE_INTRINSIC_GUESS)
    except cv2.error as e:
        raise DegenerateGeometryError(f"Zhang's calibration failed ({first_line(e)})") from None
    warnings = []
    normals = np.array([cv2.Rodrigues(r)[0][:, 2] for r in rvecs])
    spread = max(math.degrees(math.acos(np.clip(abs(a @ b), -1.0, 1.0)))
                 for a in normals for b in normals)
    if spread < _MIN_TILT_DEG:
        warnings.append(f"the board's mirror views differ in tilt by {spread:.1f} deg only: "
                        "the focal length is weakly determined (tilt the mirror more)")
    std = np.asarray(std, dtype=float).ravel()
    fx, fy = K[0, 0], K[1, 1]
    camera = Camera.from_opencv(K, np.asarray(dist, dtype=float).ravel()[:4], width, height)
    if camera.model == "PINHOLE":  # keep the distortion terms refinable
        camera = Camera("OPENCV", width, height, (*camera.params, 0.0, 0.0, 0.0, 0.0))
    # from 4 views: at 3 both models keep k1 alone, and the fisheye's own bend then wins
    # for any strong barrel lens (10 of 10 simulated webcams)
    fisheye = _fisheye(obj, views, width, height, K) if len(views) >= FISHEYE_VIEWS else None
    if fisheye is not None and fisheye[1] < FISHEYE_GAIN * rms:
        warnings.append(f"the views fit a fisheye lens (OPENCV_FISHEYE, {fisheye[1]:.2f} px) "
                        f"better than OpenCV's pinhole model ({rms:.2f} px): calibrated as one")
        camera, rms, fixed = fisheye[0], fisheye[1], fisheye[2]
    elif std.size >= 2 and (std[0] > 0.05 * fx or std[1] > 0.05 * fy):
        warnings.append(f"focal length {fx:.1f} +- {std[0]:.1f} px from the views alone: "
                        "weak; the calibration refines it")
    if fixed:
        warnings.append("held fixed by the initial intrinsic calibration: " + "; ".join(fixed))
    return ZhangResult(camera, float(rms), fixed, warnings)


def _fisheye(obj: list[NDArray[np.float32]], views: Sequence[FloatArray], width: int,
             height: int, K0: FloatArray) -> tuple[Camera, float, list[str]] | None:
    """The mirror views fitted by ``cv2.fisheye.calibrate`` from the pinhole fit's camera
    matrix ``K0`` (``FISHEYE_VIEWS`` views or more): the camera, its RMS (px) and the terms
    held (as many as the pinhole fit holds: k4 always, k3 with fewer than 5 views); None
    where OpenCV's fit fails or gives no valid camera (a focal length diverged)."""
    flags = (cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_FIX_SKEW
             | cv2.fisheye.CALIB_USE_INTRINSIC_GUESS | cv2.fisheye.CALIB_FIX_K4)
    fixed = ["k4 (the fisheye fit)"]
    if len(views) < 5:
        flags |= cv2.fisheye.CALIB_FIX_K3
        fixed.append(f"k3 = 0 ({len(views)} views)")
    pts = [o.astype(np.float64).reshape(-1, 1, 3) for o in obj]
    uv = [np.asarray(v, dtype=np.float64).reshape(-1, 1, 2) for v in views]
    try:
        _, K, D, rvecs, tvecs = cv2.fisheye.calibrate(
            pts, uv, (width, height), np.array(K0, dtype=np.float64), np.zeros(4),
            flags=flags, criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-9))
        camera = Camera.from_opencv(K, np.asarray(D).ravel(), width, height, fisheye=True)
        residuals = np.concatenate([
            (cv2.fisheye.projectPoints(p, r, t, K, D)[0] - q).reshape(-1, 2)
            for p, q, r, t in zip(pts, uv, rvecs, tvecs, strict=True)])
    except (cv2.error, InputError):
        return None
    rms = float(np.sqrt(np.mean(np.sum(residuals ** 2, axis=1))))
    if not math.isfinite(rms):
        return None
    return camera, rms, fixed
