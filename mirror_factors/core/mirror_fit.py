"""A mirror from a known cam_from_base, in closed form, and a robust choice per image.

With ``p_i`` a point in the camera frame and ``u_i`` the unit ray of its reflection, the
virtual point ``p'_i = lambda u_i`` and ``p_i - p'_i`` is parallel to the normal n (eq. 1),
so n lies in span(p_i, u_i): ``n . (p_i x u_i) = 0``. Two or more points give n as the null
vector of the stacked ``p_i x u_i``; then ``p'_i = p_i + 2 (d - n . p_i) n`` must lie on the
ray, which is linear in d. The robust choice tries every pair of points (and all of them) and
keeps the mirror with the least robust reprojection cost, so that one gross outlier among an
image's points cannot pull its mirror.
"""

from __future__ import annotations

from itertools import combinations

import numpy as np
from numpy.typing import NDArray

from mirror_factors.core.geometry import reflect_points

FloatArray = NDArray[np.float64]


def mirror_from_rays(points_in_cam: FloatArray, normalized: FloatArray,
                     min_conditioning: float = 0.05) -> tuple[FloatArray, float] | None:
    """Least-squares mirror ``(n, d)``, d > 0, from >= 2 points (k, 3) and rays (k, 2).

    None when the planes span(p_i, u_i) are too close to one another to fix the normal
    (second singular value below ``min_conditioning`` times the first).
    """
    u = np.column_stack([normalized, np.ones(len(normalized))])
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    c = np.cross(points_in_cam, u)
    c_norm = np.linalg.norm(c, axis=1, keepdims=True)
    if np.any(c_norm < 1e-12):
        return None
    _, s, vt = np.linalg.svd(c / c_norm)
    if len(s) >= 2 and s[1] < min_conditioning * s[0]:
        return None  # the points and rays (nearly) do not fix the normal
    n = vt[-1]
    # (I - u u^T)(p + 2 (d - n.p) n) = 0  ->  a d = b for each point, stacked.
    P = np.eye(3) - u[:, :, None] * u[:, None, :]
    a = 2.0 * P @ n  # (k, 3)
    b = -np.einsum("kij,kj->ki", P, points_in_cam - 2.0 * (points_in_cam @ n)[:, None] * n)
    denom = float((a * a).sum())
    if denom < 1e-18:
        return None
    d = float((a * b).sum() / denom)
    if d < 0:
        n, d = -n, -d
    return n, d


def ray_residuals(points_in_cam: FloatArray, normalized: FloatArray, n: FloatArray,
                  d: float) -> FloatArray:
    """Normalised-image residual norms (k,) of points reflected in ``(n, d)``; inf if invalid."""
    q = reflect_points(points_in_cam, n, d)
    ok = (q[:, 2] > 1e-9) & (points_in_cam @ n < d)
    r = np.full(len(q), np.inf)
    r[ok] = np.linalg.norm(q[ok, :2] / q[ok, 2:3] - normalized[ok], axis=1)
    return r


def robust_mirror(points_in_cam: FloatArray, normalized: FloatArray, cost,
                  initial: tuple[FloatArray, float] | None = None,
                  max_subsets: int = 30, rng: np.random.Generator | None = None
                  ) -> tuple[FloatArray, float] | None:
    """The candidate mirror of least ``cost(residuals)``: ``initial``, all points, each pair.

    ``cost`` maps residual norms (k,) in normalised units to a scalar (e.g. a sum of robust
    losses). Images with many points try ``max_subsets`` random pairs.
    """
    k = len(points_in_cam)
    candidates = [] if initial is None else [initial]
    subsets = [tuple(range(k))] if k >= 2 else []
    pairs = list(combinations(range(k), 2))
    if len(pairs) > max_subsets:
        rng = rng or np.random.default_rng(0)
        pairs = [pairs[i] for i in rng.choice(len(pairs), max_subsets, replace=False)]
    subsets += pairs
    for sub in subsets:
        idx = list(sub)
        m = mirror_from_rays(points_in_cam[idx], normalized[idx])
        if m is not None:
            candidates.append(m)
    best, best_cost = None, np.inf
    for n, d in candidates:
        c = cost(ray_residuals(points_in_cam, normalized, n, d))
        if c < best_cost:
            best, best_cost = (n, d), c
    return best
