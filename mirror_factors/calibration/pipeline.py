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
4. the marginal covariance of cam_from_base and of unknown points (``gtsam.Marginals``, or
   the mirrors eliminated in bulk: :meth:`~mirror_factors.core.batch.BatchedGraph.
   marginal_covariances`).

Keys: ``X(0)`` cam_from_base, ``M(j)`` the mirror of input image j, ``L(i)`` unknown point i
(:mod:`mirror_factors.calibration.problem`); the robust stage is in ``_robust``.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import gtsam
import numpy as np
from gtsam.symbol_shorthand import K, L, M, X
from numpy.typing import NDArray

from initializers import analytic_solution
from initializers.labels import relabelled
from mirror_factors.calibration import _robust
from mirror_factors.calibration.observations import ObservationSet
from mirror_factors.calibration.problem import (
    Problem,
    build_batched,
    image_residuals,
    restrict,
)
from mirror_factors.calibration.quality import (
    MAX_AUTO_SIGMA_PX,
    MAX_DROPPED_FRACTION,
    MAX_OUTLIER_FRACTION,
    MIN_IMAGES,
    Quality,
    chi2_upper,
    weak_directions,
)
from mirror_factors.calibration.reconstruction import mirror_rays_in_base, triangulate
from mirror_factors.calibration.repeats import repeated_images
from mirror_factors.core.batch import BatchedGraph
from mirror_factors.core.cameras import Camera
from mirror_factors.core.geometry import normal_distance_from_plane, tangent_to_camera_frame
from mirror_factors.core.intrinsics import IntrinsicsModel
from mirror_factors.core.optimize import OptimizerResult, default_params, levenberg_marquardt
from mirror_factors.core.slam import initial_mirror
from mirror_factors.errors import DegenerateGeometryError, InputError, first_line

FloatArray = NDArray[np.float64]
ROBUST_KERNELS = ("auto", "huber", "cauchy", "none")
SIGMA_UNDERSTATED = 1.5  # a stated sigma this far below the residuals' estimate is replaced
AUTO_REPEAT_SIGMA = 0.5  # px: the repeat test's sigma where the file says "auto"
HYPOTHESIS_IMAGES = 20  # below this many usable images, several starts are tried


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
    camera: Camera | None = None  # refined intrinsics (``refine_intrinsics``), else None
    camera_covariance: FloatArray | None = None  # (P, P) over the COLMAP params, 0 if fixed
    refined_parameters: list[str] = field(default_factory=list)
    quality: Quality | None = None  # the verdict (None for the analytical solution only)
    pixel_sigma_used: float = float("nan")  # the sigma of the outlier test and covariance
    pixel_sigma_robust: float | None = None  # the residuals' robust estimate


Progress = Callable[[str], object] | None


def optimize(batched: BatchedGraph, values: gtsam.Values, relative_tol: float = 1e-10,
             progress: Progress = None, stage: str = "") -> OptimizerResult:
    """Levenberg-Marquardt; an indeterminate system is a :class:`DegenerateGeometryError`.
    ``progress`` gets a line per iteration (``stage``: what is being solved)."""
    hook = None if progress is None else (
        lambda k, e: progress(f"{stage}: iteration {k}, cost {e:.6g}"))
    result = levenberg_marquardt(batched.graph, values,
                                 default_params(relative_tol=relative_tol), batched=batched,
                                 on_iteration=hook)
    if not result.succeeded:
        raise DegenerateGeometryError("the calibration is not determined by the data ("
                                      f"{result.message})")
    return result


def _initial_points(problem: Problem, values: gtsam.Values, warnings: list[str]) -> None:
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
        xy = problem.camera.normalized_from_pixels(img.pixels[rows])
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


def _update_camera(problem: Problem, values: gtsam.Values) -> None:
    """Carry the intrinsics in ``values`` into the problem's camera."""
    if problem.intrinsics is None:
        return
    theta = values.atVector(K(0))
    try:
        problem.set_camera(problem.intrinsics.camera_at(theta))
    except InputError as e:
        raise DegenerateGeometryError(f"the refined intrinsics are not a valid camera ({e}): "
                                      "the views do not determine them") from None


