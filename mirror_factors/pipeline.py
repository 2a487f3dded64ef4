"""Standalone calibration: analytical start, robust maximum likelihood, honest uncertainty.

1. :func:`initializers.analytic_solution` gives cam_from_base and every mirror;
   unknown points are triangulated from their mirror views (Appendix 2);
2. robust stage (``auto`` = Cauchy): Levenberg-Marquardt on the robust cost, GTSAM's
   m-estimator applied to each observation separately (``MirrorImageFactor(point_kernel=)``,
   ``noiseModel.Robust`` for unknown-point factors);
3. observations failing a chi-square test (99.9 %, 2 dof) at the known pixel sigma are
   outliers, unless their image passes it whole after a plain least-squares refit of its
   mirror; an image of 3 points left with 2 whose rejected point could as well have been
   another is dropped; a final plain-Gaussian Levenberg-Marquardt runs on the inliers;
4. ``gtsam.Marginals`` gives the covariance of cam_from_base and of unknown points.

Keys: ``X(0)`` cam_from_base, ``M(j)`` the mirror of input image j, ``L(i)`` unknown point i.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from importlib.metadata import version
from typing import Any

import gtsam
import numpy as np
from gtsam.symbol_shorthand import L, M, X
from numpy.typing import NDArray

from initializers import analytic_solution
from mirror_factors.batch import BatchedGraph
from mirror_factors.errors import DegenerateGeometryError, InputError
from mirror_factors.factors import BatchProjector, VectorKernel, reflected_projection
from mirror_factors.geometry import (
    normal_distance_from_plane,
    plane_from_normal_distance,
    tangent_to_camera_frame,
    transform_points,
)
from mirror_factors.mirror_fit import mirror_from_rays, robust_mirror
from mirror_factors.observations import ObservationSet
from mirror_factors.optimize import levenberg_marquardt
from mirror_factors.reconstruction import mirror_rays_in_base, triangulate
from mirror_factors.slam import add_mirror_image

FloatArray = NDArray[np.float64]
CHI2_2DOF_999 = 13.815510557964274  # chi-square 99.9 % quantile, 2 dof
CHI2_1DOF_999 = 10.827566170662733  # and 1 dof
ROBUST_KERNELS = ("auto", "huber", "cauchy", "none")


@dataclass
class _Problem:
    """The inputs of one solve: which observations of which image are active."""

    obs: ObservationSet
    calibration: Any
    active: list[NDArray[np.bool_]]  # per image, a mask over its observations
    used: list[bool]
    unknown_index: dict[str, int]

    def known_rows(self, j: int) -> NDArray[np.intp]:
        img = self.obs.images[j]
        return np.array([i for i, pid in enumerate(img.point_ids)
                         if self.active[j][i] and self.obs.points_in_base[pid] is not None],
                        dtype=np.intp)

    def unknown_rows(self, j: int) -> list[int]:
        img = self.obs.images[j]
        return [i for i, pid in enumerate(img.point_ids)
                if self.active[j][i] and pid in self.unknown_index]


@dataclass
class CalibrationResult:
    cam_from_base: gtsam.Pose3
    covariance: FloatArray | None
    initial: gtsam.Pose3
    mirrors: list[gtsam.OrientedPlane3 | None]
    used: list[bool]
    points: dict[str, tuple[FloatArray, FloatArray]]
    outliers: list[tuple[str, str]]
    warnings: list[str]
    reprojection_rms_px: float
    reprojection_mean_px: float
    pixel_sigma_estimated: float
    iterations: int
    seconds: float
    diagnostics: dict[str, Any] = field(default_factory=dict)


def _build_graph(problem: _Problem, kernel: gtsam.noiseModel.mEstimator.Base | None,
                 values: gtsam.Values):
    """Factor graph over the active observations, robust per observation with ``kernel``.

    ``values`` must already hold every used mirror (nothing is inserted).
    """
    obs = problem.obs
    graph = gtsam.NonlinearFactorGraph()
    noise = gtsam.noiseModel.Isotropic.Sigma(2, obs.pixel_sigma)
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
            point_kernel=kernel)
    return graph


def _residuals(problem: _Problem, values: gtsam.Values) -> list[FloatArray]:
    """Per image, the pixel residual norm (k,) of every observation: inf where the point is
    behind the camera or the mirror, NaN where the image is unused or the point unplaced."""
    obs = problem.obs
    out = [np.full(len(img.point_ids), np.nan) for img in obs.images]
    used = [j for j in range(len(obs.images)) if problem.used[j]]
    if not used:
        return out
    P = max(len(obs.images[j].point_ids) for j in used)
    pts = np.zeros((len(used), P, 3))
    pixels = np.zeros((len(used), P, 2))
    ok = np.zeros((len(used), P), dtype=bool)
    placed = {pid: values.atPoint3(L(i)) for pid, i in problem.unknown_index.items()
              if values.exists(L(i))}
    for r, j in enumerate(used):
        img = obs.images[j]
        pixels[r, :len(img.point_ids)] = img.pixels
        for i, pid in enumerate(img.point_ids):
            p = obs.points_in_base[pid]
            if p is None:
                p = placed.get(pid)
            if p is not None:
                pts[r, i], ok[r, i] = p, True
    planes = np.array([values.atOrientedPlane3(M(j)).planeCoefficients() for j in used])
    uv, valid, _ = reflected_projection(values.atPose3(X(0)).matrix(), planes, pts,
                                        BatchProjector(problem.calibration))
    err = np.where(valid, np.linalg.norm(uv - pixels, axis=-1), np.inf)
    err[~ok] = np.nan
    for r, j in enumerate(used):
        out[j] = err[r, :len(obs.images[j].point_ids)]
    return out


def _optimize(graph, values, max_iterations: int = 100, rel_tol: float = 1e-10,
              batched: BatchedGraph | None = None):
    try:
        return levenberg_marquardt(graph, values, max_iterations=max_iterations,
                                   relative_tol=rel_tol, batched=batched)
    except RuntimeError as e:  # e.g. gtsam's IndeterminantLinearSystemException
        lines = [ln for ln in str(e).splitlines() if ln.strip()]
        raise DegenerateGeometryError("the calibration is not determined by the data ("
                                      + " ".join(lines[:2]) + ")") from None


def _kernel(name: str) -> VectorKernel | None:
    """The robust kernel (tuning constants of 95 % efficiency under Gaussian noise)."""
    if name in ("auto", "cauchy"):
        return VectorKernel("cauchy", 2.3849)
    if name == "huber":
        return VectorKernel("huber", 1.345)
    return None


def _other_pair_fits(problem: _Problem, values: gtsam.Values, j: int) -> bool:
    """Whether image j, one of its 3 known points rejected, has another pair of points that
    a mirror fits as well as the chosen one (chi-square, 99.9 %, 1 dof).

    A mirror fits any two points of an image closely (4 residuals, 3 unknowns), so when
    one pair holding the rejected point fits too, nothing tells which point was wrong.
    """
    obs = problem.obs
    img = obs.images[j]
    known = [i for i, pid in enumerate(img.point_ids) if obs.points_in_base[pid] is not None]
    if len(known) != 3:
        return True
    kept = set(problem.known_rows(j).tolist())
    pose = values.atPose3(X(0))
    for pair in ((known[0], known[1]), (known[0], known[2]), (known[1], known[2])):
        if set(pair) == kept:
            continue
        rows = np.array(pair, dtype=np.intp)
        pts = transform_points(pose, np.array([obs.points_in_base[img.point_ids[i]]
                                               for i in rows]))
        fit = mirror_from_rays(pts, obs.camera.normalized_from_pixels(img.pixels[rows]))
        if fit is None:
            return True
        r = _gaussian_mirror(problem, values, j, rows, plane_from_normal_distance(*fit))
        if float(np.sum(r**2)) <= CHI2_1DOF_999 * obs.pixel_sigma**2:
            return True
    return False


def _drop_weak_images(problem: _Problem, values: gtsam.Values, warnings: list[str],
                      outliers: list[tuple[str, str]] = ()) -> None:
    """Drop images whose inlier known points cannot fix a mirror (fewer than 2), and those
    left with 2 of 3 by the outlier test where another pair fits as well
    (:func:`_other_pair_fits`): the outlier might be one of the two kept."""
    rejected = {name for name, _ in outliers}
    for j, img in enumerate(problem.obs.images):
        if not problem.used[j]:
            continue
        k = len(problem.known_rows(j))
        if k < 2:
            problem.used[j] = False
            warnings.append(f"image '{img.name}' dropped: fewer than 2 inlier known points")
        elif k == 2 and img.name in rejected and _other_pair_fits(problem, values, j):
            problem.used[j] = False
            warnings.append(f"image '{img.name}' dropped: its outlier cannot be told from "
                            "its other points")


def _initial_points(problem: _Problem, values: gtsam.Values, warnings: list[str]) -> None:
    """Triangulate every unknown point (Appendix 2); drop those that cannot be placed."""
    obs = problem.obs
    pose = values.atPose3(X(0))
    rays: dict[str, tuple[list[FloatArray], list[FloatArray]]] = {
        pid: ([], []) for pid in problem.unknown_index}
    for j, img in enumerate(obs.images):
        if not problem.used[j]:
            continue
        rows = problem.unknown_rows(j)
        if not rows:
            continue
        xy = obs.camera.normalized_from_pixels(img.pixels[rows])
        origin, dirs = mirror_rays_in_base(pose, values.atOrientedPlane3(M(j)), xy)
        for r, i in enumerate(rows):
            if np.all(np.isfinite(dirs[r])):
                rays[img.point_ids[i]][0].append(origin)
                rays[img.point_ids[i]][1].append(dirs[r])
    known = np.array([p for p in obs.points_in_base.values() if p is not None])
    scale = float(np.linalg.norm(known - known.mean(axis=0), axis=1).max())
    for pid in list(problem.unknown_index):
        origins, dirs = rays[pid]
        p, reason = triangulate(np.array(origins).reshape(-1, 3),
                                np.array(dirs).reshape(-1, 3), min_baseline=1e-3 * scale)
        if p is None:
            warnings.append(f"point '{pid}' not reconstructed: {reason}")
            del problem.unknown_index[pid]
        else:
            values.insert(L(problem.unknown_index[pid]), p)


def _refit_mirrors(problem: _Problem, values: gtsam.Values, kernel, warnings: list[str]
                   ) -> int:
    """Mirrors of suspicious images re-chosen robustly given the current cam_from_base.

    An image's analytical mirror comes from its own P3P, which an outlier among its few
    points corrupts, and a robust solve started there can stay in that basin. For every image
    with a residual failing the chi-square test, :func:`robust_mirror` also tries the mirror
    of every pair of its points. Images the initializer could not use (2 known points) get a
    mirror here too. Returns the number of mirrors changed or added.
    """
    obs = problem.obs
    threshold = math.sqrt(CHI2_2DOF_999) * obs.pixel_sigma
    residuals = _residuals(problem, values)
    changed = 0
    pose = values.atPose3(X(0))
    focal = 0.5 * sum(obs.camera.focal_lengths)
    scale = focal / obs.pixel_sigma
    if kernel is None:
        def cost(r):
            return float(np.sum(np.where(np.isfinite(r), (scale * r) ** 2, 1e30)))
    else:
        def cost(r):
            finite = np.isfinite(r)
            return float(np.sum(np.where(finite, kernel.loss(scale * np.where(finite, r, 0.0)),
                                         1e30)))
    for j, img in enumerate(obs.images):
        rows = [i for i, pid in enumerate(img.point_ids) if obs.points_in_base[pid] is not None]
        if len(rows) < 2:
            continue
        if not problem.used[j] and len(rows) >= 3:
            continue  # the initializer had a reason (collinear, no solution)
        if problem.used[j] and not np.any(~(residuals[j] <= threshold) & problem.active[j]):
            continue
        pts = transform_points(pose, np.array([obs.points_in_base[img.point_ids[i]]
                                               for i in rows]))
        xy = obs.camera.normalized_from_pixels(img.pixels[rows])
        if not np.all(np.isfinite(xy)):
            continue
        initial = (normal_distance_from_plane(values.atOrientedPlane3(M(j)))
                   if values.exists(M(j)) else None)
        best = robust_mirror(pts, xy, cost, initial)
        if best is None or (initial is not None and best is initial):
            continue
        changed += 1
        plane = plane_from_normal_distance(*best)
        if values.exists(M(j)):
            values.update(M(j), plane)
        else:
            values.insert(M(j), plane)
            problem.used[j] = True
            warnings[:] = [w for w in warnings if not w.startswith(f"image '{img.name}' not")]
    return changed


def calibrate(obs: ObservationSet, robust: str = "auto", seed: int = 0,
              init_only: bool = False) -> CalibrationResult:
    """Calibrate cam_from_base from an observation set (see the module docstring)."""
    if robust not in ROBUST_KERNELS:
        raise InputError(f"--robust must be one of {', '.join(ROBUST_KERNELS)}, got {robust!r}")
    start = time.perf_counter()
    init = analytic_solution(obs, seed=seed)
    t_init = time.perf_counter() - start
    warnings = list(init.warnings)
    unknown = {pid: i for i, pid in enumerate(obs.unknown_ids)}
    problem = _Problem(obs, obs.camera.calibration(),
                       [np.ones(len(img.point_ids), dtype=bool) for img in obs.images],
                       [m is not None for m in init.mirrors], dict(unknown))
    for j, img in enumerate(obs.images):
        if init.mirrors[j] is None:
            reason = init.diagnostics["rejected"].get(img.name, "rejected by the initializer")
            warnings.append(f"image '{img.name}' not used: {reason}")
    values = gtsam.Values()
    values.insert(X(0), init.cam_from_base)
    for j, plane in enumerate(init.mirrors):
        if plane is not None:
            values.insert(M(j), plane)
    _initial_points(problem, values, warnings)
    iterations = 0
    outliers: list[tuple[str, str]] = []
    if not init_only:
        kernel = _kernel(robust)
        if kernel is not None:
            robust_graph = BatchedGraph(_build_graph(problem, kernel, values))
            values, iterations = _optimize(robust_graph.graph, values, rel_tol=1e-4,
                                           batched=robust_graph)
            used_before = sum(problem.used)
            if _refit_mirrors(problem, values, kernel, warnings):
                if sum(problem.used) != used_before:  # images given a mirror: their factors
                    robust_graph = BatchedGraph(_build_graph(problem, kernel, values))
                values, its = _optimize(robust_graph.graph, values, rel_tol=1e-4,
                                        batched=robust_graph)
                iterations += its
            outliers = _reinstate(problem, values, _reject_outliers(problem, values))
            _drop_weak_images(problem, values, warnings, outliers)
            values = _restrict(values, problem)
        graph = _build_graph(problem, None, values)
        batched = BatchedGraph(graph)
        values, its = _optimize(graph, values, rel_tol=1e-8, batched=batched)
        iterations += its
    sigma_hat = float("nan")
    if not init_only:
        # a posteriori pixel sigma: chi-square of the MLE over its degrees of freedom
        n_meas = 2 * sum(int(a[i]) for j, a in enumerate(problem.active) if problem.used[j]
                         for i in range(len(a)))
        dof = n_meas - values.dim()
        if dof > 0:
            chi2 = 2.0 * batched.error(values)
            sigma_hat = obs.pixel_sigma * float(np.sqrt(chi2 / dof))
            ratio = sigma_hat / obs.pixel_sigma
            if not 0.5 <= ratio <= 2.0:
                warnings.append(f"the residuals suggest a pixel sigma of {sigma_hat:.3g} px, "
                                f"not the stated {obs.pixel_sigma:g} px: the covariance "
                                f"scales with it")
    residuals = _residuals(problem, values)
    flat = np.concatenate([r[np.isfinite(r) & a] for r, a in zip(residuals, problem.active,
                                                                  strict=True)])
    rms = float(np.sqrt(np.mean(flat**2))) if flat.size else float("nan")
    mean = float(np.mean(flat)) if flat.size else float("nan")
    if np.isfinite(rms) and rms > 3.0 * obs.pixel_sigma:
        warnings.append(f"large residuals: reprojection RMS {rms:.2f} px is over 3x the stated "
                        f"pixel_sigma {obs.pixel_sigma:g}")
    covariance, points = None, {}
    pose = values.atPose3(X(0))
    if not init_only:
        try:
            with batched.primed(values, jacobians=True):
                marginals = gtsam.Marginals(graph, values)
            J = tangent_to_camera_frame(pose)
            covariance = J @ marginals.marginalCovariance(X(0)) @ J.T
            for pid, i in problem.unknown_index.items():
                points[pid] = (values.atPoint3(L(i)), marginals.marginalCovariance(L(i)))
        except RuntimeError as e:
            raise DegenerateGeometryError(f"the calibration is not determined by the data "
                                          f"(singular information matrix: {e})") from None
    else:
        for pid, i in problem.unknown_index.items():
            points[pid] = (values.atPoint3(L(i)), np.full((3, 3), np.nan))
    mirrors = [values.atOrientedPlane3(M(j)) if problem.used[j] else None
               for j in range(len(obs.images))]
    return CalibrationResult(
        cam_from_base=pose, covariance=covariance, initial=init.cam_from_base,
        mirrors=mirrors, used=list(problem.used), points=points, outliers=outliers,
        warnings=warnings, reprojection_rms_px=rms, reprojection_mean_px=mean,
        pixel_sigma_estimated=sigma_hat,
        iterations=int(iterations), seconds=time.perf_counter() - start,
        diagnostics={"seconds_initializer": t_init,
                     "seconds_refinement": time.perf_counter() - start - t_init,
                     "initializer": {k: v for k, v in init.diagnostics.items()
                                     if k != "per_image_residual_px"}})


def _restrict(values: gtsam.Values, problem: _Problem) -> gtsam.Values:
    """Values without the mirrors of dropped images."""
    out = gtsam.Values()
    out.insert(X(0), values.atPose3(X(0)))
    for j in range(len(problem.obs.images)):
        if problem.used[j]:
            out.insert(M(j), values.atOrientedPlane3(M(j)))
    for i in problem.unknown_index.values():
        out.insert(L(i), values.atPoint3(L(i)))
    return out


def _reject_outliers(problem: _Problem, values: gtsam.Values) -> list[tuple[str, str]]:
    """Deactivate observations whose whitened squared residual fails the chi-square test."""
    threshold = CHI2_2DOF_999 * problem.obs.pixel_sigma**2
    outliers = []
    for j, r in enumerate(_residuals(problem, values)):
        img = problem.obs.images[j]
        with np.errstate(invalid="ignore"):
            bad = np.isinf(r) | (np.isfinite(r) & (r**2 > threshold))
        for i in np.flatnonzero(bad & problem.active[j]):
            problem.active[j][i] = False
            outliers.append((img.name, img.point_ids[i]))
    return outliers


def _gaussian_mirror(problem: _Problem, values: gtsam.Values, j: int, rows: NDArray[np.intp],
                     plane: gtsam.OrientedPlane3 | None = None, iterations: int = 10
                     ) -> FloatArray:
    """Residual norms (k,) of the known-point observations ``rows`` of image j after a
    plain least-squares fit of its mirror to all of them, cam_from_base held fixed, started
    from ``plane`` (default: its mirror in ``values``)."""
    img = problem.obs.images[j]
    pts = np.array([problem.obs.points_in_base[img.point_ids[i]] for i in rows])
    z = img.pixels[rows]
    T = values.atPose3(X(0)).matrix()
    project = BatchProjector(problem.calibration)
    plane = values.atOrientedPlane3(M(j)) if plane is None else plane
    for _ in range(iterations):
        uv, valid, H = reflected_projection(T, plane.planeCoefficients(), pts, project,
                                            plane.normal().basis())
        if not valid.all():
            break
        A, b = H["plane"].reshape(-1, 3), (uv - z).reshape(-1)
        step = np.linalg.lstsq(A, -b, rcond=None)[0]
        plane = plane.retract(step)
        if np.linalg.norm(step) < 1e-12:
            break
    uv, valid, _ = reflected_projection(T, plane.planeCoefficients(), pts, project)
    return np.where(valid, np.linalg.norm(uv - z, axis=1), np.inf)


def _reinstate(problem: _Problem, values: gtsam.Values,
               outliers: list[tuple[str, str]]) -> list[tuple[str, str]]:
    """Give back the flagged known-point observations of images that pass the test whole.

    A robust kernel prefers to explain an image's noise by one large residual (the mirror
    fits the other points closely), so at the robust estimate an inlier can fail the
    chi-square test. An image whose flagged observations all pass it after a plain
    least-squares refit of its mirror on all its known points, cam_from_base fixed, had
    none: they are active again. Returns the outliers that remain.
    """
    obs = problem.obs
    threshold = math.sqrt(CHI2_2DOF_999) * obs.pixel_sigma
    flagged: dict[str, set[str]] = {}
    for name, pid in outliers:
        flagged.setdefault(name, set()).add(pid)
    back: set[tuple[str, str]] = set()
    for j, img in enumerate(obs.images):
        ids = flagged.get(img.name)
        if not ids or not problem.used[j] or not values.exists(M(j)):
            continue
        rows = np.array([i for i, pid in enumerate(img.point_ids)
                         if obs.points_in_base[pid] is not None
                         and (problem.active[j][i] or pid in ids)], dtype=np.intp)
        if len(rows) < 3 or not all(obs.points_in_base[pid] is not None for pid in ids):
            continue
        if np.all(_gaussian_mirror(problem, values, j, rows) <= threshold):
            for i, pid in enumerate(img.point_ids):
                if pid in ids:
                    problem.active[j][i] = True
                    back.add((img.name, pid))
    return [o for o in outliers if o not in back]


def mirror_entries(result: CalibrationResult, obs: ObservationSet) -> list[dict[str, Any]]:
    out = []
    for img, plane, used in zip(obs.images, result.mirrors, result.used, strict=True):
        if plane is None:
            out.append({"image": img.name, "normal": None, "distance": None, "used": False})
            continue
        n, d = normal_distance_from_plane(plane)
        out.append({"image": img.name, "normal": n.tolist(), "distance": d, "used": used})
    return out


def versions() -> dict[str, str]:
    from mirror_factors import __version__

    return {"mirror_calib": __version__, "gtsam": version("gtsam")}
