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
    ``distortion``) free, but those named in ``held`` (COLMAP names: held at the camera's
    values)."""

    def __init__(self, camera: Camera, groups: Sequence[str], held: Sequence[str] = ()
                 ) -> None:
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
        all_names = str(cam.params_info).split(", ")
        self.held = tuple(n for n in all_names if n in held)
        self.free = np.array(sorted(i for g in self.groups for i in index[g]
                                    if all_names[i] not in self.held), dtype=np.intp)
        self.names = [all_names[i] for i in self.free]

    def holding(self, names: Sequence[str], camera: Camera | None = None) -> IntrinsicsModel:
        """This model with ``names`` held too, at their values in ``camera`` (default: this
        model's)."""
        return IntrinsicsModel(camera or self.camera, self.groups, (*self.held, *names))

    def distortion_names(self) -> list[str]:
        """The free distortion terms, highest order first (the reverse of COLMAP's order:
        the order in which they are held)."""
        extra = set(self.camera.colmap.extra_params_idxs())
        return [n for i, n in zip(self.free[::-1], self.names[::-1], strict=True)
                if int(i) in extra]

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


def grid_pixels(camera: Camera, n: tuple[int, int] = (9, 7)) -> FloatArray:
    """A grid of ``n`` (columns, rows) pixels (N, 2) spanning the whole image, corners
    included."""
    u = np.linspace(0.0, camera.width - 1.0, n[0])
    v = np.linspace(0.0, camera.height - 1.0, n[1])
    return np.array([(a, b) for b in v for a in u], dtype=float)


def projection_spread(model: IntrinsicsModel, theta: FloatArray, covariance: FloatArray,
                      given: Camera) -> tuple[float, float]:
    """How well a refined camera is determined over the whole image: the pixels of a grid
    over it (:func:`grid_pixels`) unprojected by the ``given`` camera, projected by
    ``model`` at ``theta``; returns the largest 3-sigma (its covariance's largest axis, px)
    of those projections from ``covariance`` (k, k) of ``theta``, and their largest
    distance from the grid (px: how far the refined camera moves the given one's rays)."""
    grid = grid_pixels(given)
    rays = given.normalized_from_pixels(grid)
    ok = np.all(np.isfinite(rays), axis=1)
    if not ok.any():
        return float("inf"), float("inf")
    project = model.projector(theta)
    uv, _ = project(rays[ok])
    D = project.d_theta
    C = np.einsum("nik,kl,njl->nij", D, covariance, D)
    largest = np.linalg.eigvalsh(0.5 * (C + np.swapaxes(C, 1, 2)))[:, -1]
    spread = 3.0 * float(np.sqrt(max(float(largest.max()), 0.0)))
    deviation = float(np.max(np.linalg.norm(uv - grid[ok], axis=1)))
    return spread, deviation if np.isfinite(deviation) else float("inf")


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