def _analytic_without_repeats(obs: ObservationSet, repeats: dict[int, int], seed: int,
                              tolerance: float):
    """The analytical solution on the images that do not repeat an earlier mirror pose
    (every pixel within ``tolerance`` px), mirrors mapped back to every input image (None
    for the repeats)."""
    if not repeats:
        return analytic_solution(obs, seed=seed)
    keep = [j for j in range(len(obs.images)) if j not in repeats]
    try:
        init = analytic_solution(replace(obs, images=[obs.images[j] for j in keep]),
                                 seed=seed)
    except DegenerateGeometryError as e:
        raise DegenerateGeometryError(
            f"{e}; {len(repeats)} of {len(obs.images)} images were set aside as repeats of "
            f"an earlier mirror pose (every pixel within {tolerance:.3g} px of it)") from None
    mirrors: list[gtsam.OrientedPlane3 | None] = [None] * len(obs.images)
    for k, j in enumerate(keep):
        mirrors[j] = init.mirrors[k]
    return replace(init, mirrors=mirrors)


def _robust_stage(problem: Problem, values: gtsam.Values, kernel: Any,
                  stated: float | None, notes: _SigmaNotes, progress: Progress = None
                  ) -> tuple[gtsam.Values, int]:
    """Robust LM; the pixel sigma settled from the residuals where it is "auto" or where
    the stated one is far too small; then the mirrors of suspicious images refitted."""
    iterations = 0
    for _ in range(8):  # from a sigma far too small the estimate grows over a few rounds
        robust_graph = build_batched(problem, kernel)
        step = optimize(robust_graph, values, relative_tol=1e-4, progress=progress,
                        stage="robust stage")
        values, iterations = step.values, iterations + step.iterations
        _update_camera(problem, values)
        estimate = _robust.robust_sigma(problem, values)
        notes.robust = estimate
        if estimate is None:
            break
        if stated is not None and estimate <= SIGMA_UNDERSTATED * stated:
            break  # the stated sigma is plausible: keep it
        if abs(estimate / problem.pixel_sigma - 1.0) < 0.1:
            break
        problem.pixel_sigma = estimate
        notes.replaced = stated is not None
    used_before = sum(problem.used)
    if _robust.refit_mirrors(problem, values, kernel):
        if sum(problem.used) != used_before:  # images given a mirror: their factors
            robust_graph = build_batched(problem, kernel)
        step = optimize(robust_graph, values, relative_tol=1e-4)
        values, iterations = step.values, iterations + step.iterations
        _update_camera(problem, values)
    return values, iterations


def _best_start(problem: Problem, values: gtsam.Values, alternatives: list[gtsam.Pose3],
                robust: str) -> tuple[gtsam.Values, int]:
    """With few images the cost can have several minima: from the analytical solution and
    from each alternative hypothesis (other clusters' poses, every mirror refitted in closed
    form), a robust LM; the values of the lowest cost and which hypothesis gave them (0: the
    analytical solution)."""
    obs = problem.obs
    starts = [values]
    for pose in alternatives:
        v = gtsam.Values()
        v.insert(X(0), pose)
        for j, img in enumerate(obs.images):
            if not problem.used[j]:
                continue
            rows = problem.known_rows(j)
            plane = initial_mirror(pose, img.pixels[rows],
                                   np.array([obs.points_in_base[img.point_ids[i]] for i in rows]),
                                   problem.calibration)
            if plane is None:
                break
            v.insert(M(j), plane)
        else:
            starts.append(v)
    if len(starts) == 1:
        return values, 0
    kernel = _robust.robust_kernel(robust if robust != "none" else "auto")
    best, best_error, chosen = values, np.inf, 0
    for k, v in enumerate(starts):
        g = build_batched(problem, kernel)
        r = levenberg_marquardt(g.graph, v, default_params(relative_tol=1e-6), batched=g)
        if r.succeeded and r.error < best_error * (1 - 1e-9):
            best, best_error, chosen = r.values, r.error, k
    return best, chosen


