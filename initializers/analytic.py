"""The analytical initializer: reflected P3P per image, triplets, spectral clustering.

Algorithm 1 of Hesch et al., made to scale:

1. every image with >= 3 known points gives up to 4 candidates ``{A, b}`` (eq. 9-12);
2. *bootstrap*: a bounded random set of triplets, each solved for all of its up to 64 P3P
   combinations (eq. 13-16), keeping the combination of least reprojection error; the
   solutions are clustered (eq. 17) and the largest cluster averaged;
3. every image's P3P ambiguity is settled against that estimate, which also gives its
   mirror normal;
4. *refinement*: with the normals known, triplets are chosen whose normals span the most
   volume (the paper's failure mode is ill-conditioned triplets), each image in a bounded
   number of them; they are solved, clustered again, and the largest cluster fused by
   Appendix 1 and by information (eq. 17's covariances) weighting;
5. the final estimate settles each image's ambiguity once more and gives its mirror.

Cost: O(N) for steps 1, 3, 5, and a bounded O(K^2) (K <= ``max_triplets``) for clustering,
independent of N once N is large.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from itertools import combinations

import gtsam
import numpy as np
from numpy.typing import NDArray

from initializers.clustering import mahalanobis_distances, spectral_clusters
from initializers.reflected_pnp import MIN_RANSAC_POINTS, reflected_candidates
from initializers.rotations import average_rotations, so3_exp, so3_log
from initializers.triplets import (
    TripletSolutions,
    pair_axes,
    refine_triplets,
    reflect_project,
    solve_triplets,
)
from mirror_factors.core.geometry import plane_from_normal_distance
from mirror_factors.core.observations import ObservationSet
from mirror_factors.core.schur import blocks
from mirror_factors.errors import DegenerateGeometryError

FloatArray = NDArray[np.float64]
_MIN_CONDITIONING = 1e-3
MAX_ALTERNATIVES = 3  # hypotheses beside the largest cluster's, for the pipeline to try
MAX_SINGLE_HYPOTHESES = 10  # sine below which a triplet's normals are taken as coplanar
_WARN_SPREAD_DEG = 3.0


@dataclass(frozen=True)
class InitializerDiagnostics:
    """What the analytical solution used and found."""

    usable_images: int  # images with a mirror solution (P3P / RANSAC passed)
    triplets_tried: int  # triplets of images solved in closed form
    cluster_size: int  # triplet solutions in the chosen cluster (0: the bootstrap's only)
    mirror_spread_deg: float  # rms angle of the mirror normals out of their common plane
    per_image_residual_px: list[float | None]  # rms reprojection per input image (None: unused)
    rejected: dict[str, str]  # image name -> why the initializer could not use it


@dataclass
class AnalyticSolution:
    """cam_from_base, one mirror per input image (None where rejected), diagnostics.

    ``covariance`` (6, 6) is of :func:`~mirror_factors.core.geometry.pose_error`'s
    ``[d_theta; d_t]`` (camera frame, rotation in radians first), like the result file's,
    but only the spread of the fused triplet solutions: far too small to test an error
    against (refine, e.g. with :func:`~mirror_factors.calibration.pipeline.calibrate` or
    a graph of your own, for a covariance); ``alternatives``: the poses of other clusters
    of triplet solutions (other minima)."""

    cam_from_base: gtsam.Pose3
    mirrors: list[gtsam.OrientedPlane3 | None]
    covariance: FloatArray
    diagnostics: InitializerDiagnostics
    warnings: list[str] = field(default_factory=list)
    alternatives: list[gtsam.Pose3] = field(default_factory=list)  # other clusters' poses


@dataclass
class _Images:
    """Usable images in padded arrays. U images, up to 4 candidates, up to P points each."""

    index: NDArray[np.intp]  # (U,) position in the input
    A: FloatArray  # (U, 4, 3, 3)
    b: FloatArray  # (U, 4, 3)
    n_cand: NDArray[np.intp]  # (U,)
    points: FloatArray  # (U, P, 3) known base points, padded
    xy: FloatArray  # (U, P, 2) normalised measurements, padded
    mask: NDArray[np.bool_]  # (U, P)
    probe: NDArray[np.intp]  # (U, 3) indices of 3 well-spread points into the padded axis

    def probe_points(self, rows: NDArray[np.intp]) -> tuple[FloatArray, FloatArray]:
        sel = self.probe[rows]
        return (np.take_along_axis(self.points[rows], sel[..., None], axis=-2),
                np.take_along_axis(self.xy[rows], sel[..., None], axis=-2))


def _non_collinear(points: FloatArray, probe: NDArray[np.intp], tol: float = 1e-9) -> bool:
    """Whether the probe triangle of ``points`` (k, 3) has an area above ``tol`` * scale^2."""
    a, b, c = points[probe]
    area = np.linalg.norm(np.cross(b - a, c - a))
    scale = max(np.linalg.norm(b - a), np.linalg.norm(c - a), 1e-300)
    return bool(area > tol * scale**2)


def _probe(points: FloatArray) -> NDArray[np.intp]:
    """Three well-spread points: first, farthest from it, farthest from their line."""
    if len(points) == 3:
        return np.arange(3)
    i0 = 0
    i1 = int(np.argmax(np.linalg.norm(points - points[i0], axis=1)))
    u = points[i1] - points[i0]
    i2 = int(np.argmax(np.linalg.norm(np.cross(points - points[i0], u), axis=1)))
    return np.array([i0, i1, i2])


def _prepare(obs: ObservationSet, ransac_threshold: float | None = None
             ) -> tuple[_Images, list[str]]:
    known = {k: v for k, v in obs.points_in_base.items() if v is not None}
    known_pts = np.array(list(known.values())).reshape(-1, 3)
    if len(known) < 3 or not _non_collinear(known_pts, _probe(known_pts)):
        raise DegenerateGeometryError(
            "need at least 3 non-collinear points known in the base frame, have "
            f"{len(known)}" + ("" if len(known) < 3 else " (collinear)"))
    reasons: list[str] = [""] * len(obs.images)
    spread: dict[tuple[str, ...], bool] = {}
    # filled in place, one row per usable image (lists of small arrays cost ~1 kB an image)
    N = len(obs.images)
    P = max([sum(pid in known for pid in img.point_ids) for img in obs.images] + [3])
    rows = np.zeros(N, dtype=np.intp)
    A = np.tile(np.eye(3), (N, 4, 1, 1))
    b = np.zeros((N, 4, 3))
    nc = np.zeros(N, dtype=np.intp)
    points = np.zeros((N, P, 3))
    xy_all = np.zeros((N, P, 2))
    mask = np.zeros((N, P), dtype=bool)
    probe = np.zeros((N, 3), dtype=np.intp)
    U = 0
    all_px = [img.pixels for img in obs.images]
    offsets = np.cumsum([0] + [len(p) for p in all_px])
    normalized = obs.camera.normalized_from_pixels(np.concatenate(all_px)) if offsets[-1] else None
    for j, img in enumerate(obs.images):
        sel = [i for i, pid in enumerate(img.point_ids) if pid in known]
        if len(sel) < 3:
            reasons[j] = f"sees {len(sel)} known point(s), needs 3"
            continue
        p = np.array([known[img.point_ids[i]] for i in sel])
        ids = tuple(img.point_ids[i] for i in sel)
        if ids not in spread:  # images mostly see the same points: check each set once
            spread[ids] = _non_collinear(p, _probe(p))
        if not spread[ids]:
            reasons[j] = "its known points are collinear"
            continue
        xy = normalized[offsets[j] + np.array(sel)]
        if not np.all(np.isfinite(xy)):
            reasons[j] = "undistortion failed for some of its pixels"
            continue
        cand = reflected_candidates(p, xy, threshold=ransac_threshold)
        if len(cand) == 0:
            reasons[j] = ("no pose on which half of its points agree (RANSAC)"
                          if len(sel) >= MIN_RANSAC_POINTS else "no P3P/PnP solution")
            continue
        if cand.inliers is not None:
            p, xy = p[cand.inliers], xy[cand.inliers]
        k = min(len(cand), 4)
        rows[U], nc[U] = j, k
        A[U, :k], b[U, :k] = cand.A[:k], cand.b[:k]
        points[U, : len(p)], xy_all[U, : len(p)], mask[U, : len(p)] = p, xy, True
        probe[U] = _probe(p)
        U += 1
    if U < 3:
        by_reason: dict[str, list[str]] = {}
        for j, r in enumerate(reasons):
            if r:
                by_reason.setdefault(r, []).append(obs.images[j].name)
        parts = [f"{len(names)} image(s) {r} ({', '.join(names[:3])}"
                 + (f" and {len(names) - 3} more)" if len(names) > 3 else ")")
                 for r, names in by_reason.items()]
        raise DegenerateGeometryError(f"need at least 3 usable images, have {U}"
                                      + (f": {'; '.join(parts)}" if parts else ""))
    P = int(mask[:U].sum(axis=1).max())
    return _Images(rows[:U], A[:U], b[:U], nc[:U], points[:U, :P], xy_all[:U, :P],
                   mask[:U, :P], probe[:U]), reasons


def _random_triplets(U: int, K: int, rng: np.random.Generator) -> NDArray[np.intp]:
    """Up to K distinct sorted triplets of range(U), all of them when there are few."""
    if math.comb(U, 3) <= K:
        return np.array(list(combinations(range(U), 3)), dtype=np.intp)
    a, b, c = rng.integers(0, U, size=(2 * K + 16, 3)).T
    lo, hi = np.minimum(np.minimum(a, b), c), np.maximum(np.maximum(a, b), c)
    mid = a + b + c - lo - hi  # each row sorted elementwise: np.sort(axis=1) is slower
    # distinct rows by a 1-D code, sorted (np.unique on rows sorts records: slow; on the
    # codes it is still 10x slower than np.sort here)
    code = np.sort(((lo * U + mid) * U + hi)[(lo != mid) & (mid != hi)])
    code = code[np.concatenate(([True], code[1:] != code[:-1]))]
    T = np.stack([code // (U * U), code // U % U, code % U], axis=1).astype(np.intp)
    return T[rng.permutation(len(T))[:K]]


def _reprojection_cost(R: FloatArray, t: FloatArray, n: FloatArray, d: FloatArray,
                       points: FloatArray, xy: FloatArray, mask: NDArray[np.bool_]
                       ) -> FloatArray:
    """Sum of squared normalised residuals over (..., P) points; inf where not physical."""
    pred, valid = reflect_project(R, t, n, d, points)
    bad = ~valid & mask
    r2 = np.where(mask & valid, ((pred - xy) ** 2).sum(-1), 0.0)
    return np.where(bad.any(-1), np.inf, r2.sum(-1))


@dataclass(frozen=True)
class _Solved:
    """The best P3P combination of each of K triplets: its solution, the candidate index
    of each image (K, 3) and the reprojection cost (K,), inf where none is physical."""

    solutions: TripletSolutions
    candidates: NDArray[np.intp]
    cost: FloatArray


_BLOCK_TRIPLETS = 128  # triplets solved together (x64 combinations: small temporaries)


def _solve_combinations(images: _Images, triplets: NDArray[np.intp],
                        combos: NDArray[np.intp] | None) -> _Solved:
    """Solve triplets (K, 3); with ``combos`` None try all 64 P3P combinations and keep the
    one of least reprojection error, otherwise use candidate ``combos`` (K, 3)."""
    if combos is None and len(triplets) > _BLOCK_TRIPLETS:
        parts = [_solve_combinations(images, triplets[k], None)
                 for k in blocks(len(triplets), _BLOCK_TRIPLETS)]
        fields = ("R", "t", "n", "d", "conditioning")
        return _Solved(TripletSolutions(*(np.concatenate([getattr(p.solutions, f)
                                                          for p in parts]) for f in fields)),
                       np.concatenate([p.candidates for p in parts]),
                       np.concatenate([p.cost for p in parts]))
    K = len(triplets)
    if combos is None:
        grid = np.array(np.meshgrid(range(4), range(4), range(4), indexing="ij"))
        grid = grid.reshape(3, -1).T  # (64, 3)
        tri = np.repeat(triplets[:, None, :], 64, axis=1)  # (K, 64, 3)
        cand = np.broadcast_to(grid, (K, 64, 3))
    else:
        tri, cand = triplets[:, None, :], combos[:, None, :]
    shape = tri.shape[:2]
    # only the combinations of existing candidates (images mostly have 2 P3P solutions: 8
    # of the 64); combination (0, 0, 0) always exists, so every triplet keeps one
    solved = np.flatnonzero((cand < images.n_cand[tri]).all(-1).reshape(-1))
    tri_f, cand_f = tri.reshape(-1, 3)[solved], cand.reshape(-1, 3)[solved]
    axes = None
    if combos is None:  # each image pair's 16 candidate pairs solved once, not 4 times
        pairs = pair_axes(images.A[triplets])  # (K, 4, 4, 3) per pair of images
        axes = {(j, k): m[np.arange(K)[:, None], grid[None, :, j], grid[None, :, k]]
                .reshape(-1, 3)[solved] for (j, k), m in pairs.items()}
    sol = solve_triplets(images.A[tri_f, cand_f], images.b[tri_f, cand_f], axes)
    pts, xy = images.probe_points(tri_f)
    cost = _reprojection_cost(sol.R[:, None], sol.t[:, None], sol.n, sol.d,
                              pts, xy, np.ones(pts.shape[:-1], dtype=bool)).sum(-1)
    full = np.full(shape[0] * shape[1], np.inf)
    full[solved] = np.where((sol.conditioning > _MIN_CONDITIONING) & np.isfinite(cost),
                            cost, np.inf)
    full = full.reshape(shape)
    best = np.argmin(full, axis=1)
    where = np.full(shape[0] * shape[1], -1, dtype=np.intp)
    where[solved] = np.arange(len(solved))
    return _Solved(sol.take(where[np.arange(K) * shape[1] + best]), cand[np.arange(K), best],
                   full[np.arange(K), best])


def _fuse(R: FloatArray, t: FloatArray, cov: FloatArray) -> tuple[FloatArray, FloatArray,
                                                                   FloatArray]:
    """Appendix-1 rotation average, then one information-weighted step in the tangent."""
    rot_sigma = np.sqrt(np.maximum(np.trace(cov[:, :3, :3], axis1=1, axis2=2), 1e-30))
    R0 = average_rotations(R, weights=1.0 / rot_sigma)
    t0 = t.mean(axis=0)
    info = np.linalg.pinv(cov, hermitian=True)
    delta = np.concatenate([so3_log(R @ R0.T), t - t0], axis=-1)
    total = info.sum(axis=0)
    cov_fused = np.linalg.pinv(total, hermitian=True)
    step = cov_fused @ np.einsum("kij,kj->i", info, delta)
    return so3_exp(step[:3]) @ R0, t0 + step[3:], cov_fused


@dataclass(frozen=True)
class _Resolved:
    """Per usable image: the chosen P3P ``candidate``, its mirror ``n`` (3,), ``d``, and
    the RMS normalised reprojection error ``rms``."""

    candidate: NDArray[np.intp]
    n: FloatArray
    d: FloatArray
    rms: FloatArray


_CHUNK_IMAGES = 8192  # images resolved together (bounds the temporaries of large sets)


def _resolve_images(images: _Images, R: FloatArray, t: FloatArray) -> _Resolved:
    """Each image's candidate that best fits cam_from_base (R, t), with its mirror.

    From eq. (11)-(12): ``A R^T = I - 2 n n^T`` gives n (eigenvector of eigenvalue -1 of its
    symmetric part) and ``n . (b + t) = 2 d``.
    """
    parts = []
    for u in blocks(len(images.index), _CHUNK_IMAGES):
        Mh = images.A[u] @ R.T  # (U, 4, 3, 3)
        _, vecs = np.linalg.eigh(0.5 * (Mh + np.swapaxes(Mh, -1, -2)))
        n = vecs[..., :, 0]
        d = 0.5 * np.einsum("uki,uki->uk", n, images.b[u] + t)
        sign = np.where(d < 0, -1.0, 1.0)
        n, d = n * sign[..., None], d * sign
        cost = _reprojection_cost(R, t, n, d, images.points[u, None], images.xy[u, None],
                                  images.mask[u, None])
        cost = np.where(np.arange(4) < images.n_cand[u, None], cost, np.inf)
        best = np.argmin(cost, axis=1)
        rows = np.arange(len(best))
        npts = images.mask[u].sum(axis=1)
        parts.append(_Resolved(best, n[rows, best], d[rows, best],
                               np.sqrt(cost[rows, best] / np.maximum(npts, 1))))
    return _Resolved(*(np.concatenate([getattr(r, f) for r in parts])
                       for f in ("candidate", "n", "d", "rms")))


def _well_conditioned(normals: FloatArray, K: int, rng: np.random.Generator,
                      pool: int = 20000) -> NDArray[np.intp]:
    """Up to K triplets whose normals span the most volume, each image in few of them."""
    U = len(normals)
    T = _random_triplets(U, pool, rng)
    n0, n1, n2 = (normals[T[:, k]] for k in range(3))
    score = np.abs(np.einsum("ki,ki->k", n0, np.cross(n1, n2)))  # |det|, 4x faster
    order = np.argsort(-score)
    order = order[score[order] > 0]
    cap = max(3, int(math.ceil(3 * K / U)) + 1)
    used = [0] * U
    full = np.zeros(U, dtype=bool)  # images in ``cap`` chosen triplets already
    chosen: list[int] = []
    # greedy, best first; a block at a time, the triplets of a full image dropped in bulk
    # first (the greedy would refuse them: most of the pool once many images are full)
    for rows in blocks(len(order), 1024):
        block = order[rows]
        block = block[~full[T[block]].any(axis=1)]
        for idx, (a, b, c) in zip(block.tolist(), T[block].tolist(), strict=True):
            if used[a] < cap and used[b] < cap and used[c] < cap:
                chosen.append(idx)
                used[a] += 1
                used[b] += 1
                used[c] += 1
                if cap in (used[a], used[b], used[c]):
                    full[[a, b, c]] = [used[a] == cap, used[b] == cap, used[c] == cap]
                if len(chosen) == K:
                    return T[np.array(chosen, dtype=np.intp)]
    return T[np.array(chosen, dtype=np.intp)]


@dataclass(frozen=True)
class _Fused:
    """The fused estimate of the largest cluster: ``R``, ``t``, covariance (6, 6) of
    ``[d_theta; d_t]``, triplets that gave a solution and the cluster's size."""

    R: FloatArray
    t: FloatArray
    covariance: FloatArray
    solved: int
    cluster: int
    alternatives: list[tuple[FloatArray, FloatArray]] = field(default_factory=list)


