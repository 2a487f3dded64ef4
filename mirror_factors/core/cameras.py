"""Camera models by COLMAP name and parameter order, mapped to GTSAM calibrations.

Pixel coordinates follow whatever convention the intrinsics were estimated in (no half-pixel
shift is applied anywhere). ``pycolmap`` validates the parameters and provides the
undistortion used by the initializer; GTSAM's ``Cal3*`` objects provide the projection and
its derivative inside the factors. The two agree (``tests/test_cameras.py``).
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

Calibration = gtsam.Cal3_S2 | gtsam.Cal3DS2 | gtsam.Cal3Fisheye


# COLMAP name -> (number of params, GTSAM class, builder from params to constructor args).
# GTSAM constructors: Cal3_S2(fx, fy, s, u0, v0), Cal3DS2(fx, fy, s, u0, v0, k1, k2, p1, p2),
# Cal3Fisheye(fx, fy, s, u0, v0, k1, k2, k3, k4).
_MODELS: dict[str, tuple[int, type, Callable[[Sequence[float]], tuple[float, ...]]]] = {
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

SUPPORTED_MODELS: tuple[str, ...] = tuple(_MODELS)


@dataclass(frozen=True)
class Camera:
    """Intrinsics: COLMAP ``model`` name, image ``width`` x ``height`` (px), ``params``."""

    model: str
    width: int
    height: int
    params: tuple[float, ...]
    _cache: dict[str, Any] = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.model not in _MODELS:
            raise InputError(
                f"camera model {self.model!r} is not supported; use one of "
                + ", ".join(SUPPORTED_MODELS))
        n = _MODELS[self.model][0]
        if len(self.params) != n:
            raise InputError(
                f"camera model {self.model} takes {n} params "
                f"({self.params_info}), got {len(self.params)}")
        if not all(math.isfinite(v) for v in self.params):
            raise InputError(f"camera params must be finite numbers, got {list(self.params)}")
        if not (self.width > 0 and self.height > 0):
            raise InputError(f"camera width and height must be positive, got "
                             f"{self.width} x {self.height}")
        if not self.colmap.verify_params():
            raise InputError(f"pycolmap rejects the {self.model} params {list(self.params)}")
        fx, fy = self.focal_lengths
        if fx <= 0 or fy <= 0:
            raise InputError(f"camera focal lengths must be positive, got {fx}, {fy}")

    # ----------------------------------------------------------------- constructors
    @classmethod
    def from_dict(cls, block: Any, where: str = "camera") -> Camera:
        """From the observation file's ``camera`` block: ``{model, width, height, params}``."""
        if not isinstance(block, dict):
            raise InputError(f"{where}: expected an object with model, width, height, params")
        missing = [k for k in ("model", "width", "height", "params") if k not in block]
        if missing:
            raise InputError(f"{where}: missing field(s) {', '.join(missing)}")
        params = block["params"]
        if not isinstance(params, list) or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) for v in params):
            raise InputError(f"{where}.params: expected a list of numbers")
        for key in ("width", "height"):
            if not isinstance(block[key], int) or isinstance(block[key], bool):
                raise InputError(f"{where}.{key}: expected a positive integer")
        if not isinstance(block["model"], str):
            raise InputError(f"{where}.model: expected a COLMAP model name")
        try:
            return cls(block["model"], block["width"], block["height"],
                       tuple(float(v) for v in params))
        except InputError as e:
            raise InputError(f"{where}: {e}") from None

    @classmethod
    def from_opencv(cls, camera_matrix: ArrayLike, dist_coeffs: ArrayLike | None,
                    width: int, height: int, fisheye: bool = False) -> Camera:
        """From an OpenCV 3x3 camera matrix and distortion vector.

        Pinhole distortion ``(k1, k2, p1, p2[, k3[, k4, k5, k6]])`` maps to ``OPENCV`` (or
        ``PINHOLE`` when all zero); terms beyond ``p2`` must be zero, since GTSAM's Cal3DS2
        has none. ``fisheye=True`` takes ``(k1, k2, k3, k4)`` of ``cv2.fisheye``.
        """
        K = np.asarray(camera_matrix, dtype=float)
        if K.shape != (3, 3) or not np.all(np.isfinite(K)):
            raise InputError(f"camera matrix must be a finite 3x3 matrix, got shape {K.shape}")
        if abs(K[0, 1]) > 1e-9 * abs(K[0, 0]):
            raise InputError("camera matrix has skew, which COLMAP models cannot represent")
        d = np.zeros(0) if dist_coeffs is None else np.asarray(dist_coeffs, dtype=float).ravel()
        fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
        if fisheye:
            k = np.zeros(4)
            if d.size > 4:
                raise InputError(f"fisheye distortion takes 4 coefficients, got {d.size}")
            k[: d.size] = d
            return cls("OPENCV_FISHEYE", width, height, (fx, fy, cx, cy, *map(float, k)))
        if d.size not in (0, 4, 5, 8, 12, 14):
            raise InputError(f"OpenCV distortion vector of length {d.size} is not valid")
        if d.size > 4 and np.any(d[4:] != 0.0):
            raise InputError("distortion terms beyond (k1, k2, p1, p2) are not supported by "
                             "GTSAM's Cal3DS2; recalibrate with k3 = 0")
        if d.size == 0 or not np.any(d[:4]):
            return cls("PINHOLE", width, height, (fx, fy, cx, cy))
        return cls("OPENCV", width, height, (fx, fy, cx, cy, *map(float, d[:4])))

    # ------------------------------------------------------------------ properties
    @property
    def params_info(self) -> str:
        return str(self.colmap.params_info) if self.model in _MODELS else ""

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
    def _gtsam_args(self) -> tuple[float, ...]:
        return tuple(float(v) for v in _MODELS[self.model][2](self.params))

    @property
    def focal_lengths(self) -> tuple[float, float]:
        a = self._gtsam_args
        return a[0], a[1]

    def calibration(self) -> Calibration:
        """The matching GTSAM calibration object (a new one each call)."""
        return _MODELS[self.model][1](*self._gtsam_args)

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

    def in_image(self, pixels: ArrayLike) -> NDArray[np.bool_]:
        """Mask (N,) of finite pixels inside ``[0, width) x [0, height)``."""
        px = np.atleast_2d(np.asarray(pixels, dtype=float))
        with np.errstate(invalid="ignore"):
            return (np.isfinite(px).all(axis=1) & (px[:, 0] >= 0) & (px[:, 0] < self.width)
                    & (px[:, 1] >= 0) & (px[:, 1] < self.height))
