"""Camera models by COLMAP name and parameter order: every perspective and fisheye model.

Pixel coordinates follow whatever convention the intrinsics were estimated in (no half-pixel
shift is applied anywhere). ``pycolmap`` validates the parameters and undistorts. Inside the
factors a model is projected by GTSAM's own calibration where GTSAM has one (``Cal3_S2``,
``Cal3DS2``, ``Cal3Fisheye``: analytic derivatives), and by pycolmap's vectorised
``img_from_cam`` otherwise (:class:`ColmapCalibration`, derivatives by central differences,
measured against GTSAM's analytic ones in ``tests/core/test_cameras.py``). So one source of
truth defines each model: COLMAP's, and GTSAM's where they are the same model.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import gtsam
import numpy as np
from numpy.typing import ArrayLike, NDArray

from mirror_factors.errors import InputError

FloatArray = NDArray[np.float64]

# COLMAP name -> (number of params, GTSAM class, builder from params to constructor args).
# GTSAM constructors: Cal3_S2(fx, fy, s, u0, v0), Cal3DS2(fx, fy, s, u0, v0, k1, k2, p1, p2),
# Cal3Fisheye(fx, fy, s, u0, v0, k1, k2, k3, k4).
_GTSAM_MODELS: dict[str, tuple[int, type, Callable[[Sequence[float]], tuple[float, ...]]]] = {
    "SIMPLE_PINHOLE": (3, gtsam.Cal3_S2, lambda p: (p[0], p[0], 0.0, p[1], p[2])),
    "PINHOLE": (4, gtsam.Cal3_S2, lambda p: (p[0], p[1], 0.0, p[2], p[3])),
    "SIMPLE_RADIAL": (
        4, gtsam.Cal3DS2, lambda p: (p[0], p[0], 0.0, p[1], p[2], p[3], 0.0, 0.0, 0.0)),
    "RADIAL": (
        5, gtsam.Cal3DS2, lambda p: (p[0], p[0], 0.0, p[1], p[2], p[3], p[4], 0.0, 0.0)),
    "OPENCV": (8, gtsam.Cal3DS2, lambda p: (p[0], p[1], 0.0, *p[2:8])),
    "SIMPLE_RADIAL_FISHEYE": (
        4, gtsam.Cal3Fisheye, lambda p: (p[0], p[0], 0.0, p[1], p[2], p[3], 0.0, 0.0, 0.0)),
    "RADIAL_FISHEYE": (
        5, gtsam.Cal3Fisheye, lambda p: (p[0], p[0], 0.0, p[1], p[2], p[3], p[4], 0.0, 0.0)),
    "OPENCV_FISHEYE": (8, gtsam.Cal3Fisheye, lambda p: (p[0], p[1], 0.0, *p[2:8])),
}
# Models GTSAM has no calibration for: projected by pycolmap. Name -> number of params.
_COLMAP_MODELS: dict[str, int] = {
    "FULL_OPENCV": 12, "FOV": 5, "SIMPLE_DIVISION": 4, "DIVISION": 5, "SIMPLE_FISHEYE": 3,
    "FISHEYE": 4, "EUCM": 6, "THIN_PRISM_FISHEYE": 12, "RAD_TAN_THIN_PRISM_FISHEYE": 16,
}

SUPPORTED_MODELS: tuple[str, ...] = (*_GTSAM_MODELS, *_COLMAP_MODELS)
MAX_IMAGE_SIDE = 1 << 20  # pixels: no sensor is a million pixels across
MIN_FOCAL_FRACTION = 0.01  # a focal length below 1 % of the image size is no lens (~179 deg)
MAX_FOCAL_FRACTION = 1000.0  # nor one above 1000x it (a field of view of 0.06 deg)


def _short(n: int) -> str:
    """An integer for a message: JSON and YAML integers can have hundreds of digits."""
    text = str(n)
    return text if len(text) <= 12 else f"{text[:6]}...({len(text)} digits)"


def _param_count(model: str) -> int:
    return _GTSAM_MODELS[model][0] if model in _GTSAM_MODELS else _COLMAP_MODELS[model]


class ColmapCalibration:
    """A COLMAP camera model used like a GTSAM calibration: ``uncalibrate`` (normalised
    image coordinates to pixels, with its 2x2 derivative), ``calibrate`` and ``fx``, plus
    ``uncalibrate_batch`` on arrays. Projection is pycolmap's ``img_from_cam``.

    The derivative is a central difference with step ``step`` in normalised coordinates
    (truncation ~ step^2, rounding ~ 1e-16 / step relative): about 1e-9 relative.
    """

    def __init__(self, colmap_camera: Any, step: float = 1e-5) -> None:
        self.camera = colmap_camera
        self.step = step
        self._fx = float(colmap_camera.focal_length_x)

    def fx(self) -> float:
        return self._fx

    def uncalibrate_batch(self, xy: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Pixels (n, 2) of normalised coordinates (n, 2) and their derivatives (n, 2, 2)."""
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        n, h = len(xy), self.step
        offsets = np.array([[0.0, 0.0], [h, 0.0], [-h, 0.0], [0.0, h], [0.0, -h]])
        rays = np.ones((5, n, 3))
        rays[..., :2] = xy[None] + offsets[:, None, :]
        uv = np.asarray(self.camera.img_from_cam(rays.reshape(-1, 3)),
                        dtype=float).reshape(5, n, 2)
        Dp = np.empty((n, 2, 2))
        Dp[..., 0] = (uv[1] - uv[2]) / (2 * h)
        Dp[..., 1] = (uv[3] - uv[4]) / (2 * h)
        return uv[0], Dp

    def uncalibrate(self, p: ArrayLike, Dcal: Any = None, Dp: FloatArray | None = None
                    ) -> FloatArray:
        uv, D = self.uncalibrate_batch(np.asarray(p, dtype=float).reshape(1, 2))
        if Dp is not None:
            Dp[...] = D[0]
        return uv[0]

    def calibrate(self, uv: ArrayLike) -> FloatArray:
        px = np.ascontiguousarray(np.asarray(uv, dtype=float).reshape(1, 2))
        return np.asarray(self.camera.cam_from_img(px), dtype=float)[0]


