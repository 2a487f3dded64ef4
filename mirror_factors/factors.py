"""GTSAM factors for pixels of base-frame points seen through a planar mirror.

Measurement model (Hesch et al., eq. 3-6), for a point ``point_in_base`` (3,):

    p_C  = R p_B + t                          cam_from_base: gtsam.Pose3
    p'   = p_C - 2 (m . p_C + delta) m         mirror_in_cam: gtsam.OrientedPlane3 (m, delta)
    z    = K(p'_xy / p'_z)                     calibration.uncalibrate (Cal3_S2, Cal3DS2, ...)

The error is ``z - measured`` in pixels (GTSAM's prediction - measurement). Jacobians are
analytic, on each variable's manifold: Pose3 ``[w; v]`` (retract ``T * Exp(xi)``),
OrientedPlane3 ``[Unit3 tangent (2); delta]``, Point3. The calibration's own ``Dp`` is used.

Invalid configurations are never silent NaNs. A point whose reflection lies behind the camera
(``p'_z <= 1e-9``, in the units of the points) or that lies behind the mirror (on the side
away from the camera) is handled as GTSAM's ``GenericProjectionFactor`` does with
``throwCheirality=False``: its two residuals are the constant ``2 fx`` and its Jacobian rows
are zero. With ``throw_cheirality=True`` a :class:`CheiralityError` is raised instead.
"""

from __future__ import annotations

import gtsam
import numpy as np
from numpy.typing import ArrayLike, NDArray

from mirror_factors.cameras import Calibration

FloatArray = NDArray[np.float64]
_MIN_DEPTH = 1e-9


class CheiralityError(RuntimeError):
    """A point is behind the camera or behind the mirror (``throw_cheirality=True``)."""


class VectorKernel:
    """A per-point m-estimator evaluated on arrays, with the matching GTSAM one.

    ``MirrorImageFactor(point_kernel=...)`` accepts a GTSAM ``mEstimator`` (one Python call per
    point) or one of these, which computes GTSAM's Cauchy or Huber ``loss`` and ``weight``
    formulas on all points at once; ``gtsam_kernel`` is the same kernel for GTSAM's own
    ``noiseModel.Robust``. ``tests/test_factors.py`` checks the two agree.
    """

    def __init__(self, name: str, k: float) -> None:
        if name not in ("cauchy", "huber"):
            raise ValueError(f"no vectorised kernel {name!r}")
        self.name, self.k = name, float(k)
        est = gtsam.noiseModel.mEstimator
        self.gtsam_kernel = (est.Cauchy.Create(k) if name == "cauchy" else est.Huber.Create(k))

    def loss(self, u: FloatArray) -> FloatArray:
        k = self.k
        if self.name == "cauchy":
            return 0.5 * k * k * np.log1p((u / k) ** 2)
        return np.where(u <= k, 0.5 * u * u, k * (u - 0.5 * k))

    def weight(self, u: FloatArray) -> FloatArray:
        k = self.k
        if self.name == "cauchy":
            return k * k / (k * k + u * u)
        return np.where(u <= k, 1.0, k / np.maximum(u, 1e-300))


