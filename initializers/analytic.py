"""The analytical initializer: reflected P3P per image, triplets, spectral clustering.

Algorithm 1 of Hesch et al., made to scale:

1. every image with >= 3 known points gives up to 4 candidates ``{A, b}`` (eq. 9-12),
   images of 6 or more points by RANSAC gated at 4 pixel sigmas: the stated sigma (at
   least 2 px), or for "auto" the median over the images of their best poses' residual
   scales (least median of squares); a symmetric target's images get the candidates of
   every labelling (``initializers.labels``), settled by consensus before step 2
   (:func:`_settle_labels`);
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
from initializers.labels import Motions, symmetry_motions
from initializers.reflected_pnp import (
    MIN_RANSAC_POINTS,
    least_median_scale,
    reflected_candidates,
)
from initializers.rotations import average_rotations, so3_exp, so3_log
from initializers.triplets import (
    TripletSolutions,
    _rotation_axis,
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
    # image name -> k: its labels turned by the observation set's symmetries[k - 1]
    labels: dict[str, int] = field(default_factory=dict)
    ransac_gate_px: float | None = None  # the per-image pose gate (estimated for "auto")
    residual_scale_px: float | None = None  # the images' residual scale behind that gate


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
    # image name -> k: its labels turned by obs.symmetries[k - 1] (initializers.labels);
    # the pose and mirrors hold for the observations relabelled so
    labels: dict[str, int] = field(default_factory=dict)


@dataclass
class _Images:
    """Usable images in padded arrays. U images, up to W candidates (4, or the P3P solutions
    times the labellings of a symmetric target), up to P points each.

    A candidate of labelling ``l`` pairs the image's pixels with the points ``R_l p + t_l``
    (``motions``; 0 is the identity, the labels as given): its cost is evaluated on the
    stored points ``p`` with cam_from_base ``(R R_l, R t_l + t)``."""

    index: NDArray[np.intp]  # (U,) position in the input
    A: FloatArray  # (U, W, 3, 3)
    b: FloatArray  # (U, W, 3)
    n_cand: NDArray[np.intp]  # (U,)
    points: FloatArray  # (U, P, 3) known base points, padded
    xy: FloatArray  # (U, P, 2) normalised measurements, padded
    mask: NDArray[np.bool_]  # (U, P)
    probe: NDArray[np.intp]  # (U, 3) indices of 3 well-spread points into the padded axis
    label: NDArray[np.intp]  # (U, W) the labelling of each candidate
    motions: Motions  # (G,) the identity and the target's symmetries

    def probe_points(self, rows: NDArray[np.intp], cand: NDArray[np.intp] | None = None
                     ) -> tuple[FloatArray, FloatArray]:
        """The probe points (..., 3, 3) and their pixels of images ``rows``; with the
        candidates ``cand`` (same shape), the points as those candidates label them."""
        sel = self.probe[rows]
        pts = np.take_along_axis(self.points[rows], sel[..., None], axis=-2)
        if cand is not None and len(self.motions) > 1:
            lab = self.label[rows, cand]
            pts = pts @ np.swapaxes(self.motions.R[lab], -1, -2) + self.motions.t[lab][..., None, :]
        return pts, np.take_along_axis(self.xy[rows], sel[..., None], axis=-2)

    def candidate_poses(self, R: FloatArray, t: FloatArray, rows: NDArray[np.intp] | slice
                        ) -> tuple[FloatArray, FloatArray]:
        """cam_from_base (R, t) as each candidate of images ``rows`` sees the stored points:
        (R, t) itself without symmetries, else (u, W, 3, 3) and (u, W, 3)."""
        if len(self.motions) == 1:
            return R, t
        lab = self.label[rows]
        return R @ self.motions.R[lab], self.motions.t[lab] @ R.T + t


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


GATE_SIGMAS = 4.0  # the per-image RANSAC gate, in pixel sigmas
SIGMA_UNDERSTATED = 1.5  # a stated sigma this far below the data's is replaced (here and by
# the calibration's robust stage)
MIN_GATE_PX = 2.0  # ... at least this with a stated sigma
FLOOR_GATE_PX = 0.01  # the least estimated gate (noise-free data), far below any detector's


@dataclass(frozen=True)
class _Gate:
    """The per-image RANSAC gate (normalised units) and how it was set: ``scale`` the
    pooled residual scale (normalised, per axis) where it was estimated, else None."""

    threshold: float
    scale: float | None = None
    focal: float = 1.0
    stated: float | None = None  # the stated sigma's gate, where the data's replaced it

    def describe(self) -> str:
        px = self.threshold * self.focal
        if self.scale is None:
            return f"within {px:.3g} px ({GATE_SIGMAS:g} x the stated sigma, at least " \
                   f"{MIN_GATE_PX:g} px)"
        return (f"within {px:.3g} px ({GATE_SIGMAS:g} x {self.scale * self.focal:.3g} px, the "
                "median residual scale of the images' best poses)")

    def warning(self) -> str | None:
        """Where the data's gate replaced a stated sigma's that set images aside."""
        if self.stated is None:
            return None
        return (f"the stated pixel sigma's RANSAC gate ({self.stated * self.focal:.3g} px) "
                f"set images aside whose points sit {self.scale * self.focal:.3g} px (the "
                f"median residual scale of the images' best poses) from them: the "
                f"initializer gated at {self.threshold * self.focal:.3g} px")


GATE_SAMPLE_IMAGES = 50  # images whose residual scales set the estimated gate


def _estimated_gate(work: list[tuple[int, FloatArray, FloatArray]], focal: float
                    ) -> _Gate | None:
    """The gate from the data ("auto" sigma): each image of enough points (up to
    ``GATE_SAMPLE_IMAGES`` of them, evenly spread) gets the residual scale of its best pose
    (least median of squares, then reweighted least squares: no threshold;
    :func:`~initializers.reflected_pnp.least_median_scale`), the (lower) median of those
    scales over the images (so that up to half of the images being outlying do not move it
    either) is the pixel sigma, and the gate 4x it. None when no image has enough points."""
    rng = np.random.default_rng(0)
    many = [(p, xy) for _, p, xy in work if len(p) >= MIN_RANSAC_POINTS]
    step = max(1, math.ceil(len(many) / GATE_SAMPLE_IMAGES))
    scales = [least_median_scale(p, xy, rng) for p, xy in many[::step]]
    found = [s for s in scales if np.isfinite(s)]
    if not found:
        return None
    sigma = float(np.sort(found)[(len(found) - 1) // 2])  # the lower median
    return _Gate(max(GATE_SIGMAS * sigma, FLOOR_GATE_PX / focal), sigma, focal)


def _usable(obs: ObservationSet, known: dict[str, FloatArray], reasons: list[str]
            ) -> list[tuple[int, FloatArray, FloatArray]]:
    """(image index, its known points (k, 3), their normalised pixels (k, 2)) of every image
    with 3 or more non-collinear known points whose pixels undistort; the others' reasons
    written into ``reasons``."""
    spread: dict[tuple[str, ...], bool] = {}
    all_px = [img.pixels for img in obs.images]
    offsets = np.cumsum([0] + [len(p) for p in all_px])
    normalized = obs.camera.normalized_from_pixels(np.concatenate(all_px)) if offsets[-1] else None
    work: list[tuple[int, FloatArray, FloatArray]] = []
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
        work.append((j, p, xy))
    return work


def _too_few_images(obs: ObservationSet, reasons: list[str], details: dict[int, str],
                    usable: int) -> DegenerateGeometryError:
    """The refusal for fewer than 3 usable images: each reason with the images it holds
    (and an image's own residual scale where RANSAC set it aside)."""
    by_reason: dict[str, list[str]] = {}
    for j, r in enumerate(reasons):
        if r:
            name = obs.images[j].name
            by_reason.setdefault(r.split("; ")[0], []).append(
                f"{name}: {details[j]} from its own best pose" if j in details else name)
    parts = [f"{len(names)} image(s) {r} ({', '.join(names[:3])}"
             + (f" and {len(names) - 3} more)" if len(names) > 3 else ")")
             for r, names in by_reason.items()]
    return DegenerateGeometryError(f"need at least 3 usable images, have {usable}"
                                   + (f": {'; '.join(parts)}" if parts else ""))


def _prepare(obs: ObservationSet, gate: _Gate | None, motions: Motions
             ) -> tuple[_Images, list[str], _Gate | None]:
    """The usable images, each one's reason where not usable, and the gate used (``gate``
    None: estimated from the data, :func:`_estimated_gate`)."""
    known = {k: v for k, v in obs.points_in_base.items() if v is not None}
    known_pts = np.array(list(known.values())).reshape(-1, 3)
    if len(known) < 3 or not _non_collinear(known_pts, _probe(known_pts)):
        raise DegenerateGeometryError(
            "need at least 3 non-collinear points known in the base frame, have "
            f"{len(known)}" + ("" if len(known) < 3 else " (collinear)"))
    reasons: list[str] = [""] * len(obs.images)
    # filled in place, one row per usable image (lists of small arrays cost ~1 kB an image)
    N = len(obs.images)
    G = len(motions)
    W = 4 * G  # P3P's up to 4 solutions times the labellings
    P = max([sum(pid in known for pid in img.point_ids) for img in obs.images] + [3])
    rows = np.zeros(N, dtype=np.intp)
    A = np.tile(np.eye(3), (N, W, 1, 1))
    b = np.zeros((N, W, 3))
    nc = np.zeros(N, dtype=np.intp)
    label = np.zeros((N, W), dtype=np.intp)
    points = np.zeros((N, P, 3))
    xy_all = np.zeros((N, P, 2))
    mask = np.zeros((N, P), dtype=bool)
    probe = np.zeros((N, 3), dtype=np.intp)
    U = 0
    work = _usable(obs, known, reasons)
    focal = 0.5 * sum(obs.camera.focal_lengths)
    if gate is None:
        gate = _estimated_gate(work, focal)
    cands = [reflected_candidates(p, xy, threshold=None if gate is None else gate.threshold)
             for _, p, xy in work]
    failed = [k for k, c in enumerate(cands) if not len(c) and len(work[k][1]) >= MIN_RANSAC_POINTS]
    if failed and gate is not None and gate.scale is None:
        # a stated sigma that sets images aside: where the data's residual scale is well
        # above it (the pipeline then replaces it too), the gate is the data's
        data = _estimated_gate(work, focal)
        if data is not None and data.threshold > SIGMA_UNDERSTATED * gate.threshold:
            gate = replace(data, stated=gate.threshold)
            for k in failed:
                cands[k] = reflected_candidates(work[k][1], work[k][2], gate.threshold)
    details: dict[int, str] = {}
    for (j, p, xy), cand in zip(work, cands, strict=True):
        if len(cand) == 0:
            if len(p) < MIN_RANSAC_POINTS or gate is None:
                reasons[j] = "no P3P/PnP solution"
            else:
                reasons[j] = f"no pose on which half of its points agree {gate.describe()}"
                own = least_median_scale(p, xy, np.random.default_rng(j)) * focal
                details[j] = f"{own:.3g} px"
            continue
        if cand.inliers is not None:
            p, xy = p[cand.inliers], xy[cand.inliers]
        k = min(len(cand), 4)
        rows[U], nc[U] = j, k * G
        for g in range(G):  # each labelling: the same poses, relabelled (initializers.labels)
            Ag = cand.A[:k] @ motions.R[g].T
            A[U, g * k: (g + 1) * k] = Ag
            b[U, g * k: (g + 1) * k] = cand.b[:k] - Ag @ motions.t[g]
            label[U, g * k: (g + 1) * k] = g
        points[U, : len(p)], xy_all[U, : len(p)], mask[U, : len(p)] = p, xy, True
        probe[U] = _probe(p)
        U += 1
    for j, detail in details.items():  # the image's own scale, after the grouping key
        reasons[j] += f"; its own best pose leaves them {detail} from it (residual scale)"
    if U < 3:
        raise _too_few_images(obs, reasons, details, U)
    P = int(mask[:U].sum(axis=1).max())
    W = 4 if G == 1 else int(nc[:U].max())
    return _Images(rows[:U], A[:U, :W], b[:U, :W], nc[:U], points[:U, :P], xy_all[:U, :P],
                   mask[:U, :P], probe[:U], label[:U, :W], motions), reasons, gate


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


_BLOCK_COMBINATIONS = 128 * 64  # triplet combinations solved together: small temporaries


def _solve_combinations(images: _Images, triplets: NDArray[np.intp],
                        combos: NDArray[np.intp] | None) -> _Solved:
    """Solve triplets (K, 3); with ``combos`` None try all W^3 candidate combinations (64
    of P3P's; more with the labellings of a symmetric target) and keep the one of least
    reprojection error, otherwise use candidate ``combos`` (K, 3)."""
    W = images.A.shape[1]
    per_block = max(1, _BLOCK_COMBINATIONS // W**3)
    if combos is None and len(triplets) > per_block:
        parts = [_solve_combinations(images, triplets[k], None)
                 for k in blocks(len(triplets), per_block)]
        fields = ("R", "t", "n", "d", "conditioning")
        return _Solved(TripletSolutions(*(np.concatenate([getattr(p.solutions, f)
                                                          for p in parts]) for f in fields)),
                       np.concatenate([p.candidates for p in parts]),
                       np.concatenate([p.cost for p in parts]))
    K = len(triplets)
    if combos is None:
        grid = np.array(np.meshgrid(range(W), range(W), range(W), indexing="ij"))
        grid = grid.reshape(3, -1).T  # (W^3, 3)
        tri = np.repeat(triplets[:, None, :], len(grid), axis=1)  # (K, W^3, 3)
        cand = np.broadcast_to(grid, (K, len(grid), 3))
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
    pts, xy = images.probe_points(tri_f, cand_f)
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
        Mh = images.A[u] @ R.T  # (U, W, 3, 3)
        _, vecs = np.linalg.eigh(0.5 * (Mh + np.swapaxes(Mh, -1, -2)))
        n = vecs[..., :, 0]
        d = 0.5 * np.einsum("uki,uki->uk", n, images.b[u] + t)
        sign = np.where(d < 0, -1.0, 1.0)
        n, d = n * sign[..., None], d * sign
        Rc, tc = images.candidate_poses(R, t, u)
        cost = _reprojection_cost(Rc, tc, n, d, images.points[u, None], images.xy[u, None],
                                  images.mask[u, None])
        cost = np.where(np.arange(cost.shape[1]) < images.n_cand[u, None], cost, np.inf)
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
                      sigma_n: float, rng: np.random.Generator) -> _Fused | None:
    """The largest cluster's fused estimate; None when no triplet gives a solution."""
    ok = np.isfinite(solved.cost)
    if not ok.any():
        return None
    pts, xy = images.probe_points(triplets[ok], solved.candidates[ok])
    sol = refine_triplets(solved.solutions.take(ok), pts, xy)
    cov = np.linalg.pinv(sol.info / sigma_n**2, hermitian=True)
    groups = spectral_clusters(mahalanobis_distances(sol.R, sol.t, cov), rng)
    fused = [_fuse(sol.R[g], sol.t[g], cov[g]) for g in groups[:1 + MAX_ALTERNATIVES]]
    R_f, t_f, cov_f = fused[0]
    alternatives = [(R, t) for R, t, _ in fused[1:]]
    if len(sol.R) <= MAX_SINGLE_HYPOTHESES:  # few triplets: each solution is a hypothesis too
        alternatives += list(zip(sol.R, sol.t, strict=True))
    return _Fused(R_f, t_f, cov_f, int(ok.sum()), len(groups[0]), alternatives)


LABEL_TRIPLETS = 30  # triplets whose every labelling is a hypothesis (symmetric targets)
LABEL_SCORE_IMAGES = 60  # images each hypothesis is scored on


def _settle_labels(images: _Images, rng: np.random.Generator) -> _Images:
    """Symmetric targets: each image's labelling chosen by the geometry, by consensus.

    One triplet cannot tell its images' labellings apart (three mirror poses fix the
    rotation exactly whatever they are, and the translation leaves 3 of 9 equations to
    check), but the other images can: every candidate combination of up to
    ``LABEL_TRIPLETS`` random triplets is solved in closed form, each such cam_from_base
    settles every image of a sample (its candidate of least reprojection error over all of
    its points, as P3P's ambiguity is settled) and is scored by the images it cannot place
    physically (fewest first), then by the median of those errors, so that a minority of
    wrong images does not choose. The best one's labels are every
    image's; the base frame is then turned to the labelling most images had as given, and
    each image keeps the candidates of its labelling only. Unchanged without symmetries."""
    motions = images.motions
    U = len(images.index)
    if len(motions) == 1:
        return images
    W = images.A.shape[1]
    trip = _random_triplets(U, LABEL_TRIPLETS, rng)
    grid = np.array(np.meshgrid(range(W), range(W), range(W), indexing="ij")).reshape(3, -1).T
    tri = np.repeat(trip, len(grid), axis=0)
    cand = np.tile(grid, (len(trip), 1))
    exists = (cand < images.n_cand[tri]).all(axis=1)
    tri, cand = tri[exists], cand[exists]
    sol = solve_triplets(images.A[tri, cand], images.b[tri, cand])
    ok = np.flatnonzero(sol.conditioning > _MIN_CONDITIONING)
    if not len(ok):  # no triplet solves: every labelling as given (the refusal follows)
        ok = np.arange(len(tri))
    sample = (np.arange(U) if U <= LABEL_SCORE_IMAGES
              else np.sort(rng.choice(U, LABEL_SCORE_IMAGES, replace=False)))
    part = _take(images, sample)
    rms = np.concatenate([_placement_rms(part, sol.R[h], sol.t[h])
                          for h in (ok[k] for k in blocks(len(ok), 32))])
    # fewest images it cannot place in front of camera and mirror, then least median error
    unplaced = (~np.isfinite(rms)).sum(axis=1)
    h = ok[np.lexsort((np.median(rms, axis=1), unplaced))[0]]
    R, t = sol.R[h], sol.t[h]
    chosen = images.label[np.arange(U), _resolve_images(images, R, t).candidate]
    counts = np.bincount(chosen, minlength=len(motions))
    # ties go to the first image's labelling as given
    g = int(chosen[0]) if counts[chosen[0]] == counts.max() else int(np.argmax(counts))
    if g:  # cam_from_base (R R_g, R t_g + t): the images of labelling g see it as given
        R, t = R @ motions.R[g], R @ motions.t[g] + t
        chosen = images.label[np.arange(U), _resolve_images(images, R, t).candidate]
    keep = (images.label == chosen[:, None]) & (np.arange(W) < images.n_cand[:, None])
    order = np.argsort(~keep, axis=1, kind="stable")[:, :4]  # each image's kept ones first
    rows = np.arange(U)[:, None]
    return replace(images, A=images.A[rows, order], b=images.b[rows, order],
                   n_cand=keep.sum(axis=1), label=images.label[rows, order])


def _placement_rms(images: _Images, R: FloatArray, t: FloatArray) -> FloatArray:
    """:func:`_resolve_images`' RMS error (H, U) for H cam_from_base hypotheses at once:
    ``R`` (H, 3, 3), ``t`` (H, 3)."""
    Mh = images.A[None] @ np.swapaxes(R, -1, -2)[:, None, None]  # (H, U, W, 3, 3)
    _, vecs = np.linalg.eigh(0.5 * (Mh + np.swapaxes(Mh, -1, -2)))
    n = vecs[..., :, 0]
    d = 0.5 * np.einsum("huwi,huwi->huw", n, images.b[None] + t[:, None, None])
    sign = np.where(d < 0, -1.0, 1.0)
    n, d = n * sign[..., None], d * sign
    lab = images.label[None]  # (1, U, W)
    Rc = R[:, None, None] @ images.motions.R[lab]
    tc = np.einsum("hij,huwj->huwi", R, images.motions.t[lab]) + t[:, None, None]
    cost = _reprojection_cost(Rc, tc, n, d, images.points[None, :, None],
                              images.xy[None, :, None], images.mask[None, :, None])
    cost = np.where(np.arange(cost.shape[-1]) < images.n_cand[:, None], cost, np.inf)
    return np.sqrt(cost.min(axis=-1) / np.maximum(images.mask.sum(axis=1), 1))


def _take(images: _Images, rows: NDArray[np.intp]) -> _Images:
    """The images at ``rows``."""
    return _Images(images.index[rows], images.A[rows], images.b[rows], images.n_cand[rows],
                   images.points[rows], images.xy[rows], images.mask[rows],
                   images.probe[rows], images.label[rows], images.motions)


AXES_DEGENERATE_DEG = 2.0  # the axes between the normals span less: one rotation axis


def normal_spread(A: FloatArray) -> tuple[float, float, FloatArray]:
    """The spread of the mirror normals seen from the images' own poses alone: ``A`` (k, 3,
    3) one candidate per image. Two images' ``A_j A_k^T = M_j M_k`` is a rotation by twice
    the angle between their normals about ``n_j x n_k``; returns the largest such angle
    (deg), the angle spanned by those axes (deg; near 0 when the normals lie in one plane,
    i.e. the mirror turned about one axis only) and each image's median angle to the
    others (k,) (deg)."""
    j, k = np.triu_indices(len(A), 1)
    Q = A[j] @ np.swapaxes(A[k], -1, -2)
    cos = np.clip(0.5 * (np.trace(Q, axis1=-2, axis2=-1) - 1.0), -1.0, 1.0)
    half = 0.5 * np.arccos(cos)  # the angle between the two normals
    axes = _rotation_axis(Q)
    w = np.sin(half) ** 2
    lam = np.linalg.eigvalsh(np.einsum("p,pi,pj->ij", w, axes, axes))
    span = 2.0 * np.degrees(np.arctan(np.sqrt(max(lam[1], 0.0) / max(lam[2], 1e-300))))
    pair = np.zeros((len(A), len(A)))
    pair[j, k] = pair[k, j] = np.degrees(half)
    others = np.array([np.median(np.delete(pair[i], i)) for i in range(len(A))])
    return float(np.degrees(half.max())) if len(half) else 0.0, span, others


FAR_NORMALS_DEG = 60.0  # mirror poses this far from the others' are not one mirror's motion


def _looks_symmetric(points: FloatArray, limit: int = 500) -> bool:
    """Whether the points (n, 3) map onto themselves under a 180 deg turn about one of
    their principal axes (a board whose colours the observation file cannot tell)."""
    if not 4 <= len(points) <= limit:
        return False
    c = points.mean(axis=0)
    X = points - c
    scale = float(np.sqrt(np.mean(np.sum(X**2, axis=1))))
    for e in np.linalg.svd(X, full_matrices=False)[2]:
        Y = X @ (2.0 * np.outer(e, e) - np.eye(3))
        d = np.sqrt(((Y[:, None, :] - X[None, :, :]) ** 2).sum(-1)).min(axis=1)
        if d.max() < 1e-6 * scale:
            return True
    return False


def _no_solution(obs: ObservationSet, images: _Images, reasons: list[str], tried: int,
                 mirrors: FloatArray | None = None) -> str:
    """The refusal when no triplet solves, saying what was found: the normals' spread (from
    the reflections ``mirrors`` (U, 3, 3) of a first estimate, else from the images' own
    poses), the images set aside and why, the labels of a symmetric target."""
    one = np.flatnonzero(images.n_cand == len(images.motions))  # one pose per labelling
    parts = [f"no triplet of images gives a solution ({tried} tried, {len(images.index)} "
             "usable images)"]
    A = mirrors if mirrors is not None else images.A[one, 0] if len(one) >= 3 else None
    if A is None:
        parts.append("the spread of the mirror normals is not known (images of 3 points "
                     "have up to 4 poses each)")
    else:
        most, span, others = normal_spread(A)
        parts.append(f"the mirror normals differ by up to {most:.1f} deg and the axes "
                     f"between them span {span:.1f} deg")
        if span < AXES_DEGENERATE_DEG:
            parts.append("they do not span two rotation axes: turn the mirror about two "
                         "different axes")
        else:
            parts.append("more than one axis, so the images disagree on one camera-to-base "
                         "transform (intrinsics that do not fit, or points labelled "
                         "differently in different images)")
        rows = one if mirrors is None else np.arange(len(images.index))
        far = [f"'{obs.images[images.index[u]].name}' ({a:.0f} deg)"
               for u, a in zip(rows, others, strict=True) if a > FAR_NORMALS_DEG]
        if far and len(far) < len(rows):
            parts.append(f"images whose poses put their mirror over {FAR_NORMALS_DEG:.0f} deg "
                         "from the others' (median), as a mislabelled image does: "
                         + ", ".join(far[:5]))
    set_aside = [f"'{obs.images[j].name}' ({r})" for j, r in enumerate(reasons) if r]
    if set_aside:
        parts.append(f"{len(set_aside)} image(s) set aside: " + "; ".join(set_aside[:3])
                     + (f" and {len(set_aside) - 3} more" if len(set_aside) > 3 else ""))
    known = np.array([p for p in obs.points_in_base.values() if p is not None])
    if len(images.motions) == 1 and _looks_symmetric(known):
        parts.append("the points look the same after a 180 deg turn and the file lists no "
                     "symmetries, so images may be labelled turned against each other (list "
                     "the turns as 'symmetries', as detect does, and calibrate chooses)")
    if len(images.motions) > 1:
        turned = [obs.images[j].name for j, k in zip(images.index,
                  images.label[:, 0], strict=True) if k]
        parts.append("the labellings settled by the geometry turn "
                     + (", ".join(turned[:5]) if turned else "no image"))
    return "; ".join(parts)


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
                            J @ sol.covariance @ J, sol.diagnostics, sol.warnings, alternatives,
                            dict(sol.labels))


