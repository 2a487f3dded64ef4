"""GTSAM factors for pixels of base-frame points seen through a planar mirror.

Measurement model (Hesch et al., eq. 3-6), for a point ``point_in_base`` (3,):

    p_C  = R p_B + t                          cam_from_base: gtsam.Pose3
    p'   = p_C - 2 (m . p_C + delta) m         mirror_in_cam: gtsam.OrientedPlane3 (m, delta)
    z    = K(p'_xy / p'_z)                     calibration.uncalibrate (Cal3_S2, Cal3DS2, ...)

The model itself is :func:`mirror_factors.core.projection.reflected_projection`.
The error is ``z - measured`` in pixels (GTSAM's prediction - measurement). Jacobians are
analytic, on each variable's manifold: Pose3 ``[w; v]`` (retract ``T * Exp(xi)``),
OrientedPlane3 ``[Unit3 tangent (2); delta]``, Point3. The calibration's own ``Dp`` is used.

``calibration``: a GTSAM ``Cal3_S2`` / ``Cal3DS2`` / ``Cal3Fisheye``, a
:class:`~mirror_factors.core.cameras.ColmapCalibration`, or a
:class:`~mirror_factors.core.cameras.Camera` (its calibration is used). Pixels are rows
``[u, v]`` (N, 2) and points rows ``[x, y, z]`` (N, 3): a transposed array, a pixel count
other than the point count, or one key given for two variables is a ``ValueError`` at
construction that says which.

Invalid configurations are never silent NaNs. A point whose reflection lies behind the camera
(``p'_z <= 1e-9``, in the units of the points) or that lies behind the mirror (on the side
away from the camera) is handled as GTSAM's ``GenericProjectionFactor`` does with
``throwCheirality=False``: its two residuals are the constant ``2 fx`` and its Jacobian rows
are zero. With ``throw_cheirality=True`` a :class:`CheiralityError` is raised instead.
"""

from __future__ import annotations

import functools

import gtsam
import numpy as np
from numpy.typing import ArrayLike, NDArray

from mirror_factors.core.cameras import Calibration, as_calibration
from mirror_factors.core.intrinsics import IntrinsicsModel
from mirror_factors.core.kernels import Kernel, VectorKernel, mirror_residuals
from mirror_factors.core.projection import BatchProjector, reflected_projection

FloatArray = NDArray[np.float64]


class CheiralityError(RuntimeError):
    """A point is behind the camera or behind the mirror (``throw_cheirality=True``)."""


def key_name(key: int) -> str:
    """A key as GTSAM prints it: ``x0`` for ``X(0)``, the integer otherwise."""
    return gtsam.DefaultKeyFormatter(int(key))


def check_keys(**roles: int | None) -> None:
    """``ValueError`` when two of the named keys (None: absent) are one key: a factor
    relating a variable to itself would mean, e.g., a mirror stored under the key of
    cam_from_base (GTSAM then fails at the first ``values.at...`` with a type error)."""
    seen: dict[int, str] = {}
    for role, key in roles.items():
        if key is None:
            continue
        if int(key) in seen:
            raise ValueError(f"{seen[int(key)]} and {role} are the same key "
                             f"{key_name(key)}: each variable needs its own key (e.g. X(0) "
                             "for cam_from_base, M(j) for the mirror of image j)")
        seen[int(key)] = role


def _rows(values: ArrayLike, width: int, name: str, what: str) -> FloatArray:
    """``values`` as rows (N, width); one row (width,) is taken as (1, width)."""
    try:
        a = np.asarray(values, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be numbers in rows of {width} ({what}), one row per "
                         "point") from None
    if a.ndim == 1 and (a.shape[0] == width or a.size == 0):
        a = a.reshape(-1, width)
    if a.ndim != 2 or a.shape[1] != width:
        hint = (f" (transposed? the array is {width} x N; pass {name}.T)"
                if a.ndim == 2 and a.shape[0] == width else "")
        raise ValueError(f"{name} must have shape (N, {width}), one row {what} per point; "
                         f"got {a.shape}{hint}")
    if not np.isfinite(a).all():
        i = int(np.flatnonzero(~np.isfinite(a).all(axis=1))[0])
        raise ValueError(f"{name} must be finite; row {i} is {a[i].tolist()}")
    return a if a.flags.c_contiguous else np.ascontiguousarray(a)


def as_points(points: ArrayLike, name: str = "points_in_base") -> FloatArray:
    """Points (N, 3), ``[x, y, z]`` rows (one point may be given as (3,)); a ``ValueError``
    in the caller's terms for another shape (a transposed (3, N) array names itself) or a
    non-finite value."""
    return _rows(points, 3, name, "[x, y, z]")


