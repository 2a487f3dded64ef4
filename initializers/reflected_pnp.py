"""Per-image reflected pose: P3P/PnP with negated image y (Hesch et al., eq. 9-12).

The camera sees the base points through a mirror, i.e. from a left-handed "imaginary" camera
behind it. Negating the y image coordinate turns that into an ordinary right-handed P3P
problem (eq. 9); each solution ``{R~, p~}`` is reflected back (eq. 10) to
``A = F R~`` and ``b = F p~`` with ``F = diag(1, -1, 1)``, so that ``p' = A p_B + b``
(eq. 11-12: ``A = (I - 2 n n^T) R``, ``b = (I - 2 n n^T) t + 2 d n``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from initializers.rotations import so3_exp

FloatArray = NDArray[np.float64]
FLIP_Y = np.diag([1.0, -1.0, 1.0])


@dataclass
class ReflectedCandidates:
    """Up to 4 solutions ``A`` (k, 3, 3), ``b`` (k, 3) of one image, and which of its points
    agree with them (``inliers``, None when all were used)."""

    A: FloatArray
    b: FloatArray
    inliers: NDArray[np.bool_] | None = None

    def __len__(self) -> int:
        return len(self.A)


def _to_ab(rvecs: Sequence[NDArray], tvecs: Sequence[NDArray]) -> ReflectedCandidates:
    A, b = [], []
    for r, t in zip(rvecs, tvecs, strict=True):
        R, _ = cv2.Rodrigues(np.asarray(r, dtype=float))
        A.append(FLIP_Y @ R)
        b.append(FLIP_Y @ np.asarray(t, dtype=float).ravel())
    return ReflectedCandidates(np.array(A).reshape(-1, 3, 3), np.array(b).reshape(-1, 3))


_NONE = ReflectedCandidates(np.zeros((0, 3, 3)), np.zeros((0, 3)))
MIN_RANSAC_POINTS = 6
MIN_INLIER_FRACTION = 0.5


def reflected_candidates(points_in_base: FloatArray, normalized: FloatArray,
                         threshold: float | None = None) -> ReflectedCandidates:
    """Solutions ``{A, b}`` for one image from (k, 3) base points and (k, 2) normalised,
    undistorted image coordinates of their reflections (k >= 3).

    k = 3: all P3P solutions (OpenCV, Ding et al. 2023), up to 4. k > 3: one solution, the
    global SQPnP optimum refined by Levenberg-Marquardt. With ``threshold`` (normalised
    image units) and k >= 6, the pose is found by RANSAC (OpenCV's USAC with P3P samples)
    and refined on its inliers, so that gross outliers among many points cannot move it; an
    image where fewer than half of the points agree on a pose gives no solution.
    """
    obj = np.ascontiguousarray(points_in_base, dtype=np.float64).reshape(-1, 3)
    img = np.ascontiguousarray(normalized, dtype=np.float64).reshape(-1, 2) * [1.0, -1.0]
    K = np.eye(3)
    if len(obj) == 3:
        try:
            _, rvecs, tvecs = cv2.solveP3P(obj, img, K, None, flags=cv2.SOLVEPNP_P3P)
        except cv2.error:
            return _NONE
        return _to_ab(rvecs, tvecs)
    inliers = None
    if threshold is not None and len(obj) >= MIN_RANSAC_POINTS:
        try:
            ok, rvec, tvec, idx = cv2.solvePnPRansac(
                obj, img, K, None, flags=cv2.SOLVEPNP_P3P, reprojectionError=threshold,
                confidence=0.9999, iterationsCount=500)
        except cv2.error:
            ok, idx = False, None
        if not ok or idx is None or len(idx) < max(4, MIN_INLIER_FRACTION * len(obj)):
            return _NONE
        inliers = np.zeros(len(obj), dtype=bool)
        inliers[np.ravel(idx)] = True
        obj, img = obj[inliers], img[inliers]
    try:
        ok, rvec, tvec = cv2.solvePnP(obj, img, K, None, flags=cv2.SOLVEPNP_SQPNP)
        if ok:
            rvec, tvec = cv2.solvePnPRefineLM(obj, img, K, None, rvec, tvec)
    except cv2.error:
        ok = False
    if not ok:
        return _NONE
    out = _to_ab([rvec], [tvec])
    out.inliers = inliers
    return out


RAYLEIGH_MEDIAN = float(np.sqrt(2.0 * np.log(2.0)))  # median of |r| / sigma, r 2-D Gaussian


def least_median_scale(points_in_base: FloatArray, normalized: FloatArray,
                       rng: np.random.Generator, samples: int = 30) -> float:
    """The residual scale (per-axis sigma, normalised units) of one image's best pose, with
    no threshold, that up to half of its k >= 4 points being outliers does not move. NaN
    where no triple gives a pose.

    Least median of squares finds the pose: P3P on ``samples`` random triples, each
    solution scored by the median of its errors on the points outside its triple (the
    three it is solved from sit on it exactly: scored on all k, 6 points gave 0.2 sigma).
    That least median is still no scale: it is the least of 30 and a P3P pose's errors
    grow away from its triple (1.1-1.2 sigma at 6 to 54 points, 1.7 with 30 % gross
    outliers at 54). The scale is the reweighted least-squares one that follows it
    (Rousseeuw and Leroy, 1987; :func:`_reweighted_scale`): simulated planar images at
    1 px, median 0.98-1.0 sigma at every k from 6 to 54, 0.98 with 30 % outliers at 54.
    """
    obj = np.ascontiguousarray(points_in_base, dtype=np.float64).reshape(-1, 3)
    img = np.ascontiguousarray(normalized, dtype=np.float64).reshape(-1, 2) * [1.0, -1.0]
    rvecs, tvecs, triples = [], [], []
    for idx in np.argsort(rng.random((samples, len(obj))), axis=1)[:, :3]:
        try:
            _, r, t = cv2.solveP3P(obj[idx], img[idx], np.eye(3), None, flags=cv2.SOLVEPNP_P3P)
        except cv2.error:
            continue
        rvecs += [np.ravel(v) for v in r]
        tvecs += [np.ravel(v) for v in t]
        triples += [idx] * len(r)
    if not rvecs:
        return float("nan")
    R = so3_exp(np.array(rvecs, dtype=float))  # (H, 3, 3)
    v = obj @ np.swapaxes(R, -1, -2) + np.array(tvecs, dtype=float)[:, None, :]  # (H, k, 3)
    front = v[..., 2] > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        err = np.linalg.norm(v[..., :2] / v[..., 2:3] - img, axis=-1)
    err = np.where(front, err, np.inf)
    # scored on the points outside the triple: the three it was solved from sit on it
    # exactly, which for a few points (6: half of them) pulls the median to nothing
    np.put_along_axis(err, np.array(triples), np.nan, axis=1)
    medians = np.nanmedian(err, axis=1)
    h = int(np.argmin(medians))
    if not np.isfinite(medians[h]):
        return float("nan")
    return _reweighted_scale(obj, img, np.asarray(rvecs[h], dtype=float).reshape(3, 1),
                             np.asarray(tvecs[h], dtype=float).reshape(3, 1))


INLIER_SIGMAS = 3.0  # a 2-D error beyond 3 sigma: 1.1 % of Gaussian errors


def _reweighted_scale(obj: FloatArray, img: FloatArray, rvec: FloatArray, tvec: FloatArray,
                      rounds: int = 10) -> float:
    """The reweighted least-squares scale from a least-median pose (see
    :func:`least_median_scale`). NaN with fewer than 4 points.

    The first fit takes every point: the points a P3P pose fits best lie around its own
    sample, and a refit on them alone extrapolates badly to the rest, which then look like
    outliers; its scale is the median error's, robust to the minority of outliers that pull
    the fit. Each round then refits on the points within :data:`INLIER_SIGMAS`."""
    k = len(obj)
    if k < 4:
        return float("nan")
    keep = np.ones(k, dtype=bool)
    scale = float("nan")
    for r in range(rounds):
        try:
            rvec, tvec = cv2.solvePnPRefineLM(obj[keep], img[keep], np.eye(3), None, rvec, tvec)
        except cv2.error:
            break
        proj, _ = cv2.projectPoints(obj, rvec, tvec, np.eye(3), None)
        err = np.linalg.norm(proj.reshape(-1, 2) - img, axis=1)
        n = int(keep.sum())
        if r == 0:  # the median error, over Rayleigh's, corrected for the 6 dof fitted
            scale = float(np.median(err)) / RAYLEIGH_MEDIAN * math.sqrt(2 * k / (2 * k - 6))
        else:
            scale = float(np.sqrt(np.sum(err[keep] ** 2) / (2 * n - 6)))
        new = err <= INLIER_SIGMAS * scale
        if new.sum() < 4 or np.array_equal(new, keep):
            break
        keep = new
    return scale
