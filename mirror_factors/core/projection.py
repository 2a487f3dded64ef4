"""The measurement model of Hesch et al. (eq. 3-6), vectorised, with analytic Jacobians.

For a point ``p_B`` (3,) in the base frame, cam_from_base ``T = [R | t]`` and a mirror
``m . x + delta = 0`` in the camera frame (``gtsam.OrientedPlane3`` coefficients):

    p_C  = R p_B + t                          (eq. 3)
    p'   = p_C - 2 (m . p_C + delta) m        (eq. 4-5, the reflected point)
    z    = K(p'_xy / p'_z)                    (eq. 6, ``calibration.uncalibrate``)

This is the one implementation of the model: the factors, :mod:`batch`, the pipeline's
residuals, the report and the analytical initializer all evaluate it here.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import gtsam
import numpy as np
from numpy.typing import ArrayLike, NDArray

from mirror_factors.core.cameras import Calibration, ColmapCalibration

FloatArray = NDArray[np.float64]
_MIN_DEPTH = 1e-9


class BatchProjector:
    """``calibration.uncalibrate`` over (..., 2) intrinsic coordinates, with ``Dp``."""

    def __init__(self, calibration: Calibration) -> None:
        self.calibration = calibration
        self.fx = float(calibration.fx())
        self._linear = isinstance(calibration, gtsam.Cal3_S2)
        self._batch = isinstance(calibration, ColmapCalibration)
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
        if self._batch:
            uv_b, Dp_b = self.calibration.uncalibrate_batch(flat)
            return uv_b.reshape(xy.shape), Dp_b.reshape(xy.shape + (2,))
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



def normalized_projector() -> BatchProjector:
    """The identity calibration: :func:`reflected_projection` in normalised coordinates."""
    return BatchProjector(gtsam.Cal3_S2(1.0, 1.0, 0.0, 0.0, 0.0))


@dataclass(frozen=True)
class PaddedImages:
    """Images of unequal point counts as arrays: F images, up to P points each.

    ``points`` (F, P, 3) and ``pixels`` (F, P, 2); ``counts`` (F,) real entries per image.
    Padding repeats an image's first point (valid wherever the image is), so padded rows never
    change which configurations are valid; they are dropped by :meth:`unpad`.
    """

    points: FloatArray
    pixels: FloatArray
    counts: NDArray[np.intp]

    @classmethod
    def of(cls, points: Sequence[ArrayLike], pixels: Sequence[ArrayLike]) -> PaddedImages:
        counts = np.array([len(p) for p in points], dtype=np.intp)
        F, P = len(points), int(counts.max()) if len(counts) else 0
        pts, px = np.zeros((F, max(P, 1), 3)), np.zeros((F, max(P, 1), 2))
        for i, (p, z) in enumerate(zip(points, pixels, strict=True)):
            n = counts[i]
            if n:
                pts[i, :n], pts[i, n:] = p, np.asarray(p)[0]
                px[i, :n], px[i, n:] = z, np.asarray(z)[0]
        return cls(pts, px, counts)

    @property
    def mask(self) -> NDArray[np.bool_]:
        return np.arange(self.points.shape[1]) < self.counts[:, None]

    def unpad(self, array: NDArray) -> list[NDArray]:
        """Per image, the real rows of ``array`` (F, P, ...)."""
        return [array[i, :n] for i, n in enumerate(self.counts)]


def reproject_images(cam_from_base: FloatArray, planes: FloatArray,
                     points: Sequence[ArrayLike], project: BatchProjector
                     ) -> list[FloatArray]:
    """Predicted pixels (k_i, 2) of each image's points (k_i, 3) through its mirror
    ``planes[i]`` (F, 4); NaN where a point is behind the camera or the mirror."""
    if not len(points):
        return []
    padded = PaddedImages.of(points, [np.zeros((len(p), 2)) for p in points])
    uv, _, _ = reflected_projection(cam_from_base, planes, padded.points, project)
    return padded.unpad(uv)
