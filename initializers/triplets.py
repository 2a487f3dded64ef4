"""The 3-image solution of Hesch et al., Section 3.3 (eq. 13-16), batched over triplets.

Shapes: C triplets (or P3P combinations of triplets), 3 images each, 3 probe points each.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from initializers.rotations import average_rotations, skew, so3_exp

FloatArray = NDArray[np.float64]
_PAIRS = ((0, 1), (0, 2), (1, 2))


def _rotation_axis(Q: FloatArray) -> FloatArray:
    """Unit eigenvector of eigenvalue 1 of rotations Q (..., 3, 3), up to sign (eq. 13).

    The symmetric part of a rotation by theta has eigenvalues 1, cos theta, cos theta; its top
    eigenvector is the axis, well-defined for theta away from 0 (unlike vee(Q - Q^T), which
    vanishes again at theta = pi, i.e. for mirrors 90 deg apart).
    """
    _, vecs = np.linalg.eigh(0.5 * (Q + np.swapaxes(Q, -1, -2)))
    return vecs[..., :, -1]


def solve_triplets(A: FloatArray, b: FloatArray) -> dict[str, FloatArray]:
    """cam_from_base and three mirrors from ``{A_j, b_j}`` (C, 3, 3, 3), (C, 3, 3).

    Returns ``R`` (C, 3, 3), ``t`` (C, 3), ``n`` (C, 3, 3) unit normals (camera to mirror),
    ``d`` (C, 3) > 0, and ``conditioning`` (C,): the smallest sine among the cross products of
    eq. (14), near 0 when the three mirror normals are close to coplanar.
    """
    m = {}
    for j, k in _PAIRS:
        m[j, k] = _rotation_axis(A[:, j] @ np.swapaxes(A[:, k], -1, -2))
    # eq. (14); m_21 = -m_12 up to the sign each axis already has, so only the line matters.
    raw = np.stack([np.cross(m[0, 2], m[0, 1]), np.cross(m[0, 1], m[1, 2]),
                    np.cross(m[0, 2], m[1, 2])], axis=1)
    sines = np.linalg.norm(raw, axis=-1)
    n = raw / np.maximum(sines, 1e-300)[..., None]
    M = np.eye(3) - 2.0 * n[..., :, None] * n[..., None, :]  # (C, 3, 3, 3)
    R = average_rotations(M @ A)  # eq. (15) then Appendix 1
    # eq. (16): [M_j, 2 n_j e_j] [t; d_1; d_2; d_3] = b_j, least squares.
    C = len(A)
    D = np.zeros((C, 3, 3, 6))
    D[..., :3] = M
    for j in range(3):
        D[:, j, :, 3 + j] = 2.0 * n[:, j]
    D = D.reshape(C, 9, 6)
    c = b.reshape(C, 9)
    DtD = np.swapaxes(D, -1, -2) @ D
    Dtc = np.einsum("cij,ci->cj", D, c)
    x = np.linalg.solve(DtD + 1e-12 * np.eye(6), Dtc[..., None])[..., 0]
    t, d = x[:, :3], x[:, 3:]
    sign = np.where(d < 0.0, -1.0, 1.0)
    return {"R": R, "t": t, "n": n * sign[..., None], "d": d * sign,
            "conditioning": sines.min(axis=1)}


def reflect_project(R: FloatArray, t: FloatArray, n: FloatArray, d: FloatArray,
                    points: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Normalised image coordinates (..., P, 2) and depths (..., P) of the reflections.

    ``R`` (..., 3, 3), ``t`` (..., 3), ``n`` (..., 3), ``d`` (...), ``points`` (..., P, 3).
    """
    p_c = np.einsum("...ij,...pj->...pi", R, points) + t[..., None, :]
    s = np.einsum("...pi,...i->...p", p_c, n) - d[..., None]
    p_r = p_c - 2.0 * s[..., None] * n[..., None, :]
    z = p_r[..., 2]
    return p_r[..., :2] / np.where(np.abs(z) > 1e-12, z, 1e-12)[..., None], z


