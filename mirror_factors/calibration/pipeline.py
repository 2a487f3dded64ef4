"""Standalone calibration: analytical start, robust maximum likelihood, honest uncertainty.

1. :func:`initializers.analytic_solution` gives cam_from_base and every mirror (images that
   repeat an earlier mirror pose set aside); with few images, each of its hypotheses is
   tried (with more, where the chosen start ends suspect: the lowest robust cost is kept,
   and the calibration run again from it); unknown points are triangulated from their
   mirror views (Appendix 2);
2. robust stage (``auto`` = Cauchy): Levenberg-Marquardt on the robust cost, GTSAM's
   m-estimator applied to each observation separately (``MirrorImageFactor(point_kernel=)``,
   ``noiseModel.Robust`` for unknown-point factors); the pixel sigma settled;
3. observations beyond the outlier gate fitted to the residuals (a Student-t and gross-error
   mixture; the 99.9 % chi-square gate for images of few points) are outliers, unless their
   image passes it whole after a plain least-squares refit of its mirror; an image of 3
   points left with 2 whose rejected point could as well have been another is dropped; a
   final plain-Gaussian Levenberg-Marquardt runs on the inliers;
   refined distortion terms the views do not determine are held at their given values;
4. the marginal covariance of cam_from_base and of unknown points (the mirrors eliminated
   in bulk: :meth:`~mirror_factors.core.batch.BatchedGraph.marginal_covariances`);
5. the verdict (:func:`~mirror_factors.calibration.quality.assess`).

Each step is a stage of :mod:`~mirror_factors.calibration.stages` with its own record.
Keys: ``X(0)`` cam_from_base, ``M(j)`` the mirror of input image j, ``L(i)`` unknown point i
(:mod:`mirror_factors.calibration.problem`).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import gtsam
import numpy as np
from gtsam.symbol_shorthand import L, M, X
from numpy.typing import NDArray

from initializers import InitializerDiagnostics
from mirror_factors.calibration import _robust, stages
from mirror_factors.calibration.problem import Problem, image_residuals
from mirror_factors.calibration.quality import Quality, SigmaRecord, assess, intrinsics_sensitivity
from mirror_factors.core.cameras import Camera
from mirror_factors.core.intrinsics import IntrinsicsModel, extended_camera
from mirror_factors.core.observations import ObservationSet
from mirror_factors.errors import DegenerateGeometryError, InputError

FloatArray = NDArray[np.float64]
ROBUST_KERNELS = ("auto", "huber", "cauchy", "none")
Progress = stages.Progress


@dataclass(frozen=True)
class Estimate:
    """What the calibration found (base-frame quantities in the points' unit)."""

    cam_from_base: gtsam.Pose3
    """Maps base-frame points into the camera frame: ``p_C = R p_B + t``."""
    initial: gtsam.Pose3
    """The analytical solution's cam_from_base (the start of the refinement)."""
    mirrors: list[gtsam.OrientedPlane3 | None]
    """One mirror per input image, camera frame; None where the image was not used."""
    points: dict[str, FloatArray]
    """Each reconstructed unknown point (3,), base frame."""
    camera: Camera | None
    """The refined intrinsics; None where they were held (the input camera)."""
    camera_given: Camera
    """The intrinsics of the observations."""


@dataclass(frozen=True)
class Uncertainty:
    """The marginal covariances at the pixel sigma used (``Sigmas.used``)."""

    covariance: FloatArray | None
    """(6, 6) of cam_from_base, ``[d_theta (rad); d_t]`` on the left, in the camera frame
    (:func:`~mirror_factors.core.geometry.pose_error`); None for the analytical solution."""
    points: dict[str, FloatArray]
    """(3, 3) per reconstructed point (NaN for the analytical solution)."""
    camera: FloatArray | None
    """(P, P) over the camera's COLMAP parameters: 0 where not refined; terms held for the
    estimate keep their uncertainty (inf where even that is singular); None unless refined."""
    refined_parameters: list[str]
    """The names of the camera parameters that were estimated."""
    held_parameters: list[str] = field(default_factory=list)
    """Distortion terms asked for but held at their input values: free, the camera's
    projection over the whole image was not determined, and holding them did not make the
    fit significantly worse (:func:`~mirror_factors.calibration.stages.determine_intrinsics`)."""


@dataclass(frozen=True)
class DataUse:
    """Which data the fit used and how well it fits them."""

    image_names: list[str]
    """The input images' names, in order."""
    used: list[bool]
    """Per input image: whether its mirror took part in the final fit."""
    outliers: list[tuple[str, str]]
    """(image name, point id) of each observation rejected by the outlier test."""
    reprojection_rms_px: float
    """RMS of the inliers' pixel residual norms."""
    reprojection_mean_px: float
    """Mean of the inliers' pixel residual norms."""
    warnings: list[str]
    """Everything a user should know about the data, one line each."""
    units: str | None
    """The unit of the points (m, cm, mm, in; None: not stated)."""
    repeats: int = 0
    """Images set aside as repeats of an earlier image's mirror pose (counted once)."""


@dataclass(frozen=True)
class Timing:
    """Where the time went."""

    seconds: float
    """The whole calibration."""
    initializer: float
    """The analytical solution."""
    refinement: float
    """Everything after it."""
    iterations: int
    """Levenberg-Marquardt iterations of every stage."""


@dataclass(frozen=True)
class InitializerReport:
    """The analytical solution's diagnostics and the hypothesis kept."""

    diagnostics: InitializerDiagnostics
    """What the analytical solution used and found."""
    hypotheses: int
    """The cam_from_base hypotheses it offered (1 + its alternatives)."""
    hypothesis_chosen: int
    """The start kept (0: the analytical solution)."""


@dataclass(frozen=True)
class CalibrationResult:
    """One calibration: :class:`Estimate`, :class:`Uncertainty`, :class:`DataUse`, the
    pixel sigmas (:class:`~mirror_factors.calibration.quality.SigmaRecord`), the verdict
    (:class:`~mirror_factors.calibration.quality.Quality`), :class:`Timing` and the
    initializer's report. ``cam_from_base`` and ``covariance`` are shortcuts."""

    estimate: Estimate
    """What the calibration found."""
    uncertainty: Uncertainty
    """The covariances."""
    data: DataUse
    """Which data were used, outliers, residuals, warnings."""
    sigmas: SigmaRecord
    """The pixel sigmas: stated, robust, used, a posteriori."""
    quality: Quality | None
    """The verdict (None for the analytical solution alone)."""
    timing: Timing
    """Where the time went."""
    initializer: InitializerReport
    """The analytical solution's diagnostics."""

    @property
    def cam_from_base(self) -> gtsam.Pose3:
        """``estimate.cam_from_base``."""
        return self.estimate.cam_from_base

    @property
    def covariance(self) -> FloatArray | None:
        """``uncertainty.covariance``."""
        return self.uncertainty.covariance


def calibrate(obs: ObservationSet, robust: str = "auto", seed: int = 0,
              refine_intrinsics: Sequence[str] | None = None,
              progress: Progress = None, lens_model: str | None = None) -> CalibrationResult:
    """Calibrate cam_from_base from an observation set (see the module docstring).

    ``robust``: the per-observation kernel of the robust stage (``auto`` = Cauchy, or
    ``huber``, ``cauchy``, ``none``); ``seed`` fixes the initializer's random triplets.
    ``refine_intrinsics``: groups of camera parameters (``focal``, ``principal``,
    ``distortion``) estimated jointly, from the observations' values (None: the set's own
    ``refine_intrinsics``, usually none); the result then holds the refined camera and
    its covariance, and the extrinsic covariance includes the intrinsic uncertainty.
    ``progress`` (a callable taking one line of text) is told the stages and iterations.
    ``lens_model``: a COLMAP model with more terms to calibrate in (``OPENCV`` for a pinhole
    camera whose distortion is to be refined): the camera extended with zeros
    (:func:`~mirror_factors.core.intrinsics.extended_camera`), with a warning.

    The pixel sigma is the set's, or estimated from the residuals where it says "auto"
    (robustly after the robust stage, then the a posteriori one for the covariance); a stated
    sigma well below the residuals' is replaced by their estimate, with a warning. Images
    that repeat an earlier mirror pose are counted once. Every result carries a verdict.
    """
    extended = ()
    if lens_model is not None and lens_model != obs.camera.model:
        extended = (f"the {obs.camera.model} camera is calibrated as {lens_model}, its added "
                    "terms started at zero",)
        obs = replace(obs, camera=extended_camera(obs.camera, lens_model))
    model = _intrinsics_model(obs, robust, refine_intrinsics)
    began = time.perf_counter()
    if progress is not None:
        progress(f"analytical solution ({len(obs.images)} images)")
    first = stages.start(obs, seed)
    chosen = stages.choose_start(first, robust)
    result = _refined(chosen, model, robust, began, extended, progress)
    if result.quality.verdict == "good" or chosen is not first:
        return result
    # a wrong start kept (many images: the hypotheses were not compared): compare them now
    other = stages.choose_start(first, robust, any_count=True)
    if other.hypothesis == 0:
        return result
    note = (f"the analytical solution's start ended suspect; its hypothesis "
            f"{other.hypothesis} of lower robust cost is kept",)
    try:
        return _refined(other, model, robust, began, (*extended, *note), progress)
    except DegenerateGeometryError:
        return result


def _refined(chosen: stages.Start, model: IntrinsicsModel | None, robust: str, began: float,
             notes: Sequence[str], progress: Progress) -> CalibrationResult:
    """Every stage after the start: the robust fit, the inliers, the final fit, the
    uncertainty and the verdict; ``notes`` go before the stages' warnings."""
    placed = stages.with_intrinsics(stages.place_points(chosen), model)
    kernel = _robust.robust_kernel(robust)
    robust_fit = stages.robust_fit(placed, kernel, progress)
    inliers = stages.inliers(robust_fit, placed.repeats, kernel is not None, progress)
    fit = stages.final_fit(inliers, progress)
    fit, hold = stages.determine_intrinsics(fit, progress)
    unc = stages.uncertainty(fit, inliers, hold)
    fit = replace(fit, graph=None)  # free the evaluator before the self-check builds others
    split = stages.split_half(fit)
    quality = assess(unc.problem, fit.result.values, unc.covariance, unc.sigmas,
                     list(inliers.outliers), placed.repeats, unc.camera,
                     None if split is None else (split.chi2, split.images), hold)
    sensitivity = None
    if model is None and "intrinsics_misfit" not in quality.codes:  # a rejected file: said
        sensitivity = intrinsics_sensitivity(unc.problem, fit.result.values, unc.covariance)
    return _result(placed, unc.problem, fit.result.values, unc.sigmas, began, fit.iterations,
                   list(inliers.outliers), [*notes, *placed.notes, *inliers.notes,
                                          *(() if hold is None else hold.notes)],
                   [*unc.notes, *(() if sensitivity is None else (sensitivity,))], unc,
                   quality)


def initial_solution(obs: ObservationSet, seed: int = 0) -> CalibrationResult:
    """The analytical solution alone (no refinement, no covariance, no verdict): the start
    :func:`calibrate` refines, with unknown points triangulated from it."""
    began = time.perf_counter()
    placed = stages.place_points(stages.start(obs, seed))
    p = placed.problem
    sigmas = SigmaRecord(obs.pixel_sigma, None, False, p.pixel_sigma, float("nan"),
                         p.residual_dof(placed.values), p.pixel_sigma)
    return _result(placed, p, placed.values, sigmas, began, 0, [], list(placed.notes), (),
                   None, None)


def _intrinsics_model(obs: ObservationSet, robust: str,
                      refine_intrinsics: Sequence[str] | None) -> IntrinsicsModel | None:
    """The free intrinsics asked for (None: held); an :class:`InputError` for a kernel or
    a combination that is not supported."""
    if refine_intrinsics is None:
        refine_intrinsics = obs.refine_intrinsics
    if robust not in ROBUST_KERNELS:
        raise InputError(f"robust kernel must be one of {', '.join(ROBUST_KERNELS)}, got "
                         f"{robust!r}")
    model = IntrinsicsModel(obs.camera, refine_intrinsics) if refine_intrinsics else None
    if model is not None and obs.unknown_ids:
        raise InputError("refining the intrinsics with points unknown in the base frame is not "
                         "supported: give their positions, or refine without them")
    return model


def _result(placed: stages.Start, problem: Problem, values: gtsam.Values,
            sigmas: SigmaRecord, began: float, iterations: int,
            outliers: list[tuple[str, str]], stage_notes: list[str], sigma_notes: Sequence[str],
            unc: stages.Uncertainty | None, quality: Quality | None) -> CalibrationResult:
    """The result record of a finished calibration (``unc`` None: the analytical solution)."""
    obs, repeats, init = problem.obs, placed.repeats, placed.solution
    warnings = (list(init.warnings)
                + [f"image '{obs.images[j].name}' not used: {reason}"
                   for j, reason in sorted(problem.not_used.items()) if j not in repeats]
                + stage_notes)
    if repeats:
        warnings.append(f"{len(repeats)} image(s) repeat an earlier mirror pose (still "
                        "frames or copies) and are counted once")
    warnings += sigma_notes
    residuals = image_residuals(problem, values)
    flat = np.concatenate([r[np.isfinite(r) & a] for r, a in zip(residuals, problem.active,
                                                                  strict=True)])
    rms = float(np.sqrt(np.mean(flat**2))) if flat.size else float("nan")
    mean = float(np.mean(flat)) if flat.size else float("nan")
    refined = problem.intrinsics is not None
    estimate = Estimate(
        values.atPose3(X(0)), init.cam_from_base,
        [values.atOrientedPlane3(M(j)) if problem.used[j] else None
         for j in range(len(obs.images))],
        {pid: values.atPoint3(L(i)) for pid, i in problem.unknown_index.items()},
        problem.camera if refined else None, obs.camera)
    uncertainty = Uncertainty(
        None if unc is None else unc.covariance,
        {pid: np.full((3, 3), np.nan) for pid in problem.unknown_index} if unc is None
        else unc.points, None if unc is None else unc.camera,
        list(problem.intrinsics.names) if refined else [],
        list(problem.intrinsics.held) if refined else [])
    data = DataUse([img.name for img in obs.images], list(problem.used), outliers, rms, mean,
                   warnings, obs.units, len(repeats))
    total = time.perf_counter() - began
    return CalibrationResult(
        estimate, uncertainty, data, sigmas, quality,
        Timing(total, placed.seconds, total - placed.seconds, int(iterations)),
        InitializerReport(init.diagnostics, 1 + len(init.alternatives), placed.hypothesis))
