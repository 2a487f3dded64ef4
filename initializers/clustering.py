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
    """
    K = len(R)
    i_all, j_all = np.triu_indices(K, k=1)
    q = quaternions_from_matrices(R)  # K conversions instead of K^2 / 2 matrix products
    L = np.zeros((K, K))
    # in blocks of pairs: the temporaries stay small (fresh pages cost more than the math)
    for rows in blocks(len(i_all), _PAIR_BLOCK):
        i, j = i_all[rows], j_all[rows]
        dtheta = quaternion_log(relative_quaternions(q[i], q[j]))
        delta = np.concatenate([dtheta, t[i] - t[j]], axis=-1)
        S = cov[i] + cov[j] + 1e-15 * np.eye(6)
        vals = np.einsum("ki,ki->k", delta, np.linalg.solve(S, delta[..., None])[..., 0])
        L[i, j] = vals
        L[j, i] = vals
    return L


def spectral_clusters(L: FloatArray, rng: np.random.Generator, max_clusters: int = 8,
                      neighbours: int = 7) -> list[NDArray[np.intp]]:
    """The spectral clusters of K solutions with distances ``L`` (K, K), largest first."""
    K = len(L)
    if K <= 2:
        return [np.arange(K)]
    L = np.where(np.isfinite(L), np.maximum(L, 0.0), np.inf)
    kth = min(neighbours, K - 1)
    scale = np.sqrt(np.maximum(np.sort(L, axis=1)[:, kth], 1e-12))
    W = np.exp(-L / np.outer(scale, scale))
    np.fill_diagonal(W, 0.0)
    deg = W.sum(axis=1)
    if np.any(deg <= 0):  # isolated solutions: connect weakly so that they form singletons
        W = W + 1e-12
        np.fill_diagonal(W, 0.0)
        deg = W.sum(axis=1)
    inv_sqrt = 1.0 / np.sqrt(deg)
    A = W * inv_sqrt[:, None] * inv_sqrt[None, :]
    vals, vecs = np.linalg.eigh(A)
    vals, vecs = vals[::-1], vecs[:, ::-1]
    kmax = min(max_clusters, K - 1)
    gaps = vals[:kmax] - vals[1:kmax + 1]
    k = int(np.argmax(gaps)) + 1  # number of clusters by the largest eigengap
    if k == 1:
        return [np.arange(K)]
    Y = vecs[:, :k]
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
