"""One calibration problem as a factor graph: which observations are active, the graph, and
the per-observation residuals.

Keys: ``X(0)`` cam_from_base, ``M(j)`` the mirror of input image j, ``L(i)`` unknown point i,
``K(0)`` the free intrinsics when they are refined.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import gtsam
import numpy as np
from gtsam.symbol_shorthand import K, L, M, X
from numpy.typing import NDArray

from mirror_factors.core.batch import BatchedGraph, MirrorTerm
from mirror_factors.core.cameras import Camera
from mirror_factors.core.factors import (
    MirrorImageFactor,
    MirrorLandmarkFactor,
    isotropic_noise,
    shared_projector,
    unit_noise,
)
from mirror_factors.core.intrinsics import IntrinsicsModel
from mirror_factors.core.kernels import Kernel, VectorKernel
from mirror_factors.core.observations import ObservationSet
from mirror_factors.core.projection import (
    BatchProjector,
    PaddedImages,
    reflected_projection,
    reproject_images,
)
from mirror_factors.core.slam import add_mirror_image

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Problem:
    """The inputs of one solve: which observations of which image are active. Immutable:
    each stage of the calibration makes a new one (:func:`dataclasses.replace`).

    ``camera`` is the current estimate of the intrinsics (the observation file's, or
    refined ones) and ``calibration`` its GTSAM calibration; ``active[j]`` masks image j's
    observations (never changed in place), ``used[j]`` says whether image j (its mirror)
    takes part, ``unknown_index`` numbers the unknown points still to be placed,
    ``not_used`` holds the reason of each image left out so far (image index -> reason),
    ``intrinsics`` the free intrinsics when they are refined (variable ``K(0)``),
    ``pixel_sigma`` the per-axis pixel sigma in use (stated, or estimated) and ``excluded``
    the images never to use (repeats of an earlier mirror pose).
    """

    obs: ObservationSet
    camera: Camera
    calibration: Any
    active: tuple[NDArray[np.bool_], ...]
    used: tuple[bool, ...]
    unknown_index: Mapping[str, int]
    not_used: Mapping[int, str] = field(default_factory=dict)
    intrinsics: IntrinsicsModel | None = None
    pixel_sigma: float = 1.0
    excluded: frozenset[int] = frozenset()
    _cache: dict[str, Any] = field(default_factory=dict, repr=False, compare=False)

    @classmethod
    def of(cls, obs: ObservationSet, used: Sequence[bool] | None = None,
           pixel_sigma: float | None = None) -> Problem:
        """Every observation active; every image used unless ``used`` says otherwise; the
        pixel sigma stated in ``obs`` unless ``pixel_sigma`` is given (1 px for "auto")."""
        sigma = pixel_sigma if pixel_sigma is not None else (obs.pixel_sigma or 1.0)
        return cls(obs, obs.camera, obs.camera.calibration(),
                   tuple(np.ones(len(img.point_ids), dtype=bool) for img in obs.images),
                   (True,) * len(obs.images) if used is None else tuple(used),
                   {pid: i for i, pid in enumerate(obs.unknown_ids)}, pixel_sigma=sigma)

    def padded_images(self) -> PaddedImages:
        """Every image's base points and pixels in padded arrays (all points known); made
        once per observation set and shared by the problems made from this one."""
        if self._cache.get("obs") is not self.obs:
            pts = self.obs.points_in_base
            self._cache["padded"] = PaddedImages.of(
                [np.array([pts[pid] for pid in img.point_ids]).reshape(-1, 3)
                 for img in self.obs.images], [img.pixels for img in self.obs.images])
            self._cache["obs"] = self.obs
        return self._cache["padded"]

    def with_camera(self, camera: Camera) -> Problem:
        """This problem with ``camera`` (refined intrinsics)."""
        return replace(self, camera=camera, calibration=camera.calibration())

    def with_used(self, j: int, used: bool, reason: str | None = None) -> Problem:
        """This problem with image j used or not (``reason``: why it is left out)."""
        flags = list(self.used)
        flags[j] = used
        not_used = {k: v for k, v in self.not_used.items() if k != j}
        if reason is not None:
            not_used[j] = reason
        return replace(self, used=tuple(flags), not_used=not_used)

    def known_rows(self, j: int) -> NDArray[np.intp]:
        img = self.obs.images[j]
        return np.array([i for i, pid in enumerate(img.point_ids)
                         if self.active[j][i] and self.obs.points_in_base[pid] is not None],
                        dtype=np.intp)

    def unknown_rows(self, j: int) -> list[int]:
        img = self.obs.images[j]
        return [i for i, pid in enumerate(img.point_ids)
                if self.active[j][i] and pid in self.unknown_index]

    def measurement_count(self) -> int:
        """Scalar measurements (2 per active observation) of the used images."""
        return 2 * sum(int(a.sum()) for j, a in enumerate(self.active) if self.used[j])

    def residual_dof(self, values: gtsam.Values) -> int:
        """The residual degrees of freedom of a fit of this problem at ``values``: the
        scalar measurements less the parameters estimated, intrinsics held at their input
        values counted as estimated (the covariance frees them: they are not known)."""
        held = 0 if self.intrinsics is None else len(self.intrinsics.held)
        return self.measurement_count() - values.dim() - held


def build_graph(problem: Problem, kernel: Kernel | VectorKernel | None,
                values: gtsam.Values) -> gtsam.NonlinearFactorGraph:
    """Factor graph over the active observations, robust per observation with ``kernel``.

    ``values`` must already hold every used mirror (nothing is inserted).
    """
    obs = problem.obs
    graph = gtsam.NonlinearFactorGraph()
    noise = gtsam.noiseModel.Isotropic.Sigma(2, problem.pixel_sigma)
    for j, img in enumerate(obs.images):
        if not problem.used[j]:
            continue
        rows = problem.known_rows(j)
        unknown = problem.unknown_rows(j)
        add_mirror_image(
            graph, values, img.pixels[rows],
            [obs.points_in_base[img.point_ids[i]] for i in rows], problem.calibration, noise,
            X(0), M(j), unknown_pixels=[img.pixels[i] for i in unknown],
            point_keys=[L(problem.unknown_index[img.point_ids[i]]) for i in unknown],
            point_kernel=kernel, intrinsics=problem.intrinsics,
            intrinsics_key=None if problem.intrinsics is None else K(0))
    return graph


def build_batched(problem: Problem, kernel: VectorKernel | None) -> BatchedGraph:
    """The evaluator of :func:`build_graph`'s graph, from the observations directly: the
    same terms, no GTSAM factor objects (a program that calibrates many times would keep
    every factor it ever built: :class:`~mirror_factors.core.batch.MirrorTerm`)."""
    obs = problem.obs
    sigma = problem.pixel_sigma
    project = shared_projector(problem.calibration)
    intrinsics = problem.intrinsics
    landmark_noise = isotropic_noise(2, sigma)
    if kernel is not None:
        landmark_noise = gtsam.noiseModel.Robust.Create(kernel.gtsam_kernel, landmark_noise)
    padded = problem.padded_images() if not obs.unknown_ids else None
    terms = []
    for j, img in enumerate(obs.images):
        if not problem.used[j]:
            continue
        if padded is not None and problem.active[j].all():  # the kept arrays, no copies
            px, pts = img.pixels, padded.points[j, : len(img.point_ids)]
        else:
            rows = problem.known_rows(j)
            px = img.pixels[rows]
            pts = np.array([obs.points_in_base[img.point_ids[i]] for i in rows])
        if len(px):
            n = len(px)
            keys = (X(0), M(j)) if intrinsics is None else (X(0), M(j), K(0))
            noise = unit_noise(2 * n) if kernel is not None else isotropic_noise(2 * n, sigma)
            terms.append(MirrorTerm(
                MirrorImageFactor, px, pts, keys, noise, problem.calibration, project, kernel,
                sigma if kernel is not None else 1.0, intrinsics))
        if padded is not None:
            continue
        for i in problem.unknown_rows(j):
            terms.append(MirrorTerm(
                MirrorLandmarkFactor, img.pixels[i].reshape(1, 2), np.zeros((1, 3)),
                (X(0), M(j), L(problem.unknown_index[img.point_ids[i]])), landmark_noise,
                problem.calibration, project))
    return BatchedGraph.of_terms(terms)


def image_residuals(problem: Problem, values: gtsam.Values) -> list[FloatArray]:
    """Per image, the pixel residual norm (k,) of every observation: inf where the point is
    behind the camera or the mirror, NaN where the image is unused or the point unplaced."""
    obs = problem.obs
    out = [np.full(len(img.point_ids), np.nan) for img in obs.images]
    used = [j for j in range(len(obs.images)) if problem.used[j]]
    if not used:
        return out
    if not obs.unknown_ids:  # every point known: all images in one padded array, kept
        padded = problem.padded_images()
        planes = np.array([values.atOrientedPlane3(M(j)).planeCoefficients() for j in used])
        uv, _, _ = reflected_projection(values.atPose3(X(0)).matrix(), planes,
                                        padded.points[used], shared_projector(
                                            problem.calibration))
        err = np.linalg.norm(uv - padded.pixels[used], axis=-1)
        err = np.where(np.isfinite(err), err, np.inf)
        for u, j in enumerate(used):
            out[j][:] = err[u, : len(out[j])]
        return out
    placed = {pid: values.atPoint3(L(i)) for pid, i in problem.unknown_index.items()
              if values.exists(L(i))}
    rows, points = [], []
    for j in used:
        img = obs.images[j]
        pts = [obs.points_in_base[pid] if obs.points_in_base[pid] is not None
               else placed.get(pid) for pid in img.point_ids]
        rows.append([i for i, p in enumerate(pts) if p is not None])
        points.append(np.array([pts[i] for i in rows[-1]]).reshape(-1, 3))
    planes = np.array([values.atOrientedPlane3(M(j)).planeCoefficients() for j in used])
    predicted = reproject_images(values.atPose3(X(0)).matrix(), planes, points,
                                 BatchProjector(problem.calibration))
    for j, r, uv in zip(used, rows, predicted, strict=True):
        err = np.linalg.norm(uv - obs.images[j].pixels[r], axis=-1)
        out[j][r] = np.where(np.isfinite(err), err, np.inf)
    return out


def restrict(values: gtsam.Values, problem: Problem) -> gtsam.Values:
    """Values without the mirrors of dropped images (nor any variable the problem lost).
    A copy less a few keys: inserting each kept plane anew costs 16 us apiece (pybind11
    tries the other overloads of ``Values.insert`` first)."""
    keep = {X(0), K(0), *(M(j) for j in range(len(problem.obs.images)) if problem.used[j]),
            *(L(i) for i in problem.unknown_index.values())}
    out = gtsam.Values(values)
    for key in values.keys():
        if key not in keep:
            out.erase(key)
    return out