@dataclass
class _SigmaNotes:
    robust: float | None = None  # the residuals' robust estimate (px)
    replaced: bool = False  # the stated sigma was replaced by the estimate


def calibrate(obs: ObservationSet, robust: str = "auto", seed: int = 0,
              init_only: bool = False, refine_intrinsics: Sequence[str] | None = None,
              progress: Progress = None) -> CalibrationResult:
    """Calibrate cam_from_base from an observation set (see the module docstring).

    ``robust``: the per-observation kernel of the robust stage (``auto`` = Cauchy, or
    ``huber``, ``cauchy``, ``none``); ``seed`` fixes the initializer's random triplets;
    ``init_only`` stops after the analytical solution (no covariance).
    ``refine_intrinsics``: groups of camera parameters (``focal``, ``principal``,
    ``distortion``) estimated jointly, from the observation file's values (None: the file's
    own ``refine_intrinsics``, usually none); the result then holds the refined camera and
    its covariance, and the extrinsic covariance includes the intrinsic uncertainty.
    ``progress`` (a callable taking one line of text) is told the stages and iterations.

    The pixel sigma is the file's, or estimated from the residuals where it says "auto"
    (robustly after the robust stage, then the a posteriori one for the covariance); a stated
    sigma well below the residuals' is replaced by their estimate, with a warning. Images
    that repeat an earlier mirror pose are counted once. Every result carries a verdict
    (:mod:`~mirror_factors.calibration.quality`).
    """
    if refine_intrinsics is None:
        refine_intrinsics = obs.refine_intrinsics
    if robust not in ROBUST_KERNELS:
        raise InputError(f"robust kernel must be one of {', '.join(ROBUST_KERNELS)}, got "
                         f"{robust!r}")
    model = IntrinsicsModel(obs.camera, refine_intrinsics) if refine_intrinsics else None
    if model is not None and obs.unknown_ids:
        raise InputError("refining the intrinsics with points unknown in the base frame is not "
                         "supported: give their positions, or refine without them")
    start = time.perf_counter()
    say = progress or (lambda text: None)
    say(f"analytical solution ({len(obs.images)} images)")
    stated = obs.pixel_sigma
    repeat_sigma = stated if stated is not None else AUTO_REPEAT_SIGMA
    repeats = repeated_images(obs, repeat_sigma)
    init = _analytic_without_repeats(obs, repeats, seed, 0.5 * repeat_sigma)
    obs = relabelled(obs, init.labels)  # a symmetric target's labels as the geometry chose
    t_init = time.perf_counter() - start
    problem = Problem.of(obs, used=[m is not None for m in init.mirrors])
    problem.excluded = set(repeats)
    for j, img in enumerate(obs.images):
        if j in repeats:
            first = obs.images[repeats[j]].name
            problem.not_used[j] = f"repeats the mirror pose of image '{first}'"
        elif init.mirrors[j] is None:
            problem.not_used[j] = init.diagnostics["rejected"].get(
                img.name, "rejected by the initializer")
    values = gtsam.Values()
    values.insert(X(0), init.cam_from_base)
    for j, plane in enumerate(init.mirrors):
        if plane is not None:
            values.insert(M(j), plane)
    init = replace(init, mirrors=[])  # in values now: not kept twice
    warnings: list[str] = []  # this stage's; the initializer's and unused images' go first
    chosen = 0
    if (not init_only and init.alternatives and not obs.unknown_ids
            and sum(problem.used) < HYPOTHESIS_IMAGES):
        values, chosen = _best_start(problem, values, init.alternatives, robust)
    _initial_points(problem, values, warnings)
    if model is not None and not init_only:
        problem.intrinsics = model
        values.insert(K(0), model.initial())
    iterations = 0
    outliers: list[tuple[str, str]] = []
    notes = _SigmaNotes()
    if not init_only:
        kernel = _robust.robust_kernel(robust)
        if kernel is not None:
            values, iterations = _robust_stage(problem, values, kernel, stated, notes,
                                               progress)
            say("outlier test")
            outliers = _robust.reinstate(problem, values,
                                         _robust.reject_outliers(problem, values))
            _robust.drop_weak_images(problem, values, warnings, outliers)
            if sum(problem.used) < 3:  # the fewest mirror poses that fix cam_from_base
                raise DegenerateGeometryError(
                    f"only {sum(problem.used)} image(s) left after the outlier test "
                    f"({len(outliers)} of {_observation_count(obs, repeats)} observations "
                    f"rejected at {problem.pixel_sigma:.3g} px): the model does not fit these data "
                    "(wrong intrinsics, units or pixel coordinates?)")
            values = restrict(values, problem)
        batched, batched_sigma = build_batched(problem, None), problem.pixel_sigma
        step = optimize(batched, values, relative_tol=1e-8, progress=progress,
                        stage="maximum likelihood")
        values, iterations = step.values, iterations + step.iterations
        _update_camera(problem, values)
        say("covariance and self-check")
    warnings = (list(init.warnings)
                + [f"image '{obs.images[j].name}' not used: {reason}"
                   for j, reason in sorted(problem.not_used.items()) if j not in repeats]
                + warnings)
    if repeats:
        warnings.append(f"{len(repeats)} image(s) repeat an earlier mirror pose (still "
                        "frames or copies) and are counted once")
    sigma_hat = float("nan")
    dof = problem.measurement_count() - values.dim()
    if not init_only and dof > 0:
        # a posteriori pixel sigma: chi-square of the MLE over its degrees of freedom
        sigma_hat = problem.pixel_sigma * float(np.sqrt(2.0 * step.error / dof))
        if stated is None:  # "auto": the covariance at the a posteriori sigma
            problem.pixel_sigma = sigma_hat
        elif notes.replaced:
            warnings.append(f"the stated pixel sigma {stated:g} px is well below the "
                            f"residuals' {notes.robust:.3g} px: the outlier test and the "
                            f"covariance use {problem.pixel_sigma:.3g} px")
        elif sigma_hat < 0.5 * stated:
            warnings.append(f"the residuals suggest a pixel sigma of {sigma_hat:.3g} px, below "
                            f"the stated {stated:g} px: the covariance is conservative")
    residuals = image_residuals(problem, values)
    flat = np.concatenate([r[np.isfinite(r) & a] for r, a in zip(residuals, problem.active,
                                                                  strict=True)])
    rms = float(np.sqrt(np.mean(flat**2))) if flat.size else float("nan")
    mean = float(np.mean(flat)) if flat.size else float("nan")
    covariance, points = None, {}
    camera_covariance = None
    pose = values.atPose3(X(0))
    if not init_only:
        try:
            wanted = [X(0), *(L(i) for i in problem.unknown_index.values())]
            # every factor has the one pixel sigma: the covariance scales with its square
            scale = (problem.pixel_sigma / batched_sigma) ** 2
            marginal = {k: scale * c for k, c in batched.marginal_covariances(
                values, wanted + ([K(0)] if model is not None else [])).items()}
            batched = None  # free the evaluator before the self-check builds another
            J = tangent_to_camera_frame(pose)
            covariance = J @ marginal[X(0)] @ J.T
            for pid, i in problem.unknown_index.items():
                points[pid] = (values.atPoint3(L(i)), marginal[L(i)])
            if model is not None:
                camera_covariance = np.zeros((len(obs.camera.params),) * 2)
                camera_covariance[np.ix_(model.free, model.free)] = marginal[K(0)]
        except RuntimeError as e:
            raise DegenerateGeometryError(f"the calibration is not determined by the data "
                                          f"(singular information matrix: {first_line(e)})"
                                          ) from None
    else:
        for pid, i in problem.unknown_index.items():
            points[pid] = (values.atPoint3(L(i)), np.full((3, 3), np.nan))
    mirrors = [values.atOrientedPlane3(M(j)) if problem.used[j] else None
               for j in range(len(obs.images))]
    if camera_covariance is not None:
        sd = np.sqrt(np.diag(camera_covariance)[model.free])
        theta = np.asarray(problem.camera.params)[model.free]
        weak = [f"{n} ({v:.4g} +- {s:.2g})" for n, v, s in zip(model.names, theta, sd,
                                                                strict=True)
                if n in ("f", "fx", "fy", "cx", "cy") and s > 0.05 * abs(v)]
        if weak:
            warnings.append("the views barely determine the intrinsics " + ", ".join(weak)
                            + ": tilt the mirror more, use more poses or points, or fix them")
    quality = None
    if not init_only:
        quality = _assess(problem, values, covariance, sigma_hat, dof, stated, notes,
                          outliers, repeats, flat.size)
        if model is None:
            _focal_check(problem, values, quality)
    return CalibrationResult(
        cam_from_base=pose, covariance=covariance, initial=init.cam_from_base,
        mirrors=mirrors, used=list(problem.used), points=points, outliers=outliers,
        warnings=warnings, reprojection_rms_px=rms, reprojection_mean_px=mean,
        pixel_sigma_estimated=sigma_hat,
        iterations=int(iterations), seconds=time.perf_counter() - start,
        diagnostics={"seconds_initializer": t_init,
                     "seconds_refinement": time.perf_counter() - start - t_init,
                     "initializer": {k: v for k, v in init.diagnostics.items()
                                     if k != "per_image_residual_px"}
                     | {"hypotheses": 1 + len(init.alternatives), "hypothesis_chosen": chosen}},
        camera=problem.camera if model is not None and not init_only else None,
        camera_covariance=camera_covariance,
        refined_parameters=list(model.names) if model is not None and not init_only else [],
        quality=quality, pixel_sigma_used=problem.pixel_sigma,
        pixel_sigma_robust=notes.robust)


