"""Per-image reflected pose: P3P/PnP with negated image y (Hesch et al., eq. 9-12).

The camera sees the base points through a mirror, i.e. from a left-handed "imaginary" camera
behind it. Negating the y image coordinate turns that into an ordinary right-handed P3P
problem (eq. 9); each solution ``{R~, p~}`` is reflected back (eq. 10) to
``A = F R~`` and ``b = F p~`` with ``F = diag(1, -1, 1)``, so that ``p' = A p_B + b``
(eq. 11-12: ``A = (I - 2 n n^T) R``, ``b = (I - 2 n n^T) t + 2 d n``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
FLIP_Y = np.diag([1.0, -1.0, 1.0])


@dataclass
class ReflectedCandidates:
    """Up to 4 solutions ``A`` (k, 3, 3), ``b`` (k, 3) of one image."""

    A: FloatArray
    b: FloatArray

    def __len__(self) -> int:
        return len(self.A)


def _to_ab(rvecs: Sequence[NDArray], tvecs: Sequence[NDArray]) -> ReflectedCandidates:
    A, b = [], []
    for r, t in zip(rvecs, tvecs, strict=True):
        R, _ = cv2.Rodrigues(np.asarray(r, dtype=float))
        A.append(FLIP_Y @ R)
        b.append(FLIP_Y @ np.asarray(t, dtype=float).ravel())
    return ReflectedCandidates(np.array(A).reshape(-1, 3, 3), np.array(b).reshape(-1, 3))


def reflected_candidates(points_in_base: FloatArray,
                         normalized: FloatArray) -> ReflectedCandidates:
    """Solutions ``{A, b}`` for one image from (k, 3) base points and (k, 2) normalised,
    undistorted image coordinates of their reflections (k >= 3).

    k = 3: all P3P solutions (OpenCV, Ding et al. 2023), up to 4. k > 3: one solution, the
    global SQPnP optimum over all points refined by Levenberg-Marquardt.
    """
    obj = np.ascontiguousarray(points_in_base, dtype=np.float64).reshape(-1, 3)
    img = np.ascontiguousarray(normalized, dtype=np.float64).reshape(-1, 2) * [1.0, -1.0]
    K = np.eye(3)
    if len(obj) == 3:
        try:
            _, rvecs, tvecs = cv2.solveP3P(obj, img, K, None, flags=cv2.SOLVEPNP_P3P)
        except cv2.error:
            return ReflectedCandidates(np.zeros((0, 3, 3)), np.zeros((0, 3)))
        return _to_ab(rvecs, tvecs)
    try:
        ok, rvec, tvec = cv2.solvePnP(obj, img, K, None, flags=cv2.SOLVEPNP_SQPNP)
        if ok:
            rvec, tvec = cv2.solvePnPRefineLM(obj, img, K, None, rvec, tvec)
    except cv2.error:
        ok = False
    if not ok:
        return ReflectedCandidates(np.zeros((0, 3, 3)), np.zeros((0, 3)))
    return _to_ab([rvec], [tvec])