def _cluster_and_fuse(solved: _Solved, images: _Images, triplets: NDArray[np.intp],
                      sigma_n: float, rng: np.random.Generator) -> _Fused:
    ok = np.isfinite(solved.cost)
    if not ok.any():
        raise DegenerateGeometryError(
            "no triplet of images gives a solution: the mirror normals do not span two "
            "rotation axes (rotate the mirror about two different axes), or the intrinsics "
            "do not fit the images")
    pts, xy = images.probe_points(triplets[ok])
    sol = refine_triplets(solved.solutions.take(ok), pts, xy)
    cov = np.linalg.pinv(sol.info / sigma_n**2, hermitian=True)
    groups = spectral_clusters(mahalanobis_distances(sol.R, sol.t, cov), rng)
    fused = [_fuse(sol.R[g], sol.t[g], cov[g]) for g in groups[:1 + MAX_ALTERNATIVES]]
    R_f, t_f, cov_f = fused[0]
    alternatives = [(R, t) for R, t, _ in fused[1:]]
    if len(sol.R) <= MAX_SINGLE_HYPOTHESES:  # few triplets: each solution is a hypothesis too
        alternatives += list(zip(sol.R, sol.t, strict=True))
    return _Fused(R_f, t_f, cov_f, int(ok.sum()), len(groups[0]), alternatives)