def as_pixels(pixels: ArrayLike, name: str = "measured") -> FloatArray:
    """Pixels (N, 2), ``[u, v]`` rows (one pixel may be given as (2,)), checked as
    :func:`as_points`."""
    return _rows(pixels, 2, name, "[u, v]")


def matched_pixels(pixels: ArrayLike, points: ArrayLike, pixels_name: str = "measured",
                   points_name: str = "points_in_base") -> tuple[FloatArray, FloatArray]:
    """:func:`as_pixels` and :func:`as_points` of one image, which must pair one pixel with
    each point (the same order)."""
    px, pts = as_pixels(pixels, pixels_name), as_points(points, points_name)
    if len(px) != len(pts):
        raise ValueError(f"{len(px)} pixels in {pixels_name} for {len(pts)} points in "
                         f"{points_name}: one pixel per point, in the same order")
    return px, pts


def _one(rows: FloatArray, name: str) -> FloatArray:
    if len(rows) != 1:
        raise ValueError(f"{name} must be one row, got {len(rows)} (use MirrorImageFactor "
                         "for the pixels of many points)")
    return rows[0]


def _check_noise(noise_model: gtsam.noiseModel.Base, dim: int, points: int) -> None:
    if not isinstance(noise_model, gtsam.noiseModel.Base):
        raise ValueError(f"noise_model must be a gtsam noise model, got "
                         f"{type(noise_model).__name__}")
    if noise_model.dim() != dim:
        raise ValueError(f"noise model has dimension {noise_model.dim()}, the factor needs "
                         f"{dim} (2 per pixel, {points} pixel(s))")


@functools.lru_cache(maxsize=64)
def unit_noise(dim: int) -> gtsam.noiseModel.Unit:
    """One shared unit noise model per dimension (GTSAM models are immutable)."""
    return gtsam.noiseModel.Unit.Create(dim)


@functools.lru_cache(maxsize=64)
def isotropic_noise(dim: int, sigma: float) -> gtsam.noiseModel.Isotropic:
    """One shared noise model per (dimension, sigma): a graph of 100 000 images of 3 points
    needs one, not 100 000 (GTSAM models are immutable, so sharing is safe)."""
    return gtsam.noiseModel.Isotropic.Sigma(dim, sigma)


_PROJECTORS: dict[int, tuple[Calibration, BatchProjector]] = {}
_MAX_PROJECTORS = 32


def shared_projector(calibration: Calibration) -> BatchProjector:
    """One :class:`BatchProjector` per calibration object, shared by the factors that use it
    (a graph of 100 000 images has one calibration; the cache holds on to the object, so
    its id cannot be reused while cached)."""
    hit = _PROJECTORS.get(id(calibration))
    if hit is not None and hit[0] is calibration:
        return hit[1]
    if len(_PROJECTORS) >= _MAX_PROJECTORS:
        _PROJECTORS.pop(next(iter(_PROJECTORS)))
    project = BatchProjector(calibration)
    _PROJECTORS[id(calibration)] = (calibration, project)
    return project


