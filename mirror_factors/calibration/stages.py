"""The stages of :func:`~mirror_factors.calibration.pipeline.calibrate`, each a function from
the previous stage's frozen record to its own.

``start`` (:class:`Start`: the analytical solution, its hypotheses, repeats set aside) ->
``choose_start`` (with few images, the hypothesis of least robust cost) -> ``place_points``
(unknown points triangulated) -> ``robust_fit`` (:class:`RobustFit`: robust LM, the pixel
sigma settled, the outlier gate fitted, suspicious mirrors refitted) -> ``inliers``
(:class:`Inliers`: the outlier test, re-admissions, weak images dropped) -> ``final_fit``
(:class:`Fit`: plain LM on the inliers) -> ``uncertainty`` (:class:`Uncertainty`: the a
posteriori sigma and the marginal covariances at the sigma used). Each record keeps the
notes (warnings) of its stage. The values and the problem a stage is given are never
changed: it returns new ones.

Keys: ``X(0)`` cam_from_base, ``M(j)`` the mirror of input image j, ``L(i)`` unknown point i,
``K(0)`` the free intrinsics (:mod:`mirror_factors.calibration.problem`).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace

import gtsam
import numpy as np
from gtsam.symbol_shorthand import K, L, M, X
from numpy.typing import NDArray

from initializers import AnalyticSolution, analytic_solution
from initializers.analytic import SIGMA_UNDERSTATED
from initializers.labels import relabelled
from mirror_factors.calibration import _robust
from mirror_factors.calibration.problem import Problem, build_batched, image_residuals, restrict
from mirror_factors.calibration.quality import (
    FEW_PX,
    SigmaRecord,
    observation_count,
    spread_threshold,
)
from mirror_factors.calibration.reconstruction import mirror_rays_in_base, triangulate
from mirror_factors.calibration.statistics import OUTLIER_TAIL, OutlierGate, chi2_upper
from mirror_factors.core.batch import BatchedGraph
from mirror_factors.core.geometry import pose_error, tangent_to_camera_frame
from mirror_factors.core.information import mean_normal, tangent_basis
from mirror_factors.core.intrinsics import IntrinsicsModel, projection_spread
from mirror_factors.core.kernels import VectorKernel
from mirror_factors.core.observations import ObservationSet
from mirror_factors.core.optimize import OptimizerResult, default_params, levenberg_marquardt
from mirror_factors.core.repeats import AUTO_REPEAT_SIGMA, repeated_images
from mirror_factors.core.slam import initial_mirror
from mirror_factors.errors import DegenerateGeometryError, InputError, first_line

FloatArray = NDArray[np.float64]
Progress = Callable[[str], object] | None
HYPOTHESIS_IMAGES = 20  # below this many usable images, several starts are tried
MISFIT_PX = 50.0  # a start's median residual beyond this is a model that does not fit


def solve(batched: BatchedGraph, values: gtsam.Values, relative_tol: float,
          progress: Progress = None, stage: str = "", required: bool = True
          ) -> OptimizerResult:
    """Levenberg-Marquardt (the one way every stage runs it); an indeterminate system is a
    :class:`DegenerateGeometryError` where the result is ``required``. ``progress`` gets a
    line per iteration (``stage``: what is being solved)."""
    hook = None if progress is None else (
        lambda k, e: progress(f"{stage}: iteration {k}, cost {e:.6g}"))
    result = levenberg_marquardt(batched.graph, values,
                                 default_params(relative_tol=relative_tol), batched=batched,
                                 on_iteration=hook)
    if required and not result.succeeded:
        raise DegenerateGeometryError("the calibration is not determined by the data ("
                                      f"{result.message})")
    return result


@dataclass(frozen=True)
class Start:
    """The analytical solution as the start: ``problem`` (the initializer's images used,
    repeats excluded, the reason of each image left out), ``values`` (``X(0)``, the mirrors
    and, once placed, the unknown points), the ``solution`` (its mirrors are in ``values``),
    ``repeats`` (image -> the earlier image it repeats), ``hypothesis`` (0: the analytical
    solution, k: the k-th of the alternatives that gave a start), ``notes`` (points not
    reconstructed), ``seconds`` (the analytical solution's)."""

    problem: Problem
    values: gtsam.Values
    solution: AnalyticSolution
    repeats: Mapping[int, int]
    seconds: float
    hypothesis: int = 0
    notes: tuple[str, ...] = ()


def start(obs: ObservationSet, seed: int) -> Start:
    """The analytical solution on the images that do not repeat an earlier mirror pose."""
    begin = time.perf_counter()
    repeat_sigma = obs.pixel_sigma if obs.pixel_sigma is not None else AUTO_REPEAT_SIGMA
    repeats = repeated_images(obs, repeat_sigma)
    init = _analytic_without_repeats(obs, repeats, seed, 0.5 * repeat_sigma)
    obs = relabelled(obs, init.labels)  # a symmetric target's labels as the geometry chose
    seconds = time.perf_counter() - begin
    not_used = {}
    for j, img in enumerate(obs.images):
        if j in repeats:
            not_used[j] = f"repeats the mirror pose of image '{obs.images[repeats[j]].name}'"
        elif init.mirrors[j] is None:
            not_used[j] = init.diagnostics.rejected.get(img.name, "rejected by the initializer")
    problem = replace(Problem.of(obs, used=[m is not None for m in init.mirrors]),
                      excluded=frozenset(repeats), not_used=not_used)
    values = gtsam.Values()
    values.insert(X(0), init.cam_from_base)
    for j, plane in enumerate(init.mirrors):
        if plane is not None:
            values.insert(M(j), plane)
    return Start(problem, values, replace(init, mirrors=[]), repeats, seconds)


def _analytic_without_repeats(obs: ObservationSet, repeats: Mapping[int, int], seed: int,
                              tolerance: float) -> AnalyticSolution:
    """The analytical solution on the images that do not repeat an earlier mirror pose
    (their pixels within ``tolerance`` px RMS), mirrors mapped back to every input image (None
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
            f"an earlier mirror pose (their pixels within {tolerance:.3g} px RMS of it)") from None
    mirrors: list[gtsam.OrientedPlane3 | None] = [None] * len(obs.images)
    for k, j in enumerate(keep):
        mirrors[j] = init.mirrors[k]
    return replace(init, mirrors=mirrors)


def hypothesis_values(problem: Problem, pose: gtsam.Pose3) -> gtsam.Values | None:
    """Values from another cam_from_base hypothesis: every used image's mirror refitted to
    it in closed form (None where one cannot be)."""
    obs = problem.obs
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
            return None
        v.insert(M(j), plane)
    return v


def choose_start(s: Start, robust: str, any_count: bool = False) -> Start:
    """With few images the cost can have several minima: from the analytical solution and
    from each alternative hypothesis (other clusters' poses, every mirror refitted in closed
    form), a robust LM; the values of the lowest cost and which hypothesis gave them.
    Unchanged with unknown points, no alternative, or (unless ``any_count``) 20 usable
    images or more."""
    problem = s.problem
    if (not s.solution.alternatives or problem.obs.unknown_ids
            or (sum(problem.used) >= HYPOTHESIS_IMAGES and not any_count)):
        return s
    starts = [s.values] + [v for pose in s.solution.alternatives
                           if (v := hypothesis_values(problem, pose)) is not None]
    if len(starts) == 1:
        return s
    kernel = _robust.robust_kernel(robust if robust != "none" else "auto")
    best, best_error, chosen = s.values, np.inf, 0
    for k, v in enumerate(starts):
        r = solve(build_batched(problem, kernel), v, 1e-6, required=False)
        if r.succeeded and r.error < best_error * (1 - 1e-9):
            best, best_error, chosen = r.values, r.error, k
    return replace(s, values=best, hypothesis=chosen)


def place_points(s: Start) -> Start:
    """Triangulate every unknown point (Appendix 2); those that cannot be placed are left
    out of the problem, with a note."""
    problem, obs = s.problem, s.problem.obs
    if not problem.unknown_index:
        return s
    values = gtsam.Values(s.values)
    pose = values.atPose3(X(0))
    rays: dict[str, tuple[list[FloatArray], list[FloatArray]]] = {
        pid: ([], []) for pid in problem.unknown_index}
    for j, img in enumerate(obs.images):
        rows = problem.unknown_rows(j) if problem.used[j] else []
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
    index, notes = dict(problem.unknown_index), list(s.notes)
    for pid in list(index):
        origins, dirs = rays[pid]
        p, reason = triangulate(np.array(origins).reshape(-1, 3),
                                np.array(dirs).reshape(-1, 3), min_baseline=1e-3 * scale)
        if p is None:
            notes.append(f"point '{pid}' not reconstructed: {reason}")
            del index[pid]
        else:
            values.insert(L(index[pid]), p)
    return replace(s, problem=replace(problem, unknown_index=index), values=values,
                   notes=tuple(notes))


def with_intrinsics(s: Start, model: IntrinsicsModel | None) -> Start:
    """The start with the free intrinsics ``K(0)`` (None: the camera held)."""
    if model is None:
        return s
    values = gtsam.Values(s.values)
    values.insert(K(0), model.initial())
    return replace(s, problem=replace(s.problem, intrinsics=model), values=values)


def updated_camera(problem: Problem, values: gtsam.Values) -> Problem:
    """The problem with the intrinsics in ``values`` as its camera (unchanged when held)."""
    if problem.intrinsics is None:
        return problem
    theta = values.atVector(K(0))
    try:
        return problem.with_camera(problem.intrinsics.camera_at(theta))
    except InputError as e:
        raise DegenerateGeometryError(f"the refined intrinsics are not a valid camera ({e}): "
                                      "the views do not determine them") from None


@dataclass(frozen=True)
class RobustFit:
    """After the robust stage: ``problem`` at the settled pixel sigma, ``values``, LM
    ``iterations``, the residuals' ``robust_sigma`` (None: too few), whether it
    ``replaced`` a stated sigma far below it, the outlier ``gate`` fitted to the
    residuals (:class:`~mirror_factors.calibration.statistics.OutlierGate`; None without a
    robust stage) and those ``residuals`` (per image, as
    :func:`~mirror_factors.calibration.problem.image_residuals` at ``values``; None without
    a robust stage)."""

    problem: Problem
    values: gtsam.Values
    iterations: int = 0
    robust_sigma: float | None = None
    replaced: bool = False
    gate: OutlierGate | None = None
    residuals: list[FloatArray] | None = None


def robust_fit(s: Start, kernel: VectorKernel | None, progress: Progress = None) -> RobustFit:
    """Robust LM; the pixel sigma settled from the residuals where it is "auto" or where
    the stated one is far too small; the outlier gate fitted to the residuals; then the
    mirrors of images with a residual beyond it refitted (the gate fitted again if any
    changed). With no kernel (``robust="none"``), the start unchanged."""
    problem, values = s.problem, s.values
    if kernel is None:
        return RobustFit(problem, values)
    stated = problem.obs.pixel_sigma
    iterations, robust, replaced = 0, None, False
    for _ in range(8):  # from a sigma far too small the estimate grows over a few rounds
        graph, built = build_batched(problem, kernel), problem
        step = solve(graph, values, 1e-4, progress, "robust stage", required=False)
        if not step.succeeded:
            raise _robust_stage_failed(problem, values, step.message)
        values, iterations = step.values, iterations + step.iterations
        problem = updated_camera(problem, values)
        residuals = image_residuals(problem, values)
        robust = _robust.robust_sigma(problem, values, residuals)
        if robust is None:
            break
        if stated is not None and robust <= SIGMA_UNDERSTATED * stated:
            break  # the stated sigma is plausible: keep it
        if abs(robust / problem.pixel_sigma - 1.0) < 0.1:
            break
        problem, replaced = replace(problem, pixel_sigma=robust), stated is not None
    stated_kept = stated is not None and not replaced
    gate = _robust.outlier_gate(problem, values, stated_kept, residuals)
    problem, values, changed = _robust.refit_mirrors(problem, values, kernel, gate.gate,
                                                     residuals)
    if changed:
        # images given a mirror have factors to add; after 8 rounds without agreement the
        # sigma is newer than the graph's
        if problem.used != built.used or problem.pixel_sigma != built.pixel_sigma:
            graph = build_batched(problem, kernel)
        step = solve(graph, values, 1e-4)
        values, iterations = step.values, iterations + step.iterations
        problem = updated_camera(problem, values)
        residuals = image_residuals(problem, values)
        gate = _robust.outlier_gate(problem, values, stated_kept, residuals)
    return RobustFit(problem, values, iterations, robust, replaced, gate, residuals)


def _robust_stage_failed(problem: Problem, values: gtsam.Values, message: str
                         ) -> DegenerateGeometryError:
    """The refusal when the robust stage cannot step from ``values``: residuals there that
    are gross (median beyond ``MISFIT_PX``) are a model that does not fit (every observation
    weighted down to nothing by the kernel), not weak geometry."""
    err = np.concatenate([r[~np.isnan(r)] for r in image_residuals(problem, values)])
    median = float(np.median(err)) if err.size else 0.0
    if median > MISFIT_PX:
        found = ("most reproject behind the camera or the mirror" if np.isinf(median)
                 else f"their median residual is {median:.3g} px")
        return DegenerateGeometryError(
            f"the model does not fit these data: where the robust stage stalled, of the "
            f"{err.size} observations {found}, and it weights them all down to nothing (wrong "
            "intrinsics, units or pixel coordinates?)")
    return DegenerateGeometryError(f"the calibration is not determined by the data ({message})")


@dataclass(frozen=True)
class Inliers:
    """After the outlier test: ``problem`` (its masks without the outliers, the images
    dropped), ``values`` without their mirrors, the ``outliers`` (image name, point id),
    the robust fit it came from and ``notes`` (each image dropped and why)."""

    problem: Problem
    values: gtsam.Values
    outliers: tuple[tuple[str, str], ...]
    fit: RobustFit
    notes: tuple[str, ...] = ()


def inliers(fit: RobustFit, repeats: Mapping[int, int], tested: bool,
            progress: Progress = None) -> Inliers:
    """The outlier test at the robust fit's gate, the flagged observations of
    images that fit whole given back, the images that cannot be trusted dropped; a
    :class:`DegenerateGeometryError` when fewer than 3 images are left. ``tested`` False
    (no robust stage): every observation kept."""
    if not tested:
        return Inliers(fit.problem, fit.values, (), fit)
    if progress is not None:
        progress("outlier test")
    gate = fit.gate.gate
    problem, flagged = _robust.reject_outliers(fit.problem, fit.values, gate, fit.residuals)
    problem, outliers = _robust.reinstate(problem, fit.values, flagged, gate)
    problem, notes = _robust.drop_weak_images(problem, fit.values, outliers)
    if sum(problem.used) < 3:  # the fewest mirror poses that fix cam_from_base
        raise DegenerateGeometryError(
            f"only {sum(problem.used)} image(s) left after the outlier test "
            f"({len(outliers)} of {observation_count(problem, repeats)} observations "
            f"rejected beyond {gate:.3g} px): the model does not fit these data "
            "(wrong intrinsics, units or pixel coordinates?)")
    return Inliers(problem, restrict(fit.values, problem), tuple(outliers), fit, tuple(notes))


@dataclass(frozen=True)
class Fit:
    """The maximum-likelihood fit on the inliers: ``problem`` (refined camera), ``result``
    (its :class:`~mirror_factors.core.optimize.OptimizerResult`), the ``graph`` it was
    solved on (for the covariance; None once that is made), its pixel ``sigma`` and the LM
    ``iterations`` of every stage."""

    problem: Problem
    result: OptimizerResult
    graph: BatchedGraph | None
    sigma: float
    iterations: int


def final_fit(inl: Inliers, progress: Progress = None) -> Fit:
    """Plain-Gaussian Levenberg-Marquardt on the inliers."""
    graph = build_batched(inl.problem, None)
    step = solve(graph, inl.values, 1e-8, progress, "maximum likelihood")
    if progress is not None:
        progress("covariance and self-check")
    return Fit(updated_camera(inl.problem, step.values), step, graph, inl.problem.pixel_sigma,
               inl.fit.iterations + step.iterations)


@dataclass(frozen=True)
class IntrinsicsHold:
    """How well the refined camera is determined over the whole image, by the covariance
    reported: every requested term free at the estimate, the held ones too (their values are
    the input's, not known). ``spread`` the largest 3-sigma (px) of the whole-image
    projection (:func:`~mirror_factors.core.intrinsics.projection_spread`; inf where that
    information is singular), ``deviation`` (px) how far the camera written moves the input
    camera's rays, ``threshold`` the spread allowed (px), ``marginals`` that model's
    covariances of :func:`_wanted` (at the fit's sigma, unscaled; None where singular) and
    the ``notes`` (what was held and why)."""

    spread: float
    deviation: float
    threshold: float
    marginals: Mapping[int, FloatArray] | None
    notes: tuple[str, ...] = ()


def a_posteriori_sigma(fit: Fit) -> float:
    """The fit's a posteriori pixel sigma: its chi-square over its degrees of freedom (NaN
    without any)."""
    dof = fit.problem.residual_dof(fit.result.values)
    return fit.sigma * float(np.sqrt(2.0 * fit.result.error / dof)) if dof > 0 else np.nan


def _covariance_sigma(fit: Fit) -> float:
    """The sigma the covariance is given at: the a posteriori one for "auto" (NaN without
    degrees of freedom), else the sigma in use."""
    if fit.problem.obs.pixel_sigma is not None:
        return fit.problem.pixel_sigma
    return a_posteriori_sigma(fit)


def _wanted(problem: Problem) -> list[int]:
    """The keys whose marginal covariances are reported: cam_from_base, the unknown points
    and the free intrinsics."""
    return [X(0), *(L(i) for i in problem.unknown_index.values()),
            *([K(0)] if problem.intrinsics is not None else [])]


def _reported_camera(fit: Fit, free_graph: BatchedGraph
                     ) -> tuple[Mapping[int, FloatArray] | None, float, float]:
    """The covariance reported for the fit's camera: the marginals (:func:`_wanted`, at the
    fit's sigma) with every requested intrinsic free at the fit's estimate (``free_graph``:
    the graph of that model), and at the covariance's sigma the camera's whole-image 3-sigma
    and its deviation from the input camera (px); (None, inf, deviation) where singular."""
    model, values = fit.problem.intrinsics, fit.result.values
    free = IntrinsicsModel(model.camera, model.groups)
    theta = model.params(values.atVector(K(0)))[free.free]
    if model.held:
        values = gtsam.Values(values)
        values.erase(K(0))
        values.insert(K(0), theta)
    try:
        marginals = free_graph.marginal_covariances(values, _wanted(fit.problem))
    except RuntimeError:
        marginals = None
    sigma = _covariance_sigma(fit)
    if not np.isfinite(sigma):  # no degrees of freedom: the covariance keeps the sigma used
        sigma = fit.problem.pixel_sigma
    cov = (np.zeros((free.dim, free.dim)) if marginals is None
           else marginals[K(0)] * (sigma / fit.sigma) ** 2)
    spread, deviation = projection_spread(free, theta, cov, fit.problem.obs.camera)
    return marginals, (float("inf") if marginals is None else spread), deviation


def _held_fit(fit: Fit, model: IntrinsicsModel) -> Fit | None:
    """The final fit again with the free intrinsics of ``model`` (more terms held at their
    input values), the better of two starts: ``fit``'s values, and those with every free
    distortion term back at its input value too (an overfitted set of terms need not lead
    to the held optimum); None where neither converges to a valid camera."""
    old = fit.problem.intrinsics
    current = old.params(fit.result.values.atVector(K(0)))
    given = np.asarray(model.camera.params, dtype=float)
    extra = np.asarray(model.camera.colmap.extra_params_idxs(), dtype=np.intp)
    reset = current.copy()
    reset[extra] = given[extra]
    best = None
    for params in (current, reset):
        theta = params[model.free]
        values = gtsam.Values(fit.result.values)
        values.erase(K(0))
        values.insert(K(0), theta)
        try:
            problem = replace(fit.problem, intrinsics=model).with_camera(model.camera_at(theta))
            graph = build_batched(problem, None)
            step = solve(graph, values, 1e-8, required=False)
            if not step.succeeded:
                continue
            problem = updated_camera(problem, step.values)
        except (InputError, DegenerateGeometryError):
            continue
        if best is None or step.error < best.result.error:
            best = Fit(problem, step, graph, fit.sigma, fit.iterations + step.iterations)
    return best


def _free_graph(fit: Fit) -> BatchedGraph:
    """The graph of ``fit``'s problem with every requested intrinsic free (its own where
    none is held)."""
    model = fit.problem.intrinsics
    if not model.held:
        return fit.graph
    return build_batched(replace(fit.problem, intrinsics=IntrinsicsModel(model.camera,
                                                                         model.groups)), None)


def _camera_record(fit: Fit, free_graph: BatchedGraph) -> IntrinsicsHold:
    """:class:`IntrinsicsHold` of the fit's camera as it is (no term held here)."""
    marginals, spread, deviation = _reported_camera(fit, free_graph)
    return IntrinsicsHold(spread, deviation, spread_threshold(fit.problem.obs.camera),
                          marginals)


def determine_intrinsics(fit: Fit, progress: Progress = None
                         ) -> tuple[Fit, IntrinsicsHold | None]:
    """Refine only what the views determine. While the camera's projection over the whole
    image is uncertain beyond :func:`~mirror_factors.calibration.quality.spread_threshold`
    (3-sigma, by the covariance reported: :class:`IntrinsicsHold`) and the camera moves the
    input camera's rays by more than :data:`~mirror_factors.calibration.quality.FEW_PX`,
    hold its highest-order free distortion term at the input value, as long as the holds
    together do not make the fit significantly worse (the likelihood ratio at the
    covariance's sigma within the 1e-3 tail of chi-square with as many dof as terms held:
    else the data want that term and it stays free). The verdict judges the camera by the
    same record. Returns the fit of the camera to write and the record (None: intrinsics
    held)."""
    model = fit.problem.intrinsics
    if model is None:
        return fit, None
    free_graph = _free_graph(fit)
    threshold = spread_threshold(fit.problem.obs.camera)
    marginals, spread, deviation = _reported_camera(fit, free_graph)
    spread_free, best, held, chi2, kept = spread, fit, (), 0.0, None
    sigma = _covariance_sigma(fit)
    weight = (fit.sigma / sigma) ** 2
    while np.isfinite(sigma) and spread > threshold and deviation > FEW_PX:
        current = best.problem.intrinsics
        names = current.distortion_names()
        if not names or current.dim <= 1:
            break
        if progress is not None:
            progress(f"intrinsics: holding {names[0]} at its input value")
        trial = _held_fit(best, current.holding([names[0]]))
        if trial is None:
            break
        statistic = 2.0 * weight * max(trial.result.error - fit.result.error, 0.0)
        if statistic > chi2_upper(len(held) + 1, OUTLIER_TAIL):
            kept = names[0]
            break
        best, held, chi2 = trial, (*held, names[0]), statistic
        marginals, spread, deviation = _reported_camera(best, free_graph)
    notes = []
    if held:
        free = (f"uncertain to {spread_free:.3g} px 3-sigma" if np.isfinite(spread_free)
                else "not determined (singular information)")
        now = (f"{spread:.3g} px 3-sigma over the whole image, {deviation:.3g} px from the "
               "input camera" if np.isfinite(spread) else
               "not determined even in their effect (singular information)")
        notes.append(
            f"intrinsics held at their input values: {', '.join(held)} (refined, the "
            f"camera's projection over the whole image was {free}, above the "
            f"{threshold:.3g} px allowed, and holding them does not worsen the fit: "
            f"likelihood ratio {chi2:.3g} within the 1e-3 tail "
            f"{chi2_upper(len(held), OUTLIER_TAIL):.3g}); with their uncertainty kept in the "
            f"covariance, the camera written is {now}")
    if kept is not None:
        notes.append(f"intrinsics: {kept} stays free: the data reject its input value "
                     "(holding it worsens the fit beyond the 1e-3 tail)")
    return best, IntrinsicsHold(spread, deviation, threshold, marginals, tuple(notes))


SPLIT_HALF_IMAGES = 8  # the fewest usable images for the split-half check


@dataclass(frozen=True)
class SplitHalf:
    """The split-half check: the used images split in two by the direction their mirror is
    tilted (azimuth about the mean normal: each half a different geometry), each half
    refitted from the full solution; ``chi2`` is the difference of the halves'
    cam_from_base against the sum of their covariances (6 dof, at the covariance's sigma),
    ``images`` the halves' sizes."""

    chi2: float
    images: tuple[int, int]


def split_half(fit: Fit) -> SplitHalf | None:
    """Calibrate two disjoint halves of the used images, warm-started from ``fit``, and
    compare them: a difference beyond their covariances means model error (lens model,
    labelling, a non-flat mirror) that a chi-square at an estimated sigma cannot see. None
    with fewer than :data:`SPLIT_HALF_IMAGES` used images, unknown points or refined
    intrinsics, or where a half is not determined."""
    problem, values = fit.problem, fit.result.values
    used = [j for j in range(len(problem.used)) if problem.used[j]]
    if (len(used) < SPLIT_HALF_IMAGES or problem.unknown_index
            or problem.intrinsics is not None):
        return None
    sigma = _covariance_sigma(fit)
    if not np.isfinite(sigma):
        return None
    normals = np.array([values.atOrientedPlane3(M(j)).normal().point3() for j in used])
    u, w = tangent_basis(mean_normal(normals))
    azimuth = np.arctan2(normals @ w, normals @ u)
    order = [used[k] for k in np.argsort(azimuth)]
    halves = (order[: len(order) // 2], order[len(order) // 2:])
    poses, covariances = [], []
    for half in halves:
        p = replace(problem, used=tuple(j in half for j in range(len(problem.used))))
        graph = build_batched(p, None)
        step = solve(graph, restrict(values, p), 1e-8, required=False)
        if not step.succeeded:
            return None
        try:
            cov = graph.marginal_covariances(step.values, [X(0)])[X(0)]
        except RuntimeError:
            return None
        pose = step.values.atPose3(X(0))
        J = tangent_to_camera_frame(pose)
        poses.append(pose)
        covariances.append((sigma / fit.sigma) ** 2 * J @ cov @ J.T)
    d = pose_error(poses[0], poses[1])
    try:
        chi2 = float(d @ np.linalg.solve(covariances[0] + covariances[1], d))
    except np.linalg.LinAlgError:
        return None
    return SplitHalf(chi2, (len(halves[0]), len(halves[1])))


@dataclass(frozen=True)
class Uncertainty:
    """The covariances at the pixel sigma used: ``sigmas``, ``problem`` (at that sigma),
    ``covariance`` (6, 6) of cam_from_base in the camera frame (rad, the points' unit),
    ``points`` (id -> (3, 3)), ``camera`` (P, P) over the camera's parameters (0 where not
    refined; held terms keep their uncertainty, inf where singular; None unless refined),
    ``notes`` about the sigma and the intrinsics."""

    sigmas: SigmaRecord
    problem: Problem
    covariance: FloatArray
    points: dict[str, FloatArray]
    camera: FloatArray | None
    notes: tuple[str, ...] = ()


def uncertainty(fit: Fit, inl: Inliers, hold: IntrinsicsHold | None = None) -> Uncertainty:
    """The a posteriori sigma, the sigma for the covariance ("auto": the a posteriori one),
    and the marginal covariances at it; a :class:`DegenerateGeometryError` for a singular
    information matrix. With refined intrinsics, the covariance of every requested term
    free at the estimate, held ones too (``hold``: :func:`determine_intrinsics`' record,
    which holds it; made here where not given)."""
    problem, values = fit.problem, fit.result.values
    stated, robust = problem.obs.pixel_sigma, inl.fit
    notes = []
    dof = problem.residual_dof(values)
    sigma_hat = a_posteriori_sigma(fit)
    if dof > 0:
        if stated is None:
            problem = replace(problem, pixel_sigma=sigma_hat)
        elif robust.replaced:
            notes.append(f"the stated pixel sigma {stated:g} px is well below the residuals' "
                         f"{robust.robust_sigma:.3g} px: the outlier test and the covariance "
                         f"use {problem.pixel_sigma:.3g} px")
        elif sigma_hat < 0.5 * stated:
            notes.append(f"the residuals suggest a pixel sigma of {sigma_hat:.3g} px, below "
                         f"the stated {stated:g} px: the covariance is conservative")
    sigmas = SigmaRecord(stated, robust.robust_sigma, robust.replaced, problem.pixel_sigma,
                         sigma_hat, dof, fit.sigma, robust.gate)
    model = problem.intrinsics
    # every factor has the one pixel sigma: the covariance scales with its square
    scale = (problem.pixel_sigma / fit.sigma) ** 2
    marginal, singular = None, False
    if model is not None:
        if hold is None:
            hold = _camera_record(fit, _free_graph(fit))
        if hold.marginals is not None:
            # the held terms' values are the input's, not known: the covariance is that of
            # every requested term free, at the held estimate, so it keeps what they do to
            # the pose
            marginal = {k: scale * c for k, c in hold.marginals.items()}
            model = IntrinsicsModel(model.camera, model.groups)
        elif model.held:  # not even their effect is determined: said by the verdict
            singular = True
    try:
        if marginal is None:
            marginal = {k: scale * c for k, c in fit.graph.marginal_covariances(
                values, _wanted(problem)).items()}
    except RuntimeError as e:
        raise DegenerateGeometryError(f"the calibration is not determined by the data "
                                      f"(singular information matrix: {first_line(e)})"
                                      ) from None
    J = tangent_to_camera_frame(values.atPose3(X(0)))
    covariance = J @ marginal[X(0)] @ J.T
    points = {pid: marginal[L(i)] for pid, i in problem.unknown_index.items()}
    camera = None
    if model is not None:
        camera = np.zeros((len(problem.obs.camera.params),) * 2)
        camera[np.ix_(model.free, model.free)] = marginal[K(0)]
        if singular:  # the held terms: undetermined even in their effect on the rest
            held = [i for i, n in enumerate(str(problem.obs.camera.params_info).split(", "))
                    if n in model.held]
            camera[held, held] = np.inf
        notes += _weak_intrinsics(problem, model, camera)
    return Uncertainty(sigmas, problem, covariance, points, camera, tuple(notes))


def _weak_intrinsics(problem: Problem, model: IntrinsicsModel, covariance: FloatArray
                     ) -> list[str]:
    """A warning when a focal length or the principal point is known to worse than 5 %."""
    sd = np.sqrt(np.diag(covariance)[model.free])
    theta = np.asarray(problem.camera.params)[model.free]
    weak = [f"{n} ({v:.4g} +- {s:.2g})" for n, v, s in zip(model.names, theta, sd, strict=True)
            if n in ("f", "fx", "fy", "cx", "cy") and s > 0.05 * abs(v)]
    if not weak:
        return []
    return ["the views barely determine the intrinsics " + ", ".join(weak)
            + ": tilt the mirror more, use more poses or points, or fix them"]