class BatchProjector:
    """``calibration.uncalibrate`` over (..., 2) intrinsic coordinates, with ``Dp``."""

    def __init__(self, calibration: Calibration) -> None:
        self.calibration = calibration
        self.fx = float(calibration.fx())
        self._linear = isinstance(calibration, gtsam.Cal3_S2)
        if self._linear:
            Dp = np.zeros((2, 2), order="F")
            c = calibration.uncalibrate(np.zeros(2), None, Dp)
            self._Dp = np.array(Dp)
            self._c = np.asarray(c, dtype=float)

    def __call__(self, xy: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Pixels (..., 2) and ``Dp``: (2, 2) for a linear calibration, else (..., 2, 2)."""
        if self._linear:
            return xy @ self._Dp.T + self._c, self._Dp
        flat = xy.reshape(-1, 2)
        n = flat.shape[0]
        uv = np.empty((n, 2))
        Dp_all = np.empty((n, 2, 2))
        Dp = np.zeros((2, 2), order="F")
        for i in range(n):
            uv[i] = self.calibration.uncalibrate(flat[i], None, Dp)
            Dp_all[i] = Dp
        return uv.reshape(xy.shape), Dp_all.reshape(xy.shape + (2,))


def reflected_projection(
    cam_from_base: FloatArray,
    plane: FloatArray,
    points_in_base: FloatArray,
    project: BatchProjector,
    basis: FloatArray | None = None,
) -> tuple[FloatArray, NDArray[np.bool_], dict[str, FloatArray]]:
    """Pixels (..., N, 2) of points (..., N, 3) through the mirror, validity (..., N), Jacobians.

    Invalid points (behind the camera or the mirror) get NaN pixels and zero Jacobian rows.

    ``cam_from_base`` is the 4x4 matrix (..., 4, 4), ``plane`` the coefficients ``(m, delta)``
    (..., 4) of ``m . x + delta = 0``; the leading dimensions ``...`` (none for one image, or
    one per image of a batch) broadcast. When ``basis`` (..., 3, 2), the Unit3 tangent basis
    of ``m``, is given, the Jacobians ``pose`` (..., N, 2, 6), ``plane`` (..., N, 2, 3) and
    ``point`` (..., N, 2, 3) are returned.
    """
    R, t = cam_from_base[..., :3, :3], cam_from_base[..., None, :3, 3]
    m, delta = plane[..., None, :3], plane[..., 3:4]  # (..., 1, 3), (..., 1)
    p_c = points_in_base @ np.swapaxes(R, -1, -2) + t
    s = (p_c * m).sum(axis=-1) + delta  # signed distance to the mirror, > 0 on the camera's side
    p_r = p_c - (2.0 * s)[..., None] * m  # eq. (4)
    z = p_r[..., 2]
    valid = (z > _MIN_DEPTH) & (s * delta > 0.0)
    all_valid = bool(valid.all())
    if all_valid:
        inv_z = 1.0 / z
    else:  # zero rows, and no division by a non-positive depth, for invalid points
        inv_z = np.where(valid, 1.0 / np.where(valid, z, 1.0), 0.0)
    xy = p_r[..., :2] * inv_z[..., None]
    uv, Dp = project(xy)
    if not all_valid:
        uv[~valid] = np.nan
    if basis is None:
        return uv, valid, {}
    # d uv / d p' = Dp [[1/z, 0, -x/z], [0, 1/z, -y/z]], built without the (N, 2, 3) middle.
    a = Dp * inv_z[..., None, None]  # (..., N, 2, 2)
    D_r = np.empty(z.shape + (2, 3))
    D_r[..., :2] = a
    D_r[..., 2] = -(a @ xy[..., None])[..., 0]
    mv = m[..., None, :]  # (..., 1, 1, 3)
    D_rm = (D_r * mv).sum(axis=-1)  # (..., N, 2)
    # d uv / d p_C = D_r (I - 2 m m^T); then times R for d uv / d p_B.
    G = (D_r - 2.0 * D_rm[..., None] * mv) @ R[..., None, :, :]
    H_pose = np.empty(z.shape + (2, 6))
    # d p_C / d w = -R [p_B]x, and g (-[p]x) = (p x g)^T for a row vector g.
    px, py, pz = (points_in_base[..., i, None] for i in range(3))
    gx, gy, gz = G[..., 0], G[..., 1], G[..., 2]
    H_pose[..., 0] = py * gz - pz * gy
    H_pose[..., 1] = pz * gx - px * gz
    H_pose[..., 2] = px * gy - py * gx
    H_pose[..., 3:] = G
    # d p' / d m = -2 (s I + m p_C^T); d p' / d delta = -2 m; d m / d tangent = basis.
    B = basis[..., None, :, :]  # (..., 1, 3, 2)
    H_plane = np.empty(z.shape + (2, 3))
    H_plane[..., :2] = -2.0 * (s[..., None, None] * (D_r @ B)
                               + D_rm[..., None] * (p_c @ basis)[..., None, :])
    H_plane[..., 2] = -2.0 * D_rm
    return uv, valid, {"pose": H_pose, "plane": H_plane, "point": G}


def robustify(kernel: gtsam.noiseModel.mEstimator.Base | VectorKernel, sigma: float,
              error: FloatArray, H: dict[str, FloatArray] | None) -> FloatArray:
    """Per-point robust kernel on pixel errors (..., N, 2), GTSAM ``noiseModel.Robust`` style.

    For the whitened residual ``e_i = r_i / sigma`` of a point, ``u = |e_i|``: the cost
    (no Jacobians asked, as in ``error()``) is ``rho(u)``, returned as
    ``e_i sqrt(2 rho(u)) / u``; the linearisation (Jacobians asked) is reweighted as
    GTSAM's ``Robust::WhitenSystem`` does, residual and Jacobian rows (``H`` values
    (..., N, 2, d), scaled in place of the dict) times ``sqrt(w(u))``. ``rho`` and ``w`` are
    the kernel's own ``loss`` and ``weight``.
    """
    e = error / sigma
    u = np.sqrt((e**2).sum(axis=-1))
    if isinstance(kernel, VectorKernel):
        loss_of, weight_of = kernel.loss, kernel.weight
    else:
        def loss_of(x):
            return np.array([kernel.loss(float(v)) for v in x.ravel()]).reshape(x.shape)

        def weight_of(x):
            return np.array([kernel.weight(float(v)) for v in x.ravel()]).reshape(x.shape)
    if H is None:
        g = np.where(u > 1e-12, np.sqrt(2.0 * loss_of(u)) / np.maximum(u, 1e-300), 1.0)
        return g[..., None] * e
    sw = np.sqrt(weight_of(u))
    for name in H:
        H[name] = (sw / sigma)[..., None, None] * H[name]
    return sw[..., None] * e


def _as_points(points: ArrayLike, name: str) -> FloatArray:
    p = np.atleast_2d(np.asarray(points, dtype=float))
    if p.ndim != 2 or p.shape[1] != 3 or not np.all(np.isfinite(p)):
        raise ValueError(f"{name} must be finite points of shape (N, 3), got {p.shape}")
    return np.ascontiguousarray(p)


def _as_pixels(measured: ArrayLike, n: int) -> FloatArray:
    z = np.asarray(measured, dtype=float).reshape(-1, 2) if np.size(measured) else None
    if z is None or z.shape != (n, 2) or not np.all(np.isfinite(z)):
        raise ValueError(f"measured must be {n} finite pixel pairs, got {np.shape(measured)}")
    return z


def _check_noise(noise_model: gtsam.noiseModel.Base, dim: int) -> None:
    if noise_model.dim() != dim:
        raise ValueError(f"noise model has dimension {noise_model.dim()}, factor needs {dim}")


class _MirrorFactor(gtsam.CustomFactor):
    """Shared evaluation for the three public factors."""

    _kernel = None  # per-point m-estimator (MirrorImageFactor only)
    _sigma = 1.0
    _primed: tuple | None = None  # this factor's share of a mirror_factors.batch evaluation

    @staticmethod
    def _answer(primed: tuple, jacobians: gtsam.JacobianVector | None) -> FloatArray:
        if jacobians is not None:
            jacobians[0], jacobians[1] = primed[2], primed[3]
            if primed[4] is not None:
                jacobians[2] = primed[4]
        return primed[1]

    def _setup(self, measured: FloatArray, points: FloatArray, calibration: Calibration,
               throw_cheirality: bool) -> None:
        self._measured = measured
        self._points = points
        self._calibration = calibration
        self._project = BatchProjector(calibration)
        self._throw = throw_cheirality

    def _robustify(self, error: FloatArray, H: dict[str, FloatArray] | None) -> FloatArray:
        return robustify(self._kernel, self._sigma, error, H)

    def measured(self) -> FloatArray:
        """The measured pixels, (2,) for one point or (N, 2) for an image."""
        return self._measured.copy()

    def calibration(self) -> Calibration:
        return self._calibration

    def _evaluate(self, values: gtsam.Values, jacobians: gtsam.JacobianVector | None,
                  with_point: bool) -> FloatArray:
        primed = self._primed
        if primed is not None and primed[0] == (jacobians is not None):
            return self._answer(primed, jacobians)
        keys = self.keys()
        points = values.atPoint3(keys[2]).reshape(1, 3) if with_point else self._points
        T = values.atPose3(keys[0]).matrix()
        plane = values.atOrientedPlane3(keys[1])
        basis = plane.normal().basis() if jacobians is not None else None
        uv, valid, H = reflected_projection(T, plane.planeCoefficients(), points,
                                            self._project, basis)
        if self._throw and not valid.all():
            raise CheiralityError(f"point(s) {np.flatnonzero(~valid).tolist()} behind the "
                                  "camera or the mirror")
        error = uv - self._measured.reshape(-1, 2)
        error[~valid] = 2.0 * self._project.fx
        if self._kernel is not None:
            error = self._robustify(error, H if jacobians is not None else None)
        if jacobians is not None:
            jacobians[0] = H["pose"].reshape(-1, 6)
            jacobians[1] = H["plane"].reshape(-1, 3)
            if with_point:
                jacobians[2] = H["point"].reshape(-1, 3)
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
        _check_noise(noise_model, 2)
        self._setup(_as_pixels(measured, 1)[0], _as_points(point_in_base, "point_in_base"),
                    calibration, throw_cheirality)
        super().__init__(noise_model, [cam_from_base_key, mirror_key], self._error)

    def point_in_base(self) -> FloatArray:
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
    """

    def __init__(self, measured: ArrayLike, noise_model: gtsam.noiseModel.Base,
                 cam_from_base_key: int, mirror_key: int, points_in_base: ArrayLike,
                 calibration: Calibration, throw_cheirality: bool = False,
                 point_kernel: gtsam.noiseModel.mEstimator.Base | VectorKernel | None = None
                 ) -> None:
        points = _as_points(points_in_base, "points_in_base")
        _check_noise(noise_model, 2 * len(points))
        self._setup(_as_pixels(measured, len(points)), points, calibration, throw_cheirality)
        if point_kernel is not None:
            sigmas = np.asarray(noise_model.sigmas())
            if not np.allclose(sigmas, sigmas[0]):
                raise ValueError("point_kernel needs an isotropic noise model")
            self._kernel, self._sigma = point_kernel, float(sigmas[0])
            noise_model = gtsam.noiseModel.Unit.Create(2 * len(points))
        super().__init__(noise_model, [cam_from_base_key, mirror_key], self._error)

    def points_in_base(self) -> FloatArray:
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
        _check_noise(noise_model, 2)
        self._setup(_as_pixels(measured, 1)[0], np.zeros((1, 3)), calibration,
                    throw_cheirality)
        super().__init__(noise_model, [cam_from_base_key, mirror_key, point_key], self._error)

    def _error(self, this: gtsam.CustomFactor, values: gtsam.Values,
               jacobians: gtsam.JacobianVector | None) -> FloatArray:
        return self._evaluate(values, jacobians, with_point=True)