class _MirrorFactor(gtsam.CustomFactor):
    """Shared evaluation and accessors of the three public factors.

    ``repr(factor)`` (and ``print(graph.at(i))``) names the class, its keys and sizes.
    GTSAM's own ``graph.print()`` calls the C++ ``CustomFactor::print``, which a Python
    subclass cannot override: it shows every one of these factors as ``CustomFactor on
    x0, m3``; print ``[graph.at(i) for i in range(graph.size())]`` for the names.
    """

    _kernel: Kernel | VectorKernel | None = None  # per-point m-estimator (image factor only)
    _sigma = 1.0
    _intrinsics: IntrinsicsModel | None = None  # free intrinsics, the third key (image only)

    def _setup(self, measured: FloatArray, points: FloatArray, calibration: Calibration,
               throw_cheirality: bool) -> None:
        self._measured = measured
        self._points = points
        calibration = as_calibration(calibration)
        self._calibration = calibration
        self._project = shared_projector(calibration)
        self._throw = throw_cheirality

    def __repr__(self) -> str:
        try:
            keys = ", ".join(key_name(k) for k in self.keys())
        except RuntimeError:  # not constructed
            keys = "?"
        n = len(self._measured.reshape(-1, 2)) if hasattr(self, "_measured") else 0
        kernel = f", point_kernel {getattr(self._kernel, 'name', 'gtsam')}" if self._kernel \
            else ""
        return f"{type(self).__name__}({keys}: {n} pixel(s){kernel})"

    def measured(self) -> FloatArray:
        """The measured pixels, (2,) for one point or (N, 2) for an image."""
        return self._measured.copy()

    def calibration(self) -> Calibration:
        """The camera's calibration (a ``Camera`` given is held as its calibration)."""
        return self._calibration

    def projector(self) -> BatchProjector:
        """The calibration's vectorised ``uncalibrate`` (shared, not copied)."""
        return self._project

    def throw_cheirality(self) -> bool:
        """Whether an invalid point raises :class:`CheiralityError` (else: error ``2 fx``)."""
        return self._throw

    def point_kernel(self) -> Kernel | VectorKernel | None:
        """The per-point robust kernel (``MirrorImageFactor`` only), or None."""
        return self._kernel

    def intrinsics(self) -> IntrinsicsModel | None:
        """The free-intrinsics model of the third key (``MirrorImageFactor`` only), or None."""
        return self._intrinsics

    def pixel_sigma(self) -> float:
        """The per-pixel sigma the kernel whitens with (1 without a kernel: the noise model
        whitens instead)."""
        return self._sigma

    def _evaluate(self, values: gtsam.Values, jacobians: gtsam.JacobianVector | None,
                  with_point: bool) -> FloatArray:
        keys = self.keys()
        points = values.atPoint3(keys[2]).reshape(1, 3) if with_point else self._points
        T = values.atPose3(keys[0]).matrix()
        plane = values.atOrientedPlane3(keys[1])
        basis = plane.normal().basis() if jacobians is not None else None
        project = (self._project if self._intrinsics is None
                   else self._intrinsics.projector(values.atVector(keys[2])))
        uv, valid, H = reflected_projection(T, plane.planeCoefficients(), points, project,
                                            basis)
        if self._intrinsics is not None and jacobians is not None:
            H["intrinsics"] = np.where(valid[..., None, None], project.d_theta, 0.0)
        if self._throw and not valid.all():
            raise CheiralityError(f"point(s) {np.flatnonzero(~valid).tolist()} behind the "
                                  "camera or the mirror")
        error = mirror_residuals(uv, valid, self._measured.reshape(-1, 2), self._project.fx,
                                 self._kernel, self._sigma, H if jacobians is not None else None)
        if jacobians is not None:
            jacobians[0] = H["pose"].reshape(-1, 6)
            jacobians[1] = H["plane"].reshape(-1, 3)
            if with_point:
                jacobians[2] = H["point"].reshape(-1, 3)
            elif self._intrinsics is not None:
                jacobians[2] = H["intrinsics"].reshape(-1, self._intrinsics.dim)
        return error.reshape(-1)


class MirrorProjectionFactor(_MirrorFactor):
    """One pixel of a known base-frame point seen through the mirror of one image.

    Keys: ``cam_from_base_key`` (gtsam.Pose3, maps base to camera coordinates) and
    ``mirror_key`` (gtsam.OrientedPlane3, the mirror in the camera frame). ``measured`` (2,)
    raw pixel; ``noise_model`` of dimension 2 (robust models welcome); ``point_in_base`` (3,).
    """

    def __init__(self, measured: ArrayLike, noise_model: gtsam.noiseModel.Base,
                 cam_from_base_key: int, mirror_key: int, point_in_base: ArrayLike,
                 calibration: Calibration, throw_cheirality: bool = False) -> None:
        """Check the arguments (one ``ValueError`` naming the one at fault: shapes,
        counts, keys, noise dimension) and build the factor; see the class docstring."""
        check_keys(cam_from_base_key=cam_from_base_key, mirror_key=mirror_key)
        z = _one(as_pixels(measured), "measured")
        point = _one(as_points(point_in_base, "point_in_base"), "point_in_base")
        _check_noise(noise_model, 2, 1)
        self._setup(z, point.reshape(1, 3), calibration, throw_cheirality)
        super().__init__(noise_model, [cam_from_base_key, mirror_key], self._error)

    def point_in_base(self) -> FloatArray:
        """The base-frame point (3,)."""
        return self._points[0].copy()

    def _error(self, this: gtsam.CustomFactor, values: gtsam.Values,
               jacobians: gtsam.JacobianVector | None) -> FloatArray:
        return self._evaluate(values, jacobians, with_point=False)