def _focal_check(problem: Problem, values: gtsam.Values, quality: Quality) -> None:
    """Do the data agree with the given focal length? One Gauss-Newton step with the focal
    length(s) free from the solution: the Wald statistic of the step against its marginal
    covariance, tested at the 1e-4 tail of chi-square with as many dof."""
    if problem.unknown_index:  # free intrinsics are not combined with unknown points
        return
    model = IntrinsicsModel(problem.camera, ("focal",))
    problem.intrinsics = model
    try:
        trial = gtsam.Values(values)
        trial.insert(K(0), model.initial())
        delta, covariances = build_batched(problem, None).gauss_newton(trial, [K(0)])
        step, cov = delta.at(K(0)), covariances[K(0)]
        wald = float(step @ np.linalg.solve(cov, step))
    except (RuntimeError, np.linalg.LinAlgError):
        return  # the focal length is not determined by these data: nothing to test
    finally:
        problem.intrinsics = None
    if wald > chi2_upper(model.dim):
        want = ", ".join(f"{n} {v:.5g} +- {3 * s:.2g}" for n, v, s in zip(
            model.names, model.initial() + step, np.sqrt(np.diag(cov)), strict=True))
        given = ", ".join(f"{v:.5g}" for v in model.initial())
        quality.suspect(f"the given intrinsics do not fit these images: the data want the "
                        f"focal length {given} px at {want} (3-sigma; Wald {wald:.0f} above "
                        f"{chi2_upper(model.dim):.0f}); wrong intrinsics or a missing "
                        "distortion term bias the extrinsic: refine them (refine_intrinsics, "
                        "with a model that has distortion)")


