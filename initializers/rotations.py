"""Quaternions of rotation matrices and the rotation average of Appendix 1, vectorised.

Quaternions here are Hamilton, ``[w, x, y, z]``; the paper uses JPL ordering, which changes
signs inside L(q) but not the average.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


def quaternions_from_matrices(R: ArrayLike) -> FloatArray:
    """Unit quaternions ``[w, x, y, z]`` (..., 4) of rotation matrices (..., 3, 3)."""
    R = np.asarray(R, dtype=float)
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    # Shepperd: pick the largest of 4w^2, 4x^2, 4y^2, 4z^2 for a well-conditioned division.
    diag = np.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22,
                     1 - m00 + m11 - m22, 1 - m00 - m11 + m22], axis=-1)
    k = np.argmax(diag, axis=-1)
    s = np.sqrt(np.maximum(np.take_along_axis(diag, k[..., None], -1)[..., 0], 1e-300)) * 2
    a = R[..., 2, 1] - R[..., 1, 2]
    b = R[..., 0, 2] - R[..., 2, 0]
    c = R[..., 1, 0] - R[..., 0, 1]
    e = R[..., 0, 1] + R[..., 1, 0]
    f = R[..., 0, 2] + R[..., 2, 0]
    g = R[..., 1, 2] + R[..., 2, 1]
    q = np.empty(R.shape[:-2] + (4,))
    cases = [
        np.stack([s / 4, a / s, b / s, c / s], -1),
        np.stack([a / s, s / 4, e / s, f / s], -1),
        np.stack([b / s, e / s, s / 4, g / s], -1),
        np.stack([c / s, f / s, g / s, s / 4], -1),
    ]
    for i, case in enumerate(cases):
        q = np.where((k == i)[..., None], case, q)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def matrices_from_quaternions(q: ArrayLike) -> FloatArray:
    """Rotation matrices (..., 3, 3) of quaternions ``[w, x, y, z]`` (..., 4)."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def average_rotations(R: ArrayLike, weights: ArrayLike | None = None) -> FloatArray:
    """Average of rotations (..., K, 3, 3) over axis -3 by Appendix 1 (eq. 20-23).

    Eq. (23) stacks ``P L(q_k) q^-1 = k_k dtheta_k / 2`` and takes the right singular vector of
    the smallest singular value. For unit quaternions ``|P L(q_k) x|^2 = |x|^2 - (q_k . x)^2``,
    so that vector is the top eigenvector of ``sum_k w_k^2 q_k q_k^T``, which is what is
    computed here (batched over leading axes; the sign ambiguity of q_k drops out). Optional
    ``weights`` (..., K) scale the rows of eq. (23).
    """
    q = quaternions_from_matrices(R)
    w2 = np.ones(q.shape[:-1]) if weights is None else np.asarray(weights, dtype=float) ** 2
    M = np.einsum("...k,...ki,...kj->...ij", w2, q, q)
    _, vecs = np.linalg.eigh(M)
    return matrices_from_quaternions(vecs[..., :, -1])


def so3_log(R: ArrayLike) -> FloatArray:
    """Rotation vectors (..., 3) of rotation matrices (..., 3, 3) (angles below pi)."""
    return quaternion_log(quaternions_from_matrices(R))


def relative_quaternions(qa: FloatArray, qb: FloatArray) -> FloatArray:
    """``qa * conj(qb)`` (..., 4), the quaternion of ``R(qa) R(qb)^T`` (Hamilton product)."""
    w1, x1, y1, z1 = np.moveaxis(qa, -1, 0)
    w2, x2, y2, z2 = np.moveaxis(qb, -1, 0)
    return np.stack([w1 * w2 + x1 * x2 + y1 * y2 + z1 * z2,
                     -w1 * x2 + x1 * w2 - y1 * z2 + z1 * y2,
                     -w1 * y2 + x1 * z2 + y1 * w2 - z1 * x2,
                     -w1 * z2 - x1 * y2 + y1 * x2 + z1 * w2], axis=-1)


def quaternion_log(q: FloatArray) -> FloatArray:
    """Rotation vectors (..., 3) of unit quaternions ``[w, x, y, z]`` (..., 4)."""
    q = np.where(q[..., :1] < 0, -q, q)
    v = q[..., 1:]
    s = np.linalg.norm(v, axis=-1)
    angle = 2.0 * np.arctan2(s, q[..., 0])
    scale = np.where(s > 1e-12, angle / np.maximum(s, 1e-300), 2.0)
    return v * scale[..., None]


def so3_exp(w: ArrayLike) -> FloatArray:
    """Rotation matrices (..., 3, 3) of rotation vectors (..., 3)."""
    w = np.asarray(w, dtype=float)
    half = 0.5 * np.linalg.norm(w, axis=-1)
    sinc = np.where(half > 1e-12, np.sin(half) / np.maximum(half, 1e-300), 1.0)
    q = np.concatenate([np.cos(half)[..., None], 0.5 * sinc[..., None] * w], axis=-1)
    return matrices_from_quaternions(q)
