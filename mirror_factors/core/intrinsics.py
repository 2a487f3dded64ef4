"""Intrinsics as a variable: a COLMAP camera model with some of its parameters free.

The variable is a ``gtsam`` vector of the free parameters ``theta`` (k,), in the order of the
camera's COLMAP parameter list; the others keep their values. Projection and derivatives are
pycolmap's ``img_from_cam`` (the one definition of every model), differentiated by central
differences: with respect to the normalised image coordinates (step 1e-5) and to each free
parameter (step 1e-6 of its magnitude, at least 1e-6). ``tests/core/test_intrinsics.py``
checks them against numerical derivatives of the whole factor.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mirror_factors.core.cameras import Camera, ColmapCalibration
from mirror_factors.errors import InputError

FloatArray = NDArray[np.float64]
PARAMETER_GROUPS = ("focal", "principal", "distortion")


class IntrinsicsModel:
    """``camera`` with the parameters of ``groups`` (``focal``, ``principal``,
    ``distortion``) free."""

    def __init__(self, camera: Camera, groups: Sequence[str]) -> None:
        unknown = [g for g in groups if g not in PARAMETER_GROUPS]
        if unknown or not groups:
            raise InputError(f"intrinsics to refine are some of {', '.join(PARAMETER_GROUPS)}"
                             f"; got {', '.join(groups) or 'none'}")
        cam = camera.colmap
        index = {"focal": cam.focal_length_idxs(), "principal": cam.principal_point_idxs(),
                 "distortion": cam.extra_params_idxs()}
        self.camera = camera
        self.groups = tuple(g for g in PARAMETER_GROUPS if g in groups)
        empty = [g for g in self.groups if not len(index[g])]
        if empty:  # never drop a requested group silently: the fit would not be the one asked
            others = [g for g in self.groups if g not in empty]
            raise InputError(
                f"the {camera.model} model has no {' or '.join(empty)} parameters to refine: "
                + (f"refine {', '.join(others)} only, or " if others else "")
                + "use a model that has them (a pinhole camera extended with zero distortion: "
                "lens model OPENCV, calibrate --lens-model OPENCV)")
        self.free = np.array(sorted(i for g in self.groups for i in index[g]), dtype=np.intp)
        self.names = [str(cam.params_info).split(", ")[i] for i in self.free]

    @property
    def dim(self) -> int:
        return len(self.free)

    def initial(self) -> FloatArray:
        """``theta`` of the camera as given."""
        return np.asarray(self.camera.params, dtype=float)[self.free]

    def params(self, theta: FloatArray) -> FloatArray:
        """The full COLMAP parameter vector for ``theta``."""
        p = np.asarray(self.camera.params, dtype=float).copy()
        p[self.free] = theta
        return p

    def camera_at(self, theta: FloatArray) -> Camera:
        """The :class:`Camera` with ``theta`` (validated like any camera)."""
        return Camera(self.camera.model, self.camera.width, self.camera.height,
                      tuple(float(v) for v in self.params(theta)))

    def colmap_camera(self, params: FloatArray) -> Any:
        """A pycolmap camera of this model with the full ``params``."""
        import pycolmap

        return pycolmap.Camera(model=self.camera.model, width=self.camera.width,
                               height=self.camera.height, params=list(map(float, params)))

    def projector(self, theta: FloatArray) -> IntrinsicsProjector:
        return IntrinsicsProjector(self, np.asarray(theta, dtype=float))


class IntrinsicsProjector:
    """A :class:`~mirror_factors.core.projection.BatchProjector` at ``theta`` that also keeps
    ``d_theta`` (..., 2, k), the derivative of the last pixels with respect to ``theta``."""

    def __init__(self, model: IntrinsicsModel, theta: FloatArray) -> None:
        self.model, self.theta = model, theta
        params = model.params(theta)
        self.calibration = ColmapCalibration(model.colmap_camera(params))
        self.fx = self.calibration.fx()
        self.d_theta: FloatArray | None = None

    def __call__(self, xy: FloatArray) -> tuple[FloatArray, FloatArray]:
        flat = xy.reshape(-1, 2)
        uv, Dp = self.calibration.uncalibrate_batch(flat)
        rays = np.column_stack([flat, np.ones(len(flat))])
        params = self.model.params(self.theta)
        D = np.empty((len(flat), 2, self.model.dim))
        for k, i in enumerate(self.model.free):
            h = 1e-6 * max(abs(params[i]), 1.0)
            plus, minus = params.copy(), params.copy()
            plus[i] += h
            minus[i] -= h
            up = np.asarray(self.model.colmap_camera(plus).img_from_cam(rays), dtype=float)
            down = np.asarray(self.model.colmap_camera(minus).img_from_cam(rays), dtype=float)
            D[:, :, k] = (up - down) / (2 * h)
        self.d_theta = D.reshape(xy.shape + (self.model.dim,))
        return uv.reshape(xy.shape), Dp.reshape(xy.shape + (2,))


def extended_camera(camera: Camera, model: str) -> Camera:
    """``camera`` as the COLMAP ``model``, one with more terms: the focal length(s) and the
    principal point carried over, every other parameter 0 (the same projection where the
    added terms are distortion). An :class:`InputError` where that would change the
    projection (the camera's own distortion terms have no place in ``model``, or one focal
    length would stand for two different ones)."""
    if model == camera.model:
        return camera
    import pycolmap

    try:
        target = pycolmap.Camera(model=model, width=camera.width, height=camera.height)
    except (ValueError, RuntimeError, TypeError):
        raise InputError(f"unknown lens model {model!r}") from None
    given = dict(zip(str(camera.params_info).split(", "), camera.params, strict=True))
    if "f" in given:
        given.setdefault("fx", given["f"])
        given.setdefault("fy", given["f"])
    names = str(target.params_info).split(", ")
    if "f" in names and "f" not in given:
        if given["fx"] != given["fy"]:
            raise InputError(f"the {model} model has one focal length; the {camera.model} "
                             f"camera has fx {given['fx']:g} and fy {given['fy']:g}")
        given["f"] = given["fx"]
    focal_or_centre = {"f", "fx", "fy", "cx", "cy"}
    lost = [n for n, v in given.items() if n not in focal_or_centre and n not in names and v]
    if lost:
        raise InputError(f"the {camera.model} camera's {', '.join(lost)} terms have no place "
                         f"in the {model} model")
    return Camera(model, camera.width, camera.height,
                  tuple(float(given.get(n, 0.0)) for n in names))