def _normalised(obs: ObservationSet) -> tuple[ObservationSet, FloatArray, float]:
    """The observations with the known points centred and scaled to unit RMS radius, the
    centroid ``c`` (3,) and the scale ``s``: ``p_B = s p' + c``."""
    known = np.array([p for p in obs.points_in_base.values() if p is not None]).reshape(-1, 3)
    c = known.mean(axis=0) if len(known) else np.zeros(3)
    s = float(np.sqrt(np.mean(np.sum((known - c) ** 2, axis=1)))) if len(known) else 1.0
    if not (np.isfinite(s) and s > 0):
        s = 1.0
    points = {k: None if p is None else (p - c) / s for k, p in obs.points_in_base.items()}
    return replace(obs, points_in_base=points), c, s


def analytic_solution(obs: ObservationSet, seed: int = 0, max_triplets: int = 300,
                      bootstrap_triplets: int = 120) -> AnalyticSolution:
    """Camera-to-base transform and every mirror, from no initial guess.

    The known points are first centred and scaled to unit RMS radius, so that the solution
    does not depend on the unit or the origin of the base frame: with ``p_B = s p' + c``,
    ``p_C / s = R p' + (R c + t) / s`` and every mirror distance scales by ``s``.

    Raises :class:`DegenerateGeometryError` when fewer than 3 non-collinear known points,
    fewer than 3 usable images, or mirror normals that do not span two rotation axes; puts
    a warning in the result where the geometry is only ill-conditioned.
    """
    unit_obs, centre, scale = _normalised(obs)
    sol = _solve(unit_obs, seed, max_triplets, bootstrap_triplets, scale)
    R = sol.cam_from_base.rotation().matrix()
    t = scale * sol.cam_from_base.translation() - R @ centre
    J = np.diag([1.0, 1.0, 1.0, scale, scale, scale])
    alternatives = [gtsam.Pose3(a.rotation(), scale * a.translation()
                                - a.rotation().matrix() @ centre) for a in sol.alternatives]
    return AnalyticSolution(gtsam.Pose3(gtsam.Rot3(R), t), sol.mirrors,
                            J @ sol.covariance @ J, sol.diagnostics, sol.warnings, alternatives)