def _tangent_basis(n: FloatArray) -> FloatArray:
    """Orthonormal bases (..., 3, 2) of the planes orthogonal to unit vectors n (..., 3)."""
    helper = np.where(np.abs(n[..., :1]) < 0.9, [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    B1 = np.cross(n, helper)
    B1 /= np.linalg.norm(B1, axis=-1, keepdims=True)
    return np.stack([B1, np.cross(n, B1)], axis=-1)


def triplet_jacobians(R: FloatArray, t: FloatArray, n: FloatArray, d: FloatArray,
                      points: FloatArray, xy: FloatArray | None = None):
    """Residuals and Jacobians of the normalised reflected projections of each triplet.

    Pose error ``[d_theta; d_t]`` (``R <- Exp(d_theta) R``, ``t <- t + d_t``); mirror j
    error ``[a (2); e]`` (``n <- normalise(n + B a)``, ``d <- d + e``). Shapes: ``R``
    (C, 3, 3), ``t`` (C, 3), ``n`` (C, J, 3), ``d`` (C, J), ``points`` (C, J, P, 3), ``xy``
    (C, J, P, 2). Returns residual (C, J, 2P) (prediction - measurement, or the prediction
    when ``xy`` is None), H_pose (C, J, 2P, 6), H_mirror (C, J, 2P, 3) and the bases.
    """
    C, J, P, _ = points.shape
    Rp = np.einsum("cik,cjpk->cjpi", R, points)  # R p_B, (C, J, P, 3)
    p_c = Rp + t[:, None, None, :]
    nn = n[:, :, None, :]
    s = np.einsum("cjpi,cji->cjp", p_c, n) - d[:, :, None]
    p_r = p_c - 2.0 * s[..., None] * nn  # eq. (4)
    z = p_r[..., 2]
    x, y = p_r[..., 0] / z, p_r[..., 1] / z
    D_proj = np.zeros((C, J, P, 2, 3))
    D_proj[..., 0, 0] = 1.0 / z
    D_proj[..., 1, 1] = 1.0 / z
    D_proj[..., 0, 2] = -x / z
    D_proj[..., 1, 2] = -y / z
    M = np.eye(3) - 2.0 * n[..., :, None] * n[..., None, :]  # (C, J, 3, 3)
    D_c = D_proj @ M[:, :, None]  # d xy / d p_C
    H_pose = np.concatenate([D_c @ -skew(Rp), D_c], axis=-1)  # (C, J, P, 2, 6)
    B = _tangent_basis(n)  # (C, J, 3, 2)
    # dp'/dn = -2 (s I + n p_C^T), dp'/dd = 2 n.
    dpr_dn = -2.0 * (s[..., None, None] * np.eye(3) + nn[..., :, None] * p_c[..., None, :])
    H_m = np.concatenate([D_proj @ dpr_dn @ B[:, :, None],
                          D_proj @ (2.0 * nn[..., :, None])], axis=-1)  # (C, J, P, 2, 3)
    pred = np.stack([x, y], axis=-1)
    r = pred if xy is None else pred - xy
    return (r.reshape(C, J, 2 * P), H_pose.reshape(C, J, 2 * P, 6),
            H_m.reshape(C, J, 2 * P, 3), B)


def _normal_equations(H_pose: FloatArray, H_m: FloatArray) -> FloatArray:
    """The (C, 6 + 3J, 6 + 3J) information matrices ``H^T H`` of the stacked Jacobians."""
    C, J = H_pose.shape[:2]
    H = np.zeros((C, J, H_pose.shape[2], 6 + 3 * J))
    H[..., :6] = H_pose
    for j in range(J):
        H[:, j, :, 6 + 3 * j: 9 + 3 * j] = H_m[:, j]
    H = H.reshape(C, -1, 6 + 3 * J)
    return H


def refine_triplets(sol: dict[str, FloatArray], points: FloatArray, xy: FloatArray,
                    iterations: int = 6) -> dict[str, FloatArray]:
    """Gauss-Newton on each triplet's own 15 unknowns (18 measurements), batched.

    The closed form of eq. (13)-(16) ignores noise; a few Gauss-Newton steps make each
    triplet's solution its own maximum-likelihood estimate, so that the covariance of
    eq. (17) describes it and the information-weighted fusion of many triplets is sound.
    A step that does not lower a triplet's cost is not taken.
    """
    R, t, n, d = sol["R"].copy(), sol["t"].copy(), sol["n"].copy(), sol["d"].copy()
    C, J = n.shape[:2]
    r, Hp, Hm, B = triplet_jacobians(R, t, n, d, points, xy)
    cost = (r**2).sum(axis=(1, 2))
    for _ in range(iterations):
        H = _normal_equations(Hp, Hm)
        rr = r.reshape(C, -1)
        A = np.swapaxes(H, -1, -2) @ H
        A += 1e-9 * np.eye(A.shape[-1]) * np.trace(A, axis1=1, axis2=2)[:, None, None]
        step = -np.linalg.solve(A, np.einsum("cri,cr->ci", H, rr)[..., None])[..., 0]
        R_new = so3_exp(step[:, :3]) @ R
        t_new = t + step[:, 3:6]
        mir = step[:, 6:].reshape(C, J, 3)
        n_new = n + np.einsum("cjik,cjk->cji", B, mir[..., :2])
        n_new /= np.linalg.norm(n_new, axis=-1, keepdims=True)
        d_new = d + mir[..., 2]
        r_new, Hp_new, Hm_new, B_new = triplet_jacobians(R_new, t_new, n_new, d_new, points, xy)
        cost_new = (r_new**2).sum(axis=(1, 2))
        better = np.isfinite(cost_new) & (cost_new < cost)
        if not better.any():
            break
        R[better], t[better], n[better], d[better] = (R_new[better], t_new[better],
                                                      n_new[better], d_new[better])
        r[better], Hp[better], Hm[better], B[better] = (r_new[better], Hp_new[better],
                                                        Hm_new[better], B_new[better])
        cost[better] = cost_new[better]
    return {**sol, "R": R, "t": t, "n": n, "d": d, "fit": cost,
            "info": _pose_information(Hp, Hm)}


def _pose_information(H_pose: FloatArray, H_m: FloatArray) -> FloatArray:
    """Information (C, 6, 6) of the pose with the mirrors marginalised (Schur complement)."""
    I_pp = np.einsum("cjri,cjrk->cik", H_pose, H_pose)
    I_pm = np.einsum("cjri,cjrk->cjik", H_pose, H_m)  # (C, J, 6, 3)
    I_mm = np.einsum("cjri,cjrk->cjik", H_m, H_m) + 1e-15 * np.eye(3)
    schur = I_pp - np.einsum("cjik,cjkl,cjml->cim", I_pm, np.linalg.inv(I_mm), I_pm)
    return 0.5 * (schur + np.swapaxes(schur, -1, -2))


def pose_covariances(R: FloatArray, t: FloatArray, n: FloatArray, d: FloatArray,
                     points: FloatArray, sigma: float) -> FloatArray:
    """Cramer-Rao covariance (C, 6, 6) of each triplet's cam_from_base, mirrors marginalised.

    The ``(H_k^T Q^-1 H_k)^-1`` of eq. (17) in normalised image coordinates (``sigma`` =
    pixel sigma / focal length), in the error convention of :func:`triplet_jacobians`.
    """
    _, Hp, Hm, _ = triplet_jacobians(R, t, n, d, points)
    return np.linalg.pinv(_pose_information(Hp, Hm) / sigma**2, hermitian=True)