def _assess(problem: Problem, values: gtsam.Values, covariance: FloatArray | None,
            sigma_hat: float, dof: int, stated: float | None, notes: _SigmaNotes,
            outliers: list[tuple[str, str]], repeats: dict[int, int], inliers: int
            ) -> Quality:
    """The verdict (:mod:`~mirror_factors.calibration.quality`) on a finished calibration."""
    q = Quality()
    obs = problem.obs
    if stated is not None and not notes.replaced and dof > 0 and np.isfinite(sigma_hat):
        chi2 = dof * (sigma_hat / problem.pixel_sigma) ** 2
        if chi2 > chi2_upper(dof):
            q.suspect(f"the residuals ({sigma_hat:.3g} px a posteriori) do not fit the pixel "
                      f"sigma {problem.pixel_sigma:g} px (chi-square {chi2:.0f} over {dof} "
                      f"dof, above its 1e-4 tail {chi2_upper(dof):.0f}): mislabelled points, "
                      "wrong intrinsics or an understated sigma")
    if notes.replaced:
        q.suspect(f"the stated pixel sigma {stated:g} px is well below the residuals' "
                  f"{notes.robust:.3g} px (replaced by it)")
    if stated is None and np.isfinite(sigma_hat) and sigma_hat > MAX_AUTO_SIGMA_PX:
        q.suspect(f"the residuals need a pixel sigma of {sigma_hat:.3g} px, more than any "
                  f"point detector's error ({MAX_AUTO_SIGMA_PX:g} px): mislabelled points or "
                  "wrong intrinsics")
    total = _observation_count(obs, repeats)
    if total and len(outliers) > MAX_OUTLIER_FRACTION * total:
        q.suspect(f"{len(outliers)} of {total} observations are outliers (over "
                  f"{100 * MAX_OUTLIER_FRACTION:.0f} %)")
    outside, inliers_total = _outside_the_image(problem, margin=3.0 * problem.pixel_sigma + 1.0)
    if outside >= 3 and outside > 0.01 * inliers_total:
        cam = obs.camera
        q.suspect(f"{outside} of {inliers_total} inlier observations lie outside the camera's "
                  f"{cam.width}x{cam.height} image: a camera file for another resolution "
                  "(scale its intrinsics to the images') or pixels in another unit")
    images = len(obs.images) - len(repeats)
    left_out = images - sum(problem.used)
    if images and left_out > MAX_DROPPED_FRACTION * images:
        q.suspect(f"{left_out} of {images} images were left out (over "
                  f"{100 * MAX_DROPPED_FRACTION:.0f} %)")
    if sum(problem.used) < MIN_IMAGES:
        q.suspect(f"only {sum(problem.used)} usable mirror poses: the problem is too "
                  "nonlinear for the covariance to hold (use 10 or more)")
    if covariance is not None:
        used = [j for j in range(len(obs.images)) if problem.used[j]]
        planes = [normal_distance_from_plane(values.atOrientedPlane3(M(j))) for j in used]
        known = np.array([p for p in obs.points_in_base.values() if p is not None])
        q.weak = weak_directions(covariance, values.atPose3(X(0)),
                                 np.array([n for n, _ in planes]),
                                 np.array([d for _, d in planes]), known)
    return q


def _observation_count(obs: ObservationSet, repeats: dict[int, int]) -> int:
    """Observations of the images that are not repeats (the outlier fractions' base)."""
    return sum(len(img.point_ids) for j, img in enumerate(obs.images) if j not in repeats)


def _outside_the_image(problem: Problem, margin: float) -> tuple[int, int]:
    """Active observations of used images more than ``margin`` px outside the camera's
    image (no detector finds a point there), and the count of all active ones."""
    images = problem.obs.images
    if not images:
        return 0, 0
    px = np.concatenate([img.pixels.reshape(-1, 2) for img in images])
    keep = np.concatenate(problem.active) & np.repeat(
        np.asarray(problem.used, dtype=bool), [len(img.point_ids) for img in images])
    inside = problem.obs.camera.in_image(px[keep], margin)
    return int(np.count_nonzero(~inside)), len(inside)