def _solve(obs: ObservationSet, seed: int, max_triplets: int, bootstrap_triplets: int,
           scale: float = 1.0) -> AnalyticSolution:
    """:func:`analytic_solution` in the normalised base frame, but for the mirrors: their
    distances are multiplied by ``scale`` (back to the user's units)."""
    rng = np.random.default_rng(seed)
    warnings: list[str] = []
    fx, fy = obs.camera.focal_lengths
    # RANSAC threshold for images of many points: 4 sigma, at least 2 px (normalised units)
    ransac = max(4.0 * (obs.pixel_sigma or 0.5), 2.0) / (0.5 * (fx + fy))
    images, reasons = _prepare(obs, ransac)
    U = len(images.index)
    focal = 0.5 * (fx + fy)
    sigma_n = (obs.pixel_sigma or 1.0) / focal  # "auto": any scale (the fusion is scale-free)

    boot = _random_triplets(U, bootstrap_triplets, rng)
    sol = _solve_combinations(images, boot, None)
    first = _cluster_and_fuse(sol, images, boot, sigma_n, rng)
    res = _resolve_images(images, first.R, first.t)

    tried, cluster = first.solved, 0
    R, t, cov = first.R, first.t, np.full((6, 6), np.nan)
    alternatives = first.alternatives
    trip = _well_conditioned(res.n, max_triplets, rng)  # _prepare guarantees U >= 3
    if len(trip):
        second = _cluster_and_fuse(_solve_combinations(images, trip, res.candidate[trip]),
                                   images, trip, sigma_n, rng)
        R, t, cov, cluster = second.R, second.t, second.covariance, second.cluster
        alternatives = second.alternatives + first.alternatives
        tried += second.solved
    res = _resolve_images(images, R, t)

    normals = res.n
    spread = np.linalg.svd(normals, compute_uv=False)[-1] / math.sqrt(U)
    spread_deg = float(np.degrees(np.arcsin(min(1.0, spread))))
    if spread_deg < _WARN_SPREAD_DEG:
        warnings.append(f"near-degenerate mirror motion: the mirror normals leave their "
                        f"common plane by only {spread_deg:.2f} deg (rms); rotate the mirror "
                        "about two axes")
    if U < 10:
        extra = ("; so few leave the problem far from linear and the reported covariance "
                 "optimistic (normalised error squared 8.4 instead of 6 at 3 images)"
                 if U < 4 else "")
        warnings.append(f"few images: {U} usable{extra}")
    mirrors: list[gtsam.OrientedPlane3 | None] = [None] * len(obs.images)
    residual_px: list[float | None] = [None] * len(obs.images)
    for u, j in enumerate(images.index):
        mirrors[j] = plane_from_normal_distance(res.n[u], scale * float(res.d[u]))
        residual_px[j] = float(res.rms[u] * focal)
    pose = gtsam.Pose3(gtsam.Rot3(R), t)
    diagnostics = InitializerDiagnostics(
        usable_images=U,
        triplets_tried=int(tried),
        cluster_size=int(cluster),
        mirror_spread_deg=spread_deg,
        per_image_residual_px=residual_px,
        rejected={obs.images[j].name: r for j, r in enumerate(reasons) if r},
    )
    return AnalyticSolution(pose, mirrors, cov, diagnostics, warnings,
                            [gtsam.Pose3(gtsam.Rot3(Ra), ta) for Ra, ta in alternatives])