def _solve(obs: ObservationSet, seed: int, max_triplets: int, bootstrap_triplets: int,
           scale: float = 1.0) -> AnalyticSolution:
    """:func:`analytic_solution` in the normalised base frame, but for the mirrors: their
    distances are multiplied by ``scale`` (back to the user's units)."""
    rng = np.random.default_rng(seed)
    warnings: list[str] = []
    fx, fy = obs.camera.focal_lengths
    focal = 0.5 * (fx + fy)
    # RANSAC gate for images of many points: 4 sigma, at least 2 px where the sigma is
    # stated; from the data's residual scale where it is "auto"
    gate = (None if obs.pixel_sigma is None else
            _Gate(max(GATE_SIGMAS * obs.pixel_sigma, MIN_GATE_PX) / focal, None, focal))
    motions = symmetry_motions(obs)
    images, reasons, gate = _prepare(obs, gate, motions)
    if gate is not None and gate.warning():
        warnings.append(gate.warning())
    images = _settle_labels(images, rng)
    U = len(images.index)
    sigma_n = (obs.pixel_sigma or 1.0) / focal  # "auto": any scale (the fusion is scale-free)

    boot = _random_triplets(U, bootstrap_triplets, rng)
    sol = _solve_combinations(images, boot, None)
    first = _cluster_and_fuse(sol, images, boot, sigma_n, rng)
    if first is None:
        raise DegenerateGeometryError(_no_solution(obs, images, reasons, len(boot)))
    res = _resolve_images(images, first.R, first.t)

    tried, cluster = first.solved, 0
    R, t, cov = first.R, first.t, np.full((6, 6), np.nan)
    alternatives = first.alternatives
    trip = _well_conditioned(res.n, max_triplets, rng)  # _prepare guarantees U >= 3
    if len(trip):
        second = _cluster_and_fuse(_solve_combinations(images, trip, res.candidate[trip]),
                                   images, trip, sigma_n, rng)
        if second is None:
            M = np.eye(3) - 2.0 * res.n[:, :, None] * res.n[:, None, :]
            raise DegenerateGeometryError(_no_solution(obs, images, reasons,
                                                       tried + len(trip), M))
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
        extra = ("; whether the covariance holds for so few is the verdict's check of the "
                 "fit's nonlinearity" if U < 4 else "")
        warnings.append(f"few images: {U} usable{extra}")
    mirrors: list[gtsam.OrientedPlane3 | None] = [None] * len(obs.images)
    residual_px: list[float | None] = [None] * len(obs.images)
    for u, j in enumerate(images.index):
        mirrors[j] = plane_from_normal_distance(res.n[u], scale * float(res.d[u]))
        residual_px[j] = float(res.rms[u] * focal)
    pose = gtsam.Pose3(gtsam.Rot3(R), t)
    labels = images.label[np.arange(U), res.candidate]
    diagnostics = InitializerDiagnostics(
        usable_images=U,
        triplets_tried=int(tried),
        cluster_size=int(cluster),
        mirror_spread_deg=spread_deg,
        per_image_residual_px=residual_px,
        rejected={obs.images[j].name: r for j, r in enumerate(reasons) if r},
        # images whose labels the geometry turned by symmetries[k - 1] (symmetric targets)
        labels={obs.images[j].name: int(k) for j, k in zip(images.index, labels, strict=True)
                if k},
        ransac_gate_px=None if gate is None else gate.threshold * focal,
        residual_scale_px=None if gate is None or gate.scale is None else gate.scale * focal,
    )
    return AnalyticSolution(pose, mirrors, cov, diagnostics, warnings,
                            [gtsam.Pose3(gtsam.Rot3(Ra), ta) for Ra, ta in alternatives],
                            diagnostics.labels)