class MirrorImageFactor(_MirrorFactor):
    """All pixels of one image (one mirror) in one factor: one Python call per linearisation.

    ``measured`` (N, 2) and ``points_in_base`` (N, 3) in the same order; ``noise_model`` of
    dimension 2N, residuals ordered ``[u_1, v_1, u_2, v_2, ...]`` (a diagonal model lets each
    point carry its own weight). Keys as :class:`MirrorProjectionFactor`. Equivalent to N
    of those factors sharing a Gaussian noise model, and about N times cheaper to evaluate.

    ``point_kernel`` (a ``gtsam.noiseModel.mEstimator``) applies a robust kernel to each
    point separately, as N factors with ``noiseModel.Robust`` would (a robust noise model on
    this factor would weight the whole image at once). It needs an isotropic
    ``noise_model``; the factor's error vector is then the whitened, kernel-rescaled
    residual, whose half squared norm is the sum of the kernel's losses.

    ``intrinsics`` (an :class:`~mirror_factors.core.intrinsics.IntrinsicsModel`) and
    ``intrinsics_key`` make the camera's free parameters a third variable (a ``gtsam``
    vector, ``intrinsics.initial()`` layout): the pixels are then projected with the
    intrinsics in ``values`` and ``calibration`` only sets the constant error of invalid
    points (``2 fx``).
    """

    def __init__(self, measured: ArrayLike, noise_model: gtsam.noiseModel.Base,
                 cam_from_base_key: int, mirror_key: int, points_in_base: ArrayLike,
                 calibration: Calibration, throw_cheirality: bool = False,
                 point_kernel: Kernel | VectorKernel | None = None,
                 intrinsics: IntrinsicsModel | None = None, intrinsics_key: int | None = None
                 ) -> None:
        """Check the arguments (one ``ValueError`` naming the one at fault: shapes,
        counts, keys, noise dimension) and build the factor; see the class docstring."""
        if (intrinsics is None) != (intrinsics_key is None):
            raise ValueError("intrinsics and intrinsics_key go together")
        check_keys(cam_from_base_key=cam_from_base_key, mirror_key=mirror_key,
                   intrinsics_key=intrinsics_key)
        z, points = matched_pixels(measured, points_in_base)
        if not len(points):
            raise ValueError("a MirrorImageFactor needs at least one point")
        _check_noise(noise_model, 2 * len(points), len(points))
        self._setup(z, points, calibration, throw_cheirality)
        keys = [cam_from_base_key, mirror_key]
        if intrinsics is not None:
            self._intrinsics = intrinsics
            keys.append(intrinsics_key)
        if point_kernel is not None:
            sigmas = np.asarray(noise_model.sigmas())
            # np.allclose(sigmas, sigmas[0]) (rtol 1e-5, atol 1e-8) without its overhead;
            # written as "not all within" so that a NaN sigma fails it, as there
            if not (np.abs(sigmas - sigmas[0]) <= 1e-8 + 1e-5 * abs(sigmas[0])).all():
                raise ValueError("point_kernel needs an isotropic noise model")
            self._kernel, self._sigma = point_kernel, float(sigmas[0])
            noise_model = unit_noise(2 * len(points))
        super().__init__(noise_model, keys, self._error)

    def points_in_base(self) -> FloatArray:
        """The base-frame points (N, 3), in the order of :meth:`measured`."""
        return self._points.copy()

    def _error(self, this: gtsam.CustomFactor, values: gtsam.Values,
               jacobians: gtsam.JacobianVector | None) -> FloatArray:
        return self._evaluate(values, jacobians, with_point=False)


class MirrorLandmarkFactor(_MirrorFactor):
    """One pixel of an *unknown* base-frame point (a ``gtsam.Point3`` variable).

    Keys: ``cam_from_base_key`` (Pose3), ``mirror_key`` (OrientedPlane3), ``point_key``
    (Point3 in the base frame). Used to reconstruct body points (paper, Appendix 2).
    """

    def __init__(self, measured: ArrayLike, noise_model: gtsam.noiseModel.Base,
                 cam_from_base_key: int, mirror_key: int, point_key: int,
                 calibration: Calibration, throw_cheirality: bool = False) -> None:
        """Check the arguments (one ``ValueError`` naming the one at fault: shapes,
        counts, keys, noise dimension) and build the factor; see the class docstring."""
        check_keys(cam_from_base_key=cam_from_base_key, mirror_key=mirror_key,
                   point_key=point_key)
        z = _one(as_pixels(measured), "measured")
        _check_noise(noise_model, 2, 1)
        self._setup(z, np.zeros((1, 3)), calibration, throw_cheirality)
        super().__init__(noise_model, [cam_from_base_key, mirror_key, point_key], self._error)

    def _error(self, this: gtsam.CustomFactor, values: gtsam.Values,
               jacobians: gtsam.JacobianVector | None) -> FloatArray:
        return self._evaluate(values, jacobians, with_point=True)
