"""Spectral clustering of triplet solutions with the Mahalanobis affinity of eq. (17).

Ng, Jordan and Weiss (the paper's [16]) on a Gaussian affinity of the Mahalanobis distances,
with the locally scaled width of Zelnik-Manor and Perona so that no global scale is tuned.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from initializers.rotations import (
    quaternion_log,
    quaternions_from_matrices,
    relative_quaternions,
)
from mirror_factors.core.schur import blocks

FloatArray = NDArray[np.float64]
_PAIR_BLOCK = 4096  # pairs of solutions compared at a time


def mahalanobis_distances(R: FloatArray, t: FloatArray, cov: FloatArray) -> FloatArray:
    """Eq. (17): ``L_kk' = [dtheta; dp]^T (Sigma_k + Sigma_k')^-1 [dtheta; dp]``, (K, K).

    ``R`` (K, 3, 3), ``t`` (K, 3), ``cov`` (K, 6, 6) in the ``[d_theta; d_t]`` convention.
    Where the sum of two covariances is not positive definite their distance is NaN.
    """
    K = len(R)
    i_all, j_all = np.triu_indices(K, k=1)
    q = quaternions_from_matrices(R)  # K conversions instead of K^2 / 2 matrix products
    # the lower triangles, one row per entry (21, K): gathered along the contiguous axis
    lower = np.tril_indices(6)
    packed = np.ascontiguousarray(cov[:, lower[0], lower[1]].T)
    diagonal = np.flatnonzero(lower[0] == lower[1])
    L = np.zeros((K, K))
    # in blocks of pairs: the temporaries stay small (fresh pages cost more than the math)
    for rows in blocks(len(i_all), _PAIR_BLOCK):
        i, j = i_all[rows], j_all[rows]
        dtheta = quaternion_log(relative_quaternions(q[i], q[j]))
        delta = np.concatenate([dtheta, t[i] - t[j]], axis=-1).T  # (6, pairs)
        S = np.take(packed, i, axis=1) + np.take(packed, j, axis=1)
        S[diagonal] += 1e-15
        L.flat[i * K + j] = L.flat[j * K + i] = _whitened_squared_norms(S, delta)
    return L


def _whitened_squared_norms(S: FloatArray, delta: FloatArray) -> FloatArray:
    """``delta^T S^-1 delta`` for delta (n, N) and S (n (n + 1) / 2, N): the lower triangles
    of N symmetric matrices, row by row (``np.tril_indices`` order).

    ``|L^-1 delta|^2`` with the Cholesky factor ``S = L L^T`` unrolled over the entries,
    each a contiguous vector over the N matrices: 3x faster than numpy's batched solve,
    which pays ~0.35 us per 6 x 6 system. NaN where S is not positive definite.
    """
    n = len(delta)
    chol = np.empty_like(S)  # L, packed like S
    y = np.empty_like(delta)
    with np.errstate(invalid="ignore", divide="ignore"):
        for a in range(n):
            row_a = chol[a * (a + 1) // 2:][:a]  # L[a, :a]
            inv = 1.0 / np.sqrt(S[a * (a + 3) // 2] - (row_a**2).sum(axis=0))
            chol[a * (a + 3) // 2] = 1.0 / inv
            for b in range(a + 1, n):
                k = b * (b + 1) // 2  # L[b, :a] starts at k, L[b, a] is at k + a
                chol[k + a] = (S[k + a] - (chol[k:k + a] * row_a).sum(axis=0)) * inv
            y[a] = (delta[a] - (row_a * y[:a]).sum(axis=0)) * inv
    return (y**2).sum(axis=0)


def spectral_clusters(L: FloatArray, rng: np.random.Generator, max_clusters: int = 8,
                      neighbours: int = 7) -> list[NDArray[np.intp]]:
    """The spectral clusters of K solutions with distances ``L`` (K, K), largest first."""
    K = len(L)
    if K <= 2:
        return [np.arange(K)]
    L = np.where(np.isfinite(L), np.maximum(L, 0.0), np.inf)
    # local width: the distance to the kth neighbour, or to the farthest one at a finite
    # distance where fewer are (an infinite width would give NaN affinities)
    finite = np.isfinite(L).sum(axis=1)  # >= 1: the solution itself
    kth = np.minimum(min(neighbours, K - 1), finite - 1)
    scale = np.sqrt(np.maximum(np.sort(L, axis=1)[np.arange(K), kth], 1e-12))
    W = np.exp(-L / np.outer(scale, scale))
    np.fill_diagonal(W, 0.0)
    deg = W.sum(axis=1)
    if np.any(deg <= 0):  # isolated solutions (no affinity to any other): singletons
        keep = np.flatnonzero(deg > 0)
        alone = [np.array([i]) for i in np.flatnonzero(deg <= 0)]
        if len(keep) < 2:
            return [keep, *alone] if len(keep) else alone
        groups = spectral_clusters(L[np.ix_(keep, keep)], rng, max_clusters, neighbours)
        return [keep[g] for g in groups] + alone
    inv_sqrt = 1.0 / np.sqrt(deg)
    A = W * inv_sqrt[:, None] * inv_sqrt[None, :]
    vals = np.linalg.eigvalsh(A)[::-1]  # the eigenvectors only when needed: 2x the time
    kmax = min(max_clusters, K - 1)
    gaps = vals[:kmax] - vals[1:kmax + 1]
    k = int(np.argmax(gaps)) + 1  # number of clusters by the largest eigengap
    if k == 1:
        return [np.arange(K)]
    Y = np.linalg.eigh(A)[1][:, ::-1][:, :k]
    Y = Y / np.maximum(np.linalg.norm(Y, axis=1, keepdims=True), 1e-300)
    # k-means++ on the embedding (OpenCV's; its generator seeded from ``rng``); an empty
    # cluster only means fewer groups than the eigengap said: the largest is the answer
    cv2.setRNGSeed(int(rng.integers(2**31 - 1)))
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-9)
    _, labels, _ = cv2.kmeans(Y.astype(np.float32), k, None, criteria, 3,
                              cv2.KMEANS_PP_CENTERS)
    labels = labels.ravel()
    counts = np.bincount(labels, minlength=k)
    return [np.flatnonzero(labels == c) for c in np.argsort(-counts, kind="stable")
            if counts[c]]
