"""The 3-image solution of Hesch et al., Section 3.3 (eq. 13-16), batched over triplets.

Shapes: C triplets (or P3P combinations of triplets), 3 images each, 3 probe points each.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from initializers.rotations import average_rotations, so3_exp
from mirror_factors.core.projection import normalized_projector, reflected_projection

FloatArray = NDArray[np.float64]
_NORMALIZED = normalized_projector()


@dataclass(frozen=True)
class TripletSolutions:
    """C triplet solutions: cam_from_base ``R`` (C, 3, 3), ``t`` (C, 3), unit normals ``n``
    (C, 3, 3) pointing from the camera to each mirror, distances ``d`` (C, 3) > 0.

    ``conditioning`` (C,): the smallest sine among the cross products of eq. (14), near 0
    when the three normals are close to coplanar. After :func:`refine_triplets`, ``fit``
    (C,) is each triplet's sum of squared normalised residuals and ``info`` (C, 6, 6) the
    information of its pose (mirrors marginalised, unit noise).
    """

    R: FloatArray
    t: FloatArray
    n: FloatArray
    d: FloatArray
    conditioning: FloatArray
    fit: FloatArray | None = None
    info: FloatArray | None = None

    def take(self, index: NDArray) -> TripletSolutions:
        """The solutions at ``index`` (an index or mask array over C)."""
        def pick(a: FloatArray | None) -> FloatArray | None:
            return None if a is None else a[index]
        return TripletSolutions(self.R[index], self.t[index], self.n[index], self.d[index],
                                self.conditioning[index], pick(self.fit), pick(self.info))
_PAIRS = ((0, 1), (0, 2), (1, 2))


def _rotation_axis(Q: FloatArray) -> FloatArray:
    """Unit eigenvector of eigenvalue 1 of rotations Q (..., 3, 3), up to sign (eq. 13).

    In closed form (numpy's eigh is 8x slower on 3 x 3 matrices, and less accurate at
    small angles): below 90 deg from ``vee(Q - Q^T) = 2 sin theta a``; beyond, where that
    vanishes again at theta = pi (mirrors 90 deg apart), from the symmetric part
    ``cos theta I + (1 - cos theta) a a^T``, which less ``cos theta I`` is rank one: its
    column of largest diagonal is ``a`` scaled.
    """
    vee = np.stack([Q[..., 2, 1] - Q[..., 1, 2], Q[..., 0, 2] - Q[..., 2, 0],
                    Q[..., 1, 0] - Q[..., 0, 1]], axis=-1)
    cos = 0.5 * (np.trace(Q, axis1=-2, axis2=-1) - 1.0)
    S = 0.5 * (Q + np.swapaxes(Q, -1, -2))
    S[..., [0, 1, 2], [0, 1, 2]] -= cos[..., None]
    col = np.argmax(S[..., [0, 1, 2], [0, 1, 2]], axis=-1)
    rank_one = np.take_along_axis(S, col[..., None, None], axis=-1)[..., 0]
    a = np.where(cos[..., None] > 0.0, vee, rank_one)
    return a / np.maximum(np.linalg.norm(a, axis=-1, keepdims=True), 1e-300)


def pair_axes(A: FloatArray) -> dict[tuple[int, int], FloatArray]:
    """Eq. (13) for every pair of candidates of every pair of images of K triplets: ``A``
    (K, 3, k, 3, 3) (k candidates per image) gives ``m[j, j']`` (K, k, k, 3), the axis of
    candidate a of image j with candidate a' of image j' (each pair solved once, not once
    per combination of all three images)."""
    return {(j, k): _rotation_axis(A[:, j, :, None] @ np.swapaxes(A[:, k, None, :], -1, -2))
            for j, k in _PAIRS}


def solve_triplets(A: FloatArray, b: FloatArray,
                   axes: dict[tuple[int, int], FloatArray] | None = None) -> TripletSolutions:
    """cam_from_base and three mirrors from ``{A_j, b_j}`` (C, 3, 3, 3), (C, 3, 3);
    ``axes`` the eq. (13) axes ``m[j, j']`` (C, 3) where already known (:func:`pair_axes`)."""
    m = {}
    for j, k in _PAIRS:
        m[j, k] = (axes[j, k] if axes is not None
                   else _rotation_axis(A[:, j] @ np.swapaxes(A[:, k], -1, -2)))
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
    return TripletSolutions(R, t, n * sign[..., None], d * sign, sines.min(axis=1))


def pose_matrices(R: FloatArray, t: FloatArray) -> FloatArray:
    """4x4 cam_from_base matrices (..., 4, 4) from ``R`` (..., 3, 3) and ``t`` (..., 3)."""
    T = np.zeros(R.shape[:-2] + (4, 4))
    T[..., :3, :3], T[..., :3, 3], T[..., 3, 3] = R, t, 1.0
    return T


def planes(n: FloatArray, d: FloatArray) -> FloatArray:
    """``OrientedPlane3`` coefficients (..., 4) of the mirrors ``{x : n . x = d}``."""
    return np.concatenate([-n, np.asarray(d)[..., None]], axis=-1)


def reflect_project(R: FloatArray, t: FloatArray, n: FloatArray, d: FloatArray,
                    points: FloatArray) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Normalised image coordinates (..., P, 2) of the reflections and their validity.

    ``R`` (..., 3, 3), ``t`` (..., 3), ``n`` (..., 3), ``d`` (...), ``points`` (..., P, 3);
    NaN where a point is behind the camera or the mirror (the model of
    :func:`mirror_factors.core.projection.reflected_projection`, identity calibration).
    """
    uv, valid, _ = reflected_projection(pose_matrices(R, t), planes(n, d), points, _NORMALIZED)
    return uv, valid


def _tangent_basis(n: FloatArray) -> FloatArray:
    """Orthonormal bases (..., 3, 2) of the planes orthogonal to unit vectors n (..., 3)."""
    helper = np.where(np.abs(n[..., :1]) < 0.9, [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    B1 = np.cross(n, helper)
    B1 /= np.linalg.norm(B1, axis=-1, keepdims=True)
    return np.stack([B1, np.cross(n, B1)], axis=-1)


def triplet_jacobians(R: FloatArray, t: FloatArray, n: FloatArray, d: FloatArray,
                      points: FloatArray, xy: FloatArray | None = None
                      ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Residuals and Jacobians of the normalised reflected projections of each triplet.

    Pose error ``[d_theta; d_t]`` (``R <- Exp(d_theta) R``, ``t <- t + d_t``); mirror j
    error ``[a (2); e]`` (``n <- normalise(n + B a)``, ``d <- d + e``). Shapes: ``R``
    (C, 3, 3), ``t`` (C, 3), ``n`` (C, J, 3), ``d`` (C, J), ``points`` (C, J, P, 3), ``xy``
    (C, J, P, 2). Returns residual (C, J, 2P) (prediction - measurement, or the prediction
    when ``xy`` is None), H_pose (C, J, 2P, 6), H_mirror (C, J, 2P, 3) and the bases B.

    The model and its Jacobians are :func:`reflected_projection`'s, on GTSAM's manifolds
    (Pose3 ``[w; v]`` on the right, the plane ``m = -n`` with tangent basis ``-B``), carried
    to these coordinates: ``d_theta = R w`` and ``d_t = R v``.
    """
    C, J, P, _ = points.shape
    B = _tangent_basis(n)  # (C, J, 3, 2)
    pred, _, H = reflected_projection(pose_matrices(R, t)[:, None], planes(n, d), points,
                                      _NORMALIZED, basis=-B)
    Rt = np.swapaxes(R, -1, -2)[:, None, None]  # (C, 1, 1, 3, 3)
    H_pose = np.concatenate([H["pose"][..., :3] @ Rt, H["pose"][..., 3:] @ Rt], axis=-1)
    r = pred if xy is None else pred - xy
    return (r.reshape(C, J, 2 * P), H_pose.reshape(C, J, 2 * P, 6),
            H["plane"].reshape(C, J, 2 * P, 3), B)


def _normal_equations(H_pose: FloatArray, H_m: FloatArray) -> FloatArray:
    """The (C, 6 + 3J, 6 + 3J) information matrices ``H^T H`` of the stacked Jacobians."""
    C, J = H_pose.shape[:2]
    H = np.zeros((C, J, H_pose.shape[2], 6 + 3 * J))
    H[..., :6] = H_pose
    for j in range(J):
        H[:, j, :, 6 + 3 * j: 9 + 3 * j] = H_m[:, j]
    H = H.reshape(C, -1, 6 + 3 * J)
    return H


def refine_triplets(sol: TripletSolutions, points: FloatArray, xy: FloatArray,
                    iterations: int = 6, tolerance: float = 1e-6) -> TripletSolutions:
    """Gauss-Newton on each triplet's own 15 unknowns (18 measurements), batched.

    The closed form of eq. (13)-(16) ignores noise; a few Gauss-Newton steps make each
    triplet's solution its own maximum-likelihood estimate, so that the covariance of
    eq. (17) describes it and the information-weighted fusion of many triplets is sound.
    A step that does not lower a triplet's cost is not taken; a triplet stops when a step
    lowers its cost by less than ``tolerance`` of it (most do after 3 or 4 steps): the
    step is then about ``sqrt(tolerance)`` of the cost's scale, 1e-3 sigma at 1e-6.
    """
    R, t, n, d = sol.R.copy(), sol.t.copy(), sol.n.copy(), sol.d.copy()
    J = n.shape[1]
    r, Hp, Hm, B = triplet_jacobians(R, t, n, d, points, xy)
    cost = (r**2).sum(axis=(1, 2))
    act = np.arange(len(R))  # the triplets still moving
    for _ in range(iterations):
        if not len(act):
            break
        C = len(act)
        H = _normal_equations(Hp[act], Hm[act])
        A = np.swapaxes(H, -1, -2) @ H
        A += 1e-9 * np.eye(A.shape[-1]) * np.trace(A, axis1=1, axis2=2)[:, None, None]
        g = np.einsum("cri,cr->ci", H, r[act].reshape(C, -1))
        step = -np.linalg.solve(A, g[..., None])[..., 0]
        R_new = so3_exp(step[:, :3]) @ R[act]
        t_new = t[act] + step[:, 3:6]
        mir = step[:, 6:].reshape(C, J, 3)
        n_new = n[act] + np.einsum("cjik,cjk->cji", B[act], mir[..., :2])
        n_new /= np.linalg.norm(n_new, axis=-1, keepdims=True)
        d_new = d[act] + mir[..., 2]
        r_new, Hp_new, Hm_new, B_new = triplet_jacobians(R_new, t_new, n_new, d_new,
                                                         points[act], xy[act])
        cost_new = (r_new**2).sum(axis=(1, 2))
        better = np.isfinite(cost_new) & (cost_new < cost[act])
        moving = better & (cost_new < (1.0 - tolerance) * cost[act])
        k = act[better]
        R[k], t[k], n[k], d[k] = R_new[better], t_new[better], n_new[better], d_new[better]
        r[k], Hp[k], Hm[k], B[k] = (r_new[better], Hp_new[better], Hm_new[better],
                                    B_new[better])
        cost[k] = cost_new[better]
        act = act[moving]
    return replace(sol, R=R, t=t, n=n, d=d, fit=cost, info=_pose_information(Hp, Hm))


def _pose_information(H_pose: FloatArray, H_m: FloatArray) -> FloatArray:
    """Information (C, 6, 6) of the pose with the mirrors marginalised (Schur complement)."""
    I_pp = np.einsum("cjri,cjrk->cik", H_pose, H_pose)
    I_pm = np.einsum("cjri,cjrk->cjik", H_pose, H_m)  # (C, J, 6, 3)
    I_mm = np.einsum("cjri,cjrk->cjik", H_m, H_m) + 1e-15 * np.eye(3)
    schur = I_pp - np.einsum("cjik,cjkl,cjml->cim", I_pm, np.linalg.inv(I_mm), I_pm)
    return 0.5 * (schur + np.swapaxes(schur, -1, -2))