Calibration = gtsam.Cal3_S2 | gtsam.Cal3DS2 | gtsam.Cal3Fisheye | ColmapCalibration
_CALIBRATIONS = frozenset((gtsam.Cal3_S2, gtsam.Cal3DS2, gtsam.Cal3Fisheye, ColmapCalibration))


@dataclass(frozen=True)
class Camera:
    """Intrinsics: COLMAP ``model`` name, image ``width`` x ``height`` (px), ``params``."""

    model: str
    width: int
    height: int
    params: tuple[float, ...]
    _cache: dict[str, Any] = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.model not in SUPPORTED_MODELS:
            raise InputError(
                f"camera model {self.model!r} is not supported; use one of "
                + ", ".join(SUPPORTED_MODELS))
        n = _param_count(self.model)
        if len(self.params) != n:
            raise InputError(
                f"camera model {self.model} takes {n} params "
                f"({self.params_info}), got {len(self.params)}")
        if not all(math.isfinite(v) for v in self.params):
            raise InputError(f"camera params must be finite numbers, got {list(self.params)}")
        if not (0 < self.width <= MAX_IMAGE_SIDE and 0 < self.height <= MAX_IMAGE_SIDE):
            raise InputError(f"camera width and height must be positive, at most "
                             f"{MAX_IMAGE_SIDE} px, got {_short(self.width)} x "
                             f"{_short(self.height)}")
        if not self.colmap.verify_params():
            raise InputError(f"pycolmap rejects the {self.model} params {list(self.params)}")
        fx, fy = self.focal_lengths
        if fx <= 0 or fy <= 0:
            raise InputError(f"camera focal lengths must be positive, got {fx}, {fy}")
        if min(fx, fy) < MIN_FOCAL_FRACTION * max(self.width, self.height):
            raise InputError(f"camera focal lengths {fx:g}, {fy:g} px are not plausible for a "
                             f"{self.width}x{self.height} image (below "
                             f"{MIN_FOCAL_FRACTION:g} of its size): wrong units or model?")
        if max(fx, fy) > MAX_FOCAL_FRACTION * max(self.width, self.height):
            raise InputError(f"camera focal lengths {fx:g}, {fy:g} px are not plausible for a "
                             f"{self.width}x{self.height} image (above {MAX_FOCAL_FRACTION:g}x "
                             "its size, a field of view under 0.06 deg): wrong units or model?")

    # ----------------------------------------------------------------- constructors
    @classmethod
    def from_dict(cls, block: Any, where: str = "camera") -> Camera:
        """From the observation file's ``camera`` block: ``{model, width, height, params}``."""
        if not isinstance(block, dict):
            raise InputError(f"{where}: expected an object with model, width, height, params")
        missing = [k for k in ("model", "width", "height", "params") if k not in block]
        if missing:
            raise InputError(f"{where}: missing field(s) {', '.join(missing)}")
        # a result file's camera also says which parameters were refined and which held
        unknown = [k for k in block if k not in ("model", "width", "height", "params",
                                                 "refined", "held")]
        if unknown:
            raise InputError(f"{where}: unknown field '{unknown[0]}' (expected model, width, "
                             "height, params)")
        params = block["params"]
        if not isinstance(params, list) or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) for v in params):
            raise InputError(f"{where}.params: expected a list of numbers")
        try:
            params = [float(v) for v in params]
        except OverflowError:  # JSON integers have no bound
            raise InputError(f"{where}.params: a number beyond the float range") from None
        for key in ("width", "height"):
            if not isinstance(block[key], int) or isinstance(block[key], bool):
                raise InputError(f"{where}.{key}: expected a positive integer")
        if not isinstance(block["model"], str):
            raise InputError(f"{where}.model: expected a COLMAP model name")
        try:
            return cls(block["model"], block["width"], block["height"], tuple(params))
        except InputError as e:
            raise InputError(f"{where}: {e}") from None

    @classmethod
    def from_opencv(cls, camera_matrix: ArrayLike, dist_coeffs: ArrayLike | None,
                    width: int, height: int, fisheye: bool = False) -> Camera:
        """From an OpenCV 3x3 camera matrix and distortion vector.

        Pinhole distortion ``(k1, k2, p1, p2[, k3[, k4, k5, k6[, s1, s2, s3, s4[, tx, ty]]]])``
        maps to the smallest COLMAP model that represents it exactly: ``PINHOLE`` (all zero),
        ``OPENCV`` (k1, k2, p1, p2), ``FULL_OPENCV`` (k3-k6 too). OpenCV's thin-prism and
        tilt terms (s1-s4, tx, ty) have no COLMAP perspective model and must be zero.
        ``fisheye=True`` takes ``(k1, k2, k3, k4)`` of ``cv2.fisheye`` (``OPENCV_FISHEYE``).
        """
        K = np.asarray(camera_matrix, dtype=float)
        if K.shape != (3, 3) or not np.all(np.isfinite(K)):
            raise InputError(f"camera matrix must be a finite 3x3 matrix, got shape {K.shape}")
        if abs(K[0, 1]) > 1e-9 * abs(K[0, 0]):
            raise InputError("camera matrix has skew, which COLMAP models cannot represent")
        d = np.zeros(0) if dist_coeffs is None else np.asarray(dist_coeffs, dtype=float).ravel()
        if not np.all(np.isfinite(d)):
            raise InputError("distortion coefficients must be finite numbers")
        fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
        if fisheye:
            k = np.zeros(4)
            if d.size > 4:
                raise InputError(f"fisheye distortion takes 4 coefficients, got {d.size}")
            k[: d.size] = d
            return cls("OPENCV_FISHEYE", width, height, (fx, fy, cx, cy, *map(float, k)))
        if d.size not in (0, 4, 5, 8, 12, 14):
            raise InputError(f"OpenCV distortion vector of length {d.size} is not valid "
                             "(4, 5, 8, 12 or 14 coefficients)")
        full = np.zeros(14)
        full[: d.size] = d
        if np.any(full[8:] != 0.0):
            raise InputError("OpenCV's thin-prism / tilt distortion (s1-s4, tauX, tauY) has no "
                             "COLMAP perspective model (THIN_PRISM_FISHEYE is a fisheye "
                             "model); recalibrate without CALIB_THIN_PRISM_MODEL / "
                             "CALIB_TILTED_MODEL")
        if np.any(full[4:8] != 0.0):
            return cls("FULL_OPENCV", width, height, (fx, fy, cx, cy, *map(float, full[:8])))
        if not np.any(full[:4]):
            return cls("PINHOLE", width, height, (fx, fy, cx, cy))
        return cls("OPENCV", width, height, (fx, fy, cx, cy, *map(float, full[:4])))

    # ------------------------------------------------------------------ properties
    @property
    def params_info(self) -> str:
        return str(self.colmap.params_info) if self.model in SUPPORTED_MODELS else ""

    @property
    def colmap(self):  # -> pycolmap.Camera (imported lazily: it costs start-up time)
        cam = self._cache.get("colmap")
        if cam is None:
            import pycolmap

            cam = pycolmap.Camera(model=self.model, width=self.width, height=self.height,
                                  params=list(self.params))
            self._cache["colmap"] = cam
        return cam

    @cached_property
    def focal_lengths(self) -> tuple[float, float]:
        cam = self.colmap
        return float(cam.focal_length_x), float(cam.focal_length_y)

    def calibration(self) -> Calibration:
        """The GTSAM calibration of this model, or a :class:`ColmapCalibration` where GTSAM
        has none (a new object each call)."""
        if self.model in _GTSAM_MODELS:
            _, cls, args = _GTSAM_MODELS[self.model]
            return cls(*(float(v) for v in args(self.params)))
        import pycolmap

        return ColmapCalibration(pycolmap.Camera(model=self.model, width=self.width,
                                                 height=self.height, params=list(self.params)))

    def shared_calibration(self) -> Calibration:
        """:meth:`calibration`, made once per camera and then shared (factors built from
        one camera then share one projector and are evaluated together)."""
        cal = self._cache.get("calibration")
        if cal is None:
            cal = self._cache["calibration"] = self.calibration()
        return cal

    def to_dict(self) -> dict[str, Any]:
        return {"model": self.model, "width": self.width, "height": self.height,
                "params": list(self.params)}

    # ------------------------------------------------------------------ mappings
    def normalized_from_pixels(self, pixels: ArrayLike) -> NDArray[np.float64]:
        """Undistort raw pixels (N, 2) to normalised image coordinates (N, 2) (pycolmap)."""
        px = np.ascontiguousarray(np.atleast_2d(np.asarray(pixels, dtype=float)))
        return np.asarray(self.colmap.cam_from_img(px), dtype=float)

    def pixels_from_points(self, points_in_cam: ArrayLike) -> NDArray[np.float64]:
        """Project camera-frame points (N, 3) to raw pixels (N, 2); NaN behind the camera."""
        p = np.ascontiguousarray(np.atleast_2d(np.asarray(points_in_cam, dtype=float)))
        return np.asarray(self.colmap.img_from_cam(p), dtype=float)

    def in_image(self, pixels: ArrayLike, margin: float = 0.0) -> NDArray[np.bool_]:
        """Mask (N,) of finite pixels inside ``[0, width) x [0, height)`` widened by
        ``margin`` px on every side."""
        px = np.atleast_2d(np.asarray(pixels, dtype=float))
        with np.errstate(invalid="ignore"):
            return (np.isfinite(px).all(axis=1)
                    & (px[:, 0] >= -margin) & (px[:, 0] < self.width + margin)
                    & (px[:, 1] >= -margin) & (px[:, 1] < self.height + margin))


def as_calibration(calibration: Any, name: str = "calibration") -> Calibration:
    """``calibration`` as the factors take it: a GTSAM ``Cal3_S2`` / ``Cal3DS2`` /
    ``Cal3Fisheye`` or a :class:`ColmapCalibration` (anything with ``uncalibrate``,
    ``calibrate`` and ``fx``) as is, a :class:`Camera` as its (shared)
    :meth:`Camera.calibration`; a ``TypeError`` naming the accepted types for anything
    else."""
    if type(calibration) in _CALIBRATIONS:
        return calibration
    if isinstance(calibration, Camera):
        return calibration.shared_calibration()
    if all(callable(getattr(calibration, m, None)) for m in ("uncalibrate", "calibrate",
                                                                "fx")):
        return calibration  # GTSAM's calibrations and ColmapCalibration
    raise TypeError(f"{name} must be a mirror_factors.Camera, a gtsam Cal3_S2, Cal3DS2 or "
                    f"Cal3Fisheye, or a ColmapCalibration; got {type(calibration).__name__}")
