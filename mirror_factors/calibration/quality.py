"""A verdict on every calibration, and which mirror motion would constrain a weak direction.

``good`` or ``suspect``, with reasons. Suspect when (thresholds measured in the notes of
the README):

* the fit is worse than the noise allows: the chi-square of the residuals at the pixel sigma
  in use fails its upper 1e-4 quantile over the residual degrees of freedom (a stated sigma
  too small, wrong intrinsics, mislabelled points);
* the stated pixel sigma was well below what the residuals show and had to be replaced;
* an estimated ("auto") sigma above 2 px: no point detector is that poor, so the model does
  not fit (labels, intrinsics, a moving base);
* more than 10 % of the observations are outliers (gross errors: beyond the gate fitted to
  the residuals' own heavy-tailed distribution), or more than 20 % of the images were
  left out;
* the covariance does not hold because the problem is too nonlinear over its confidence
  region: moved 3 sigma along a principal direction of the covariance of cam_from_base
  (the mirrors and any other variables refitted: the profile of the cost), the chi-square
  rises by less than half the 9 the linearisation predicts (the data allow the pose
  1.41x further than the covariance says; not made where every such step is within 2 deg,
  where the rise was never below 0.966 of it); and where that check cannot be made (the bulk
  elimination does not apply), fewer than 4 usable mirror poses;
* the covariance, stated in the camera frame (``[d_theta; d_t]``), does not describe the
  fit's own Gaussian (GTSAM's tangent) over that region: a 3-sigma pose of the fit lies more
  than 2x further out under it (the translation bends with an uncertain rotation);
* an estimated ("auto") pixel sigma from fewer than 20 residual degrees of freedom (the
  covariance scaled by so uncertain a sigma is too often short);
* more than 1 % (and at least 3) of the inlier observations lie outside the camera's image
  by more than 3 sigma + 1 px: the camera file is for another resolution;
* the stated unit of the points puts the mirrors outside 0.1-5 m of the camera or the
  known points outside a 1 cm - 5 m span (a unit 10x off);
* the data reject the given focal length or principal point (a Wald test of one
  Gauss-Newton step with each free, at the 1e-4 tail), when the intrinsics were not
  refined; or, refined in a model
  without distortion terms, the focal length moved as far from the given one (a focal
  length alone absorbs a missing distortion term);
* with 8 usable images or more, two halves of them (split by the direction the mirror is
  tilted), each refitted, give cam_from_base further apart than their summed covariances
  allow (chi-square, 6 dof, the 1e-4 tail): model error;
* refined intrinsics whose projection over the whole image (a grid over it, not only where
  the board was) is uncertain beyond 1 % of the image diagonal (3-sigma): the camera
  written is not determined.

:func:`assess` applies every rule; each reason is a :class:`Reason` with a ``code`` a
program can react to and the ``text`` a person reads.

Weak directions come from the reported covariance (not from noisy per-image normals): when
the largest 1-sigma of the attitude (or position) is more than 3x the smallest and above
0.1 deg (or 1 % of the camera-to-base distance), the axis is named in the camera frame, and
the mirror normal that would add the most Fisher information along it, among normals
within 45 deg of the mean one, is given as advice.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import gtsam
import numpy as np
from gtsam.symbol_shorthand import K, M, X
from numpy.typing import NDArray

from mirror_factors.calibration.problem import Problem, build_batched
from mirror_factors.calibration.statistics import OutlierGate, chi2_upper, median
from mirror_factors.core.batch import BatchedGraph
from mirror_factors.core.cameras import Camera
from mirror_factors.core.geometry import (
    normal_distance_from_plane,
    pose_error,
    tangent_to_camera_frame,
)
from mirror_factors.core.information import mean_normal, normals_around, view_information
from mirror_factors.core.intrinsics import IntrinsicsModel
from mirror_factors.core.observations import UNITS
from mirror_factors.core.schur import IndeterminateSystemError

if TYPE_CHECKING:
    from mirror_factors.calibration.stages import IntrinsicsHold

FloatArray = NDArray[np.float64]
MAX_AUTO_SIGMA_PX = 2.0
MAX_OUTLIER_FRACTION = 0.10
MAX_DROPPED_FRACTION = 0.20
MIN_IMAGES = 4  # the floor where the nonlinearity check cannot be made
WEAK_RATIO = 3.0
CURVATURE_K = 3.0  # the profile check's distance from the estimate, in sigma
CURVATURE_MIN = 0.5  # of the predicted chi-square rise: the pose allowed 1.41x further
# a 3-sigma pose of the fit more than this many times the chi-square out under the reported
# (camera-frame) covariance: 2x further than it says. bench_few_poses (200 trials a case):
# every good verdict beyond the 99.9 % quantile had 5.3-197; 1.5-10 % of the 4-5 image fits
# of 3 points lie above 4, their NEES 8.6 against 5.9 (at 2: 5-19 %, NEES 7.7)
CHART_MAX = 4.0
# an estimated sigma from d residual dof makes the NEES 6 F(6, d): at 20 dof its mean is 6.7
# and 1.2 % lie beyond the chi-square's 99.9 % quantile (6 dof: 9.0 and 6.7 %; Monte Carlo)
MIN_SIGMA_DOF = 20
PROFILE_ITERATIONS = 5
# the profile is not made where every 3-sigma step of cam_from_base turns it by under 2 deg and
# moves it by under 3.5 % of the median mirror distance (2 deg seen from there): over the
# few-pose simulations of bench_few_poses.py (1007 fits) the lowest rise within that reach was
# 0.966 x 9 (118 fits), against CURVATURE_MIN = 0.5; the rises fall below it only beyond a
# 6.5 deg step (3-6 deg: lowest 0.745)
LINEAR_REACH_RAD = math.radians(2.0)
PROFILE_TOL = 0.01
OUTSIDE_FRACTION = 0.01  # of the inlier observations, and at least OUTSIDE_MIN of them
OUTSIDE_MIN = 3
MIRROR_METRES = (0.1, 5.0)  # plausible camera-to-mirror distances (median over the images)
EXTENT_METRES = (0.01, 5.0)  # plausible spans of the known points (largest bounding-box side)
SPREAD_FRACTION = 0.01  # of the image diagonal: the refined camera's whole-image 3-sigma
FEW_PX = 3.0  # a refined camera this close to the given one over the whole image is kept


@dataclass(frozen=True)
class Reason:
    """Why a calibration is suspect: ``code`` names the rule (one of :data:`REASON_CODES`),
    ``text`` says it with the figures."""

    code: str
    text: str

    def __str__(self) -> str:
        return self.text


REASON_CODES = {
    "residuals_exceed_sigma": "the chi-square of the residuals fails at the sigma in use",
    "sigma_understated": "the stated pixel sigma was far below the residuals' and replaced",
    "sigma_too_large": "an estimated pixel sigma beyond any point detector's error",
    "many_outliers": "more than 10 % of the observations are gross errors",
    "outside_image": "inlier observations outside the camera's image",
    "many_images_left_out": "more than 20 % of the images were left out",
    "nonlinear": "the cost does not rise along the covariance's principal directions as the "
                 "linearisation predicts, or the camera-frame pose bends away from its "
                 "covariance there: too nonlinear for the covariance to hold",
    "few_dof": "an estimated pixel sigma from too few residual degrees of freedom for the "
               "covariance to hold",
    "few_images": "fewer than 4 usable mirror poses where the nonlinearity check cannot be "
                  "made",
    "implausible_units": "the stated unit puts the mirrors or the points at an implausible "
                         "scale",
    "intrinsics_undetermined": "the refined camera moved the given one's projection by more "
                               "than a few pixels where the data cannot tell (within its "
                               "3-sigma, itself above 1 % of the image diagonal)",
    "halves_disagree": "two halves of the images disagree beyond their covariances",
    "intrinsics_misfit": "the data reject the given focal length or principal point (or, "
                         "refined without a distortion term, the focal length moved far "
                         "from it)",
}


@dataclass(frozen=True)
class WeakDirection:
    """A poorly constrained direction of cam_from_base and the mirror that would constrain
    it (one weak-direction line, as data). ``kind``: ``attitude`` (a rotation about
    ``direction``) or ``position`` (along it); ``direction`` (3,) unit, camera frame;
    ``axis`` its name (:func:`axis_name`); ``sigma`` its 1-sigma (radians for an attitude,
    the points' unit for a position); ``ratio`` over the best-known direction's 1-sigma;
    ``normal`` the suggested mirror normal (3,; camera frame, camera towards mirror; None:
    no candidate gave a valid view) and ``tilt_deg`` its angle from the mean mirror normal;
    ``text`` the line."""

    kind: str
    direction: tuple[float, float, float]
    axis: str
    sigma: float
    ratio: float
    normal: tuple[float, float, float] | None
    tilt_deg: float | None
    text: str

    def to_dict(self, units: str | None = None) -> dict[str, Any]:
        """The result file's record: the 1-sigma in ``deg`` or the points' ``units``."""
        attitude = self.kind == "attitude"
        return {"kind": self.kind, "direction": list(self.direction), "axis": self.axis,
                "sigma": math.degrees(self.sigma) if attitude else self.sigma,
                "sigma_unit": "deg" if attitude else (units or ""),
                "ratio": self.ratio,
                "suggested_normal": None if self.normal is None else list(self.normal),
                "tilt_deg": self.tilt_deg, "text": self.text}


@dataclass(frozen=True)
class Quality:
    """``verdict`` (``good`` / ``suspect``), its ``reasons`` (:class:`Reason`), and ``weak``
    direction lines (advice; they do not make a calibration suspect) with the same as
    records in ``weak_records``."""

    verdict: str = "good"
    reasons: tuple[Reason, ...] = ()
    weak: tuple[str, ...] = ()
    weak_records: tuple[WeakDirection, ...] = ()

    @property
    def codes(self) -> list[str]:
        return [r.code for r in self.reasons]


@dataclass(frozen=True)
class SigmaRecord:
    """The pixel sigmas of one calibration (px, per axis): ``stated`` in the observations
    (None: "auto"), ``robust`` the residuals' median estimate after the robust stage
    (None: not made), ``replaced`` whether the stated one gave way to it, ``used`` the sigma
    of the outlier test and the covariance, ``a_posteriori`` the chi-square of the final fit
    over its ``dof`` degrees of freedom (NaN without them), ``gate`` the outlier test's
    threshold and the residual distribution fitted for it (None: no outlier test)."""

    stated: float | None
    robust: float | None
    replaced: bool
    used: float
    a_posteriori: float
    dof: int
    fit_sigma: float  # the sigma the final fit's factors were weighted with
    gate: OutlierGate | None = None


def assess(problem: Problem, values: gtsam.Values, covariance: FloatArray | None,
           sigmas: SigmaRecord, outliers: list[tuple[str, str]], repeats: Mapping[int, int],
           camera_covariance: FloatArray | None = None,
           split_chi2: tuple[float, tuple[int, int]] | None = None,
           hold: IntrinsicsHold | None = None) -> Quality:
    """The verdict on a finished calibration: every rule of the module docstring.

    ``problem`` and ``values`` are the final fit's (the covariance's sigma in
    ``problem.pixel_sigma``), ``covariance`` the (6, 6) of cam_from_base in the camera frame
    (None: no weak directions), ``repeats`` the images set aside as repeats,
    ``camera_covariance`` the (P, P) of refined intrinsics, ``split_chi2`` the split-half
    check's statistic and the halves' sizes (None: not made), ``hold`` how well the refined
    camera is determined (:class:`~mirror_factors.calibration.stages.IntrinsicsHold`, the
    record its terms were held by; None: intrinsics not refined)."""
    reasons = [*_sigma_reasons(sigmas), *_data_use_reasons(problem, outliers, repeats),
               *linearity_reasons(problem, values, sigmas)]
    if covariance is not None and not any(r.code == "nonlinear" for r in reasons):
        curved = chart_reason(problem, values.atPose3(X(0)), covariance)
        if curved is not None:
            reasons.append(curved)
    units = units_reason(problem, values)
    if units is not None:
        reasons.append(units)
    if problem.intrinsics is None:
        focal = focal_length_reason(problem, values)
    else:
        focal = undistorted_focal_reason(problem, camera_covariance)
    if focal is not None:
        reasons.append(focal)
    undetermined = undetermined_camera_reason(problem, hold)
    if undetermined is not None:
        reasons.append(undetermined)
    if split_chi2 is not None and split_chi2[0] > chi2_upper(6):
        a, b = split_chi2[1]
        reasons.append(Reason("halves_disagree", (
            f"two halves of the images ({a} and {b}, split by the direction the mirror is "
            f"tilted) give cam_from_base {split_chi2[0]:.0f} apart in chi-square (6 dof, "
            f"above its 1e-4 tail {chi2_upper(6):.0f}): a model error the residuals do not "
            "show (lens model or intrinsics, mislabelled points, a mirror that is not flat)")))
    weak: list[WeakDirection] = []
    if covariance is not None:
        obs = problem.obs
        used = [j for j in range(len(obs.images)) if problem.used[j]]
        planes = [normal_distance_from_plane(values.atOrientedPlane3(M(j))) for j in used]
        known = np.array([p for p in obs.points_in_base.values() if p is not None])
        weak = weak_direction_records(covariance, values.atPose3(X(0)),
                                      np.array([n for n, _ in planes]),
                                      np.array([d for _, d in planes]), known, obs.units)
    return Quality("suspect" if reasons else "good", tuple(reasons),
                   tuple(w.text for w in weak), tuple(weak))


def _sigma_reasons(s: SigmaRecord) -> list[Reason]:
    """The fit against its pixel sigma: the chi-square test, a replaced or implausible
    sigma."""
    out = []
    if s.stated is not None and not s.replaced and s.dof > 0 and np.isfinite(s.a_posteriori):
        chi2 = s.dof * (s.a_posteriori / s.used) ** 2
        if chi2 > chi2_upper(s.dof):
            out.append(Reason("residuals_exceed_sigma", (
                f"the residuals ({s.a_posteriori:.3g} px a posteriori) do not fit the pixel "
                f"sigma {s.used:g} px (chi-square {chi2:.0f} over {s.dof} dof, above its 1e-4 "
                f"tail {chi2_upper(s.dof):.0f}): mislabelled points, wrong intrinsics or an "
                "understated sigma")))
    if s.replaced:
        out.append(Reason("sigma_understated", (
            f"the stated pixel sigma {s.stated:g} px is well below the residuals' "
            f"{s.robust:.3g} px (replaced by it)")))
    if s.stated is None and np.isfinite(s.a_posteriori) and s.a_posteriori > MAX_AUTO_SIGMA_PX:
        out.append(Reason("sigma_too_large", (
            f"the residuals need a pixel sigma of {s.a_posteriori:.3g} px, more than any point "
            f"detector's error ({MAX_AUTO_SIGMA_PX:g} px): mislabelled points or wrong "
            "intrinsics")))
    return out


def _median_mirror_distance(problem: Problem, values: gtsam.Values) -> float | None:
    """The median distance (points' unit) of the used images' mirrors from the camera
    (None: no image used)."""
    used = [j for j in range(len(problem.obs.images)) if problem.used[j]]
    if not used:
        return None
    return median(np.array([normal_distance_from_plane(values.atOrientedPlane3(M(j)))[1]
                            for j in used]))


def _within_linear_reach(problem: Problem, values: gtsam.Values, lam: FloatArray,
                         vecs: FloatArray, k: float) -> bool:
    """Does every ``k``-sigma step along the principal directions (``lam`` (6,), ``vecs``
    (6, 6) columns; GTSAM's tangent: rotation, then translation) stay within
    :data:`LINEAR_REACH_RAD`, the translation seen from the median mirror distance?"""
    steps = k * np.sqrt(lam) * vecs  # (6, 6): column i the step along direction i
    distance = _median_mirror_distance(problem, values)
    if distance is None:
        return False
    return bool(np.linalg.norm(steps[:3], axis=0).max() < LINEAR_REACH_RAD
                and np.linalg.norm(steps[3:], axis=0).max() < LINEAR_REACH_RAD * abs(distance))


def profile_curvature(problem: Problem, values: gtsam.Values, k: float = CURVATURE_K,
                      iterations: int = PROFILE_ITERATIONS, tol: float = PROFILE_TOL,
                      reach_check: bool = True) -> FloatArray | None:
    """How the fit's cost rises along the covariance's principal directions of cam_from_base,
    against the rise the linearisation predicts.

    For each eigenvector ``v`` of the marginal covariance ``C`` of cam_from_base (GTSAM's
    tangent, at the sigma of ``problem``), both signs: cam_from_base is moved by
    ``k sqrt(lambda) v`` (k sigma: the covariance predicts a chi-square rise of ``k**2``) and
    held there while every other variable (mirrors, unknown points, free intrinsics) is
    refitted by ``iterations`` Gauss-Newton steps: the profile of the cost. Returns the 12
    measured rises over ``k**2`` (1 where the problem is linear over that region; below 1 the
    data allow the pose further than the covariance says), or None where the bulk
    elimination does not apply (:meth:`~mirror_factors.core.batch.BatchedGraph.reduced`) or
    the covariance is not positive definite.
    With ``reach_check``, where every step is within :data:`LINEAR_REACH_RAD` (measured: no
    rise there below 0.966) the profile is not computed and the rises are the prediction, 1:
    it costs about 13 linearisations of the graph, 15 % of a 200- or 10 000-image command."""
    graph = build_batched(problem, None)
    system = graph.reduced(values)
    if system is None or X(0) not in system.keys:
        return None
    try:
        cov = system.covariances([X(0)])[X(0)]
        lam, vecs = np.linalg.eigh(cov)
    except (np.linalg.LinAlgError, IndeterminateSystemError):
        return None
    if not (lam > 0).all():
        return None
    if reach_check and _within_linear_reach(problem, values, lam, vecs, k):
        return np.ones(2 * len(lam))
    base = 2.0 * system.error
    out = []
    for i in range(6):
        for sign in (1.0, -1.0):
            move = sign * k * math.sqrt(lam[i]) * vecs[:, i]
            # the others at their linear conditional given the pose's move, then refitted
            start = system.holding({X(0): move})
            delta = start.delta(*start.step())
            delta.insert(X(0), move)
            out.append(_profile_rise(graph, values.retract(delta), iterations, tol * k ** 2))
    return (np.array(out) - base) / k ** 2


def _profile_rise(graph: BatchedGraph, trial: gtsam.Values, iterations: int, tol: float
                  ) -> float:
    """The chi-square at ``trial`` once every variable but cam_from_base (held) is refitted
    (at most ``iterations`` Gauss-Newton steps, stopped when one would gain less than
    ``tol``); NaN where the refit fails (a mirror not determined there)."""
    try:
        for _ in range(iterations):
            full = graph.reduced(trial)
            if full is None:
                return math.nan
            held = full.holding({X(0): np.zeros(6)})
            d_m, d_o = held.step()
            gain = held.predicted_decrease(d_m, d_o)
            if gain < tol:  # converged: the linearisation's own prediction of the rest
                return 2.0 * held.error - gain
            delta = held.delta(d_m, d_o)
            delta.insert(X(0), np.zeros(6))
            trial = trial.retract(delta)
        return 2.0 * graph.error(trial)
    except (np.linalg.LinAlgError, RuntimeError):
        return math.nan


def chart_distortion(cam_from_base: gtsam.Pose3, covariance: FloatArray,
                     k: float = CURVATURE_K) -> tuple[FloatArray, FloatArray]:
    """How well the reported covariance, stated for ``[d_theta; d_t]`` in the camera frame
    (:func:`~mirror_factors.core.geometry.pose_error`'s convention), describes the fit's own
    Gaussian, which is one of GTSAM's tangent ``[w; v]`` (the optimiser's chart, where the
    profile check tests it).

    The two agree to first order only: ``t' = t + R V(w) v`` with ``V(w) = I + [w]x / 2 +
    ...``, so a translation uncertain by ``v`` bends with the rotation's uncertainty ``w``.
    The tangent covariance ``T = J^T C J`` (``J`` =
    :func:`~mirror_factors.core.geometry.tangent_to_camera_frame`) is scaled to its
    correlation ``R = D^-1 T D^-1`` (``D`` its standard deviations: directions that do not
    depend on the points' unit, as eigenvectors of ``T``, which mixes radians with lengths,
    do); for each eigenpair ``(l, u)`` of ``R``, both signs, the pose is moved by
    ``k sqrt(l) D u`` (a chi-square of ``k**2`` in the tangent) and the chi-square of its
    exact camera-frame error under ``covariance`` is taken. Returns the 12 ratios to ``k**2``
    (1 where the map is linear over the region; above 1 the covariance puts that pose further
    out than the fit does) and the 12 rotations of the moves (rad)."""
    J = tangent_to_camera_frame(cam_from_base)
    tangent = J.T @ covariance @ J
    sd = np.sqrt(np.clip(np.diag(tangent), 0.0, None))
    if not (sd > 0).all():
        raise np.linalg.LinAlgError("a covariance with a zero variance")
    lam, vecs = np.linalg.eigh(tangent / np.outer(sd, sd))
    info = np.linalg.inv(covariance)
    ratios, turns = [], []
    for i in range(6):
        for sign in (1.0, -1.0):
            move = sign * k * math.sqrt(max(lam[i], 0.0)) * sd * vecs[:, i]
            e = pose_error(cam_from_base, cam_from_base.retract(move))
            ratios.append(float(e @ info @ e) / k ** 2)
            turns.append(float(np.linalg.norm(move[:3])))
    return np.array(ratios), np.array(turns)


def chart_reason(problem: Problem, cam_from_base: gtsam.Pose3, covariance: FloatArray
                 ) -> Reason | None:
    """Suspect where :func:`chart_distortion` puts a ``k``-sigma pose of the fit more than
    :data:`CHART_MAX` times the chi-square out under the reported covariance (the pose 2x
    further than the covariance says): the uncertainty is too large for a covariance in the
    camera frame to describe it."""
    try:
        ratios, turns = chart_distortion(cam_from_base, covariance)
    except np.linalg.LinAlgError:
        return None
    worst = int(np.argmax(ratios))
    if not ratios[worst] > CHART_MAX:
        return None
    return Reason("nonlinear", (
        "the uncertainty is too large for the covariance to describe it in the camera frame: "
        f"moved {CURVATURE_K:g} sigma along one of the fit's principal directions, "
        f"cam_from_base turns by {math.degrees(turns[worst]):.2g} deg, and with that turn its "
        f"translation bends {math.sqrt(ratios[worst]):.2g}x further out than the covariance "
        f"says ({sum(problem.used)} mirror poses of {problem.measurement_count() // 2} "
        "observations): add mirror poses tilted about other axes, or points"))


def observation_count(problem: Problem, repeats: Mapping[int, int]) -> int:
    """Observations of the images that are not repeats (the outlier fractions' base)."""
    return sum(len(img.point_ids) for j, img in enumerate(problem.obs.images)
               if j not in repeats)


def _data_use_reasons(problem: Problem, outliers: list[tuple[str, str]],
                      repeats: Mapping[int, int]) -> list[Reason]:
    """How much of the data the fit kept, and whether the inliers lie in the image."""
    out = []
    obs = problem.obs
    total = observation_count(problem, repeats)
    if total and len(outliers) > MAX_OUTLIER_FRACTION * total:
        out.append(Reason("many_outliers", (
            f"{len(outliers)} of {total} observations are gross errors (over "
            f"{100 * MAX_OUTLIER_FRACTION:.0f} %; beyond what the inliers' own heavy-tailed "
            "distribution explains)")))
    outside, inliers = outside_the_image(problem, margin=3.0 * problem.pixel_sigma + 1.0)
    if outside >= OUTSIDE_MIN and outside > OUTSIDE_FRACTION * inliers:
        cam = obs.camera
        out.append(Reason("outside_image", (
            f"{outside} of {inliers} inlier observations lie outside the camera's "
            f"{cam.width}x{cam.height} image: a camera file for another resolution (scale its "
            "intrinsics to the images') or pixels in another unit")))
    images = len(obs.images) - len(repeats)
    left_out = images - sum(problem.used)
    if images and left_out > MAX_DROPPED_FRACTION * images:
        out.append(Reason("many_images_left_out", (
            f"{left_out} of {images} images were left out (over "
            f"{100 * MAX_DROPPED_FRACTION:.0f} %)")))
    return out


def linearity_reasons(problem: Problem, values: gtsam.Values, sigmas: SigmaRecord
                      ) -> list[Reason]:
    """Does the covariance hold? Two tests of the problem itself, not of its image count:

    * the profile of the cost (:func:`profile_curvature`): suspect where, moved
      :data:`CURVATURE_K` sigma along a principal direction of the covariance, the chi-square
      rises by less than :data:`CURVATURE_MIN` of the ``k**2`` the linearisation predicts (the
      data allow the pose 1.41x further than the covariance says, or more); where the bulk
      elimination does not apply, the check is not made and fewer than
      :data:`MIN_IMAGES` mirror poses is suspect instead; where the cost falls below the
      estimate's, ``values`` is no minimum (an optimiser that did not converge) and says so;
    * an estimated ("auto") pixel sigma from fewer than :data:`MIN_SIGMA_DOF` residual degrees
      of freedom: the covariance scaled by it gives NEES ``6 F(6, dof)``, not chi-square."""
    out = []
    q = profile_curvature(problem, values)
    if q is None:
        if sum(problem.used) < MIN_IMAGES:
            out.append(Reason("few_images", (
                f"only {sum(problem.used)} usable mirror poses, and the fit's nonlinearity could "
                "not be checked (the mirrors shared, too many other variables, or no "
                "positive-definite covariance of cam_from_base to move along): "
                f"below {MIN_IMAGES} poses the covariance often does not hold")))
    elif np.isnan(q).any():
        out.append(Reason("nonlinear", (
            f"the fit is too nonlinear for its covariance to hold: moved {CURVATURE_K:g} sigma "
            "along one of the covariance's principal directions, cam_from_base leaves a mirror "
            f"undetermined ({sum(problem.used)} mirror poses of "
            f"{problem.measurement_count() // 2} observations): add mirror poses tilted about "
            "other axes, or points")))
    elif q.min() <= 0.0:  # a lower cost than the estimate's: it is no minimum
        out.append(Reason("nonlinear", (
            f"the fit is not at the cost's minimum: moved {CURVATURE_K:g} sigma along one of "
            "the covariance's principal directions (the other variables refitted), the "
            f"chi-square falls by {-float(q.min()) * CURVATURE_K ** 2:.2g} where the "
            f"covariance predicts a rise of {CURVATURE_K ** 2:g}, so neither the estimate nor "
            f"its covariance holds ({sum(problem.used)} mirror poses of "
            f"{problem.measurement_count() // 2} observations): the optimiser did not "
            "converge; add mirror poses tilted about other axes, or points")))
    elif q.min() < CURVATURE_MIN:
        worst = float(q.min())
        out.append(Reason("nonlinear", (
            f"the fit is too nonlinear for its covariance to hold: moved {CURVATURE_K:g} sigma "
            "along one of the covariance's principal directions (the other variables "
            f"refitted), the chi-square rises by {worst * CURVATURE_K ** 2:.2g} where the "
            f"covariance predicts {CURVATURE_K ** 2:g}, so the data allow cam_from_base "
            f"{1.0 / math.sqrt(worst):.2g}x further that way than the covariance "
            f"says ({sum(problem.used)} mirror poses of {problem.measurement_count() // 2} "
            "observations): add mirror poses tilted about other axes, or points")))
    if sigmas.stated is None and 0 < sigmas.dof < MIN_SIGMA_DOF:
        out.append(Reason("few_dof", (
            f"the pixel sigma is estimated from only {sigmas.dof} residual degrees of freedom "
            f"(its own relative 1-sigma {100 / math.sqrt(2 * sigmas.dof):.0f} %): the "
            "covariance scaled by it is too often short (below "
            f"{MIN_SIGMA_DOF} dof more than 1 % of such estimates lie beyond its 99.9 % "
            "region): state the pixel sigma, or add mirror poses or points")))
    return out


def outside_the_image(problem: Problem, margin: float) -> tuple[int, int]:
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


def units_reason(problem: Problem, values: gtsam.Values) -> Reason | None:
    """Is the stated unit of the points plausible? In metres, the mirrors of a mirror
    calibration are 0.1-5 m from the camera (held by hand, or on a stand) and the known
    points span 1 cm to 5 m; a unit 10x off puts the mirrors at 7 m or 7 cm. None where no
    unit is stated, or the stated one fits; else the reason, with a unit that would fit."""
    obs = problem.obs
    if obs.units is None:
        return None
    mirror = _median_mirror_distance(problem, values)
    if mirror is None:
        return None
    known = np.array([p for p in obs.points_in_base.values() if p is not None])
    extent = float(np.ptp(known, axis=0).max())

    def plausible(to_m: float) -> bool:
        return (MIRROR_METRES[0] <= mirror * to_m <= MIRROR_METRES[1]
                and EXTENT_METRES[0] <= extent * to_m <= EXTENT_METRES[1])

    if plausible(UNITS[obs.units]):
        return None
    fits = sorted((abs(math.log(mirror * m / 0.5)), u) for u, m in UNITS.items() if plausible(m))
    hint = (f"; in {fits[0][1]} they would be {mirror * UNITS[fits[0][1]]:.3g} m and "
            f"{extent * UNITS[fits[0][1]]:.3g} m" if fits else "")
    return Reason("implausible_units", (
        f"the stated unit '{obs.units}' puts the mirrors {mirror * UNITS[obs.units]:.3g} m from "
        f"the camera (median) and makes the known points {extent * UNITS[obs.units]:.3g} m "
        f"across, not a mirror calibration's scale{hint}: state the points' unit (detect "
        "--units, or \"units\" in the observation file); the ROS / URDF transforms use it"))


def spread_threshold(camera: Camera) -> float:
    """The largest whole-image 3-sigma (px) of a refined camera's projection that counts as
    determined: 1 % of the image diagonal (a focal length known to 1 % moves the image's
    corners by about half that; honest focal-only refinements measure 0.4-0.7 %)."""
    return SPREAD_FRACTION * math.hypot(camera.width, camera.height)


def undetermined_camera_reason(problem: Problem, hold: IntrinsicsHold | None
                               ) -> Reason | None:
    """Refined intrinsics that moved the given camera's projection where the data cannot
    tell: by the covariance reported (``hold``, the record the distortion terms were held
    by: every requested term free at the estimate), the refined camera's whole-image 3-sigma
    (over a grid spanning the image, unprojected by the given camera) is above its
    ``threshold`` (:func:`spread_threshold`), and it moves the given camera's rays by more
    than a few pixels (:data:`FEW_PX`) but by no more than that 3-sigma. A move the data
    determine (beyond its 3-sigma), or a camera left within a few pixels of the given one,
    is not a reason. None otherwise."""
    if problem.intrinsics is None or hold is None:
        return None
    names = ", ".join(IntrinsicsModel(problem.intrinsics.camera, problem.intrinsics.groups).names)
    if hold.marginals is None:
        return Reason("intrinsics_undetermined", (
            f"the refined camera ({names}) is not determined: with the terms "
            f"held at their given values ({', '.join(problem.intrinsics.held)}) free, the "
            "information is singular, so not even their effect on the pose and the other "
            "intrinsics is known, and the covariance leaves it out: use more mirror poses "
            "covering the image's edges, refine fewer terms, or fix the intrinsics"))
    spread, deviation, limit = hold.spread, hold.deviation, hold.threshold
    if spread <= limit or deviation <= FEW_PX or deviation > spread:
        return None
    return Reason("intrinsics_undetermined", (
        f"the refined camera ({names}) is not determined over the whole "
        f"image: it moves the given camera's rays by up to {deviation:.3g} px, within its "
        f"own 3-sigma of {spread:.3g} px (above {limit:.3g} px, 1 % of the image diagonal), "
        "so the data do not tell that move; the extrinsic's covariance includes this "
        "uncertainty, but the camera written is not fit for other uses: use more mirror poses "
        "covering the image's edges, refine fewer terms, or fix the intrinsics"))


def undistorted_focal_reason(problem: Problem, camera_covariance: FloatArray | None
                             ) -> Reason | None:
    """A focal length refined in a model with no distortion term, moved from the camera's by
    more than the 1e-4 tail of its Wald test: the focal-length test at the given intrinsics
    rejects them as well, and a focal length alone absorbs a missing distortion term, biasing
    the extrinsic (the bundled data: 105 mm along the optical axis). None otherwise."""
    model = problem.intrinsics
    given = problem.obs.camera
    if (model is None or camera_covariance is None or "focal" not in model.groups
            or len(given.colmap.extra_params_idxs())):
        return None
    idx = np.asarray(given.colmap.focal_length_idxs(), dtype=np.intp)
    shift = np.asarray(problem.camera.params, dtype=float)[idx] - np.asarray(given.params)[idx]
    cov = camera_covariance[np.ix_(idx, idx)]
    try:
        wald = float(shift @ np.linalg.solve(cov, shift))
    except np.linalg.LinAlgError:
        return None
    if wald <= chi2_upper(len(idx)):
        return None
    refined = ", ".join(f"{problem.camera.params[i]:.5g} +- {3 * math.sqrt(cov[k, k]):.2g}"
                        for k, i in enumerate(idx))
    return Reason("intrinsics_misfit", (
        f"the focal length refined in the {given.model} model moved to {refined} px (3-sigma) "
        f"from the camera's {', '.join(f'{given.params[i]:.5g}' for i in idx)} px (Wald "
        f"{wald:.0f} above {chi2_upper(len(idx)):.0f}), with no distortion term to share the "
        "misfit: a missing distortion term biases the focal length and the extrinsic alike; "
        "refine with a model that has distortion (calibrate --refine-intrinsics --lens-model "
        "OPENCV)"))


def _wald(problem: Problem, values: gtsam.Values, group: str
          ) -> tuple[float, IntrinsicsModel, FloatArray, FloatArray] | None:
    """One Gauss-Newton step with the camera's ``group`` of parameters free from the
    solution: the Wald statistic of the step against its marginal covariance, the model,
    the step and its covariance; None where the step is not determined."""
    model = IntrinsicsModel(problem.camera, (group,))
    try:
        trial = gtsam.Values(values)
        trial.insert(K(0), model.initial())
        delta, covariances = build_batched(
            replace(problem, intrinsics=model), None).gauss_newton(trial, [K(0)])
        step, cov = delta.at(K(0)), covariances[K(0)]
        return float(step @ np.linalg.solve(cov, step)), model, step, cov
    except (RuntimeError, np.linalg.LinAlgError):
        return None


_WALD_NAMES = {"focal": "the focal length", "principal": "the principal point"}


def focal_length_reason(problem: Problem, values: gtsam.Values) -> Reason | None:
    """Do the data agree with the given focal length and principal point? For each (apart:
    a principal point 2-3 px off passed a test of the focal length alone, NEES 1100-2200),
    the Wald statistic of one Gauss-Newton step with it free (:func:`_wald`), tested at the
    1e-4 tail of chi-square with as many dof; the reason names the ones rejected. None where
    they agree or are not determined (or unknown points are present: free intrinsics are
    not combined with them)."""
    if problem.unknown_index:
        return None
    rejected = []
    for group in ("focal", "principal"):
        test = _wald(problem, values, group)
        if test is not None and test[0] > chi2_upper(test[1].dim):
            rejected.append((group, *test))
    if not rejected:
        return None
    parts = []
    for group, wald, model, step, cov in rejected:
        want = ", ".join(f"{n} {v:.5g} +- {3 * s:.2g}" for n, v, s in zip(
            model.names, model.initial() + step, np.sqrt(np.diag(cov)), strict=True))
        given = ", ".join(f"{v:.5g}" for v in model.initial())
        parts.append(f"{_WALD_NAMES[group]} {want} px (3-sigma) where the camera has {given} "
                     f"px (Wald {wald:.0f} above {chi2_upper(model.dim):.0f})")
    groups = ",".join(g for g, *_ in rejected)
    return Reason("intrinsics_misfit", (
        "the given intrinsics do not fit these images: the data want " + "; and ".join(parts)
        + "; wrong intrinsics or a missing distortion term bias the extrinsic: check the "
        "camera file, or refine them in a model that has distortion (calibrate "
        f"--refine-intrinsics {groups},distortion; with --lens-model OPENCV for a pinhole "
        "camera)"))


SENSITIVITY_PX = 1.0  # a principal point error a good camera file may carry
SENSITIVITY_FOCAL = 0.005  # and a focal length error (relative)


def _intrinsics_response(problem: Problem, values: gtsam.Values
                         ) -> tuple[IntrinsicsModel, FloatArray, FloatArray] | None:
    """With the focal length(s) and principal point free at the solution: the model, the
    linear conditional of cam_from_base on a step of them (6, dim: GTSAM tangent per unit
    step, every mirror refitted: ``-H_rr^-1 H_rk`` of the Schur complement) and their own
    3-sigma from the data alone (dim,). None where the bulk elimination does not apply or
    the system is singular."""
    model = IntrinsicsModel(problem.camera, ("focal", "principal"))
    trial = gtsam.Values(values)
    trial.insert(K(0), model.initial())
    try:
        system = build_batched(replace(problem, intrinsics=model), None).reduced(trial)
        if system is None:
            return None
        H = system.shared_information()
        x, k = system.slice_of(X(0)), system.slice_of(K(0))
        rest = np.r_[0:k.start, k.stop:len(H)]  # every shared dimension but the intrinsics'
        response = -np.linalg.solve(H[np.ix_(rest, rest)], H[rest, k])
        pose = response[np.searchsorted(rest, np.arange(x.start, x.stop))]
        own = 3.0 * np.sqrt(np.diag(np.linalg.inv(H)[k, k]))
    except (IndeterminateSystemError, np.linalg.LinAlgError, RuntimeError):
        return None
    return model, pose, own


def intrinsics_sensitivity(problem: Problem, values: gtsam.Values, covariance: FloatArray
                           ) -> str | None:
    """How far errors in the given intrinsics that the data cannot tell move cam_from_base
    against its covariance (which takes the camera file as exact).

    From :func:`_intrinsics_response`: the pose's move for a step of the focal length(s) by
    :data:`SENSITIVITY_FOCAL` of their value, and (the worst direction) for one of the
    principal point by :data:`SENSITIVITY_PX`, each over the components the data alone fix
    no better than that step (their own 3-sigma above it), in sigma of ``covariance``
    (camera frame). A line where either moves it more than 1 sigma, else None (also where
    unknown points are present or the response cannot be had). For a camera file the data
    accept (the verdict's Wald tests are the other half: an error they reject is said
    there)."""
    if problem.unknown_index:
        return None
    found = _intrinsics_response(problem, values)
    if found is None:
        return None
    try:
        info = np.linalg.inv(covariance)
    except np.linalg.LinAlgError:
        return None
    model, pose, own = found
    S = tangent_to_camera_frame(values.atPose3(X(0))) @ pose  # camera frame, per unit step
    theta = model.initial()
    focal = [i for i, n in enumerate(model.names)
             if n in ("f", "fx", "fy") and own[i] > SENSITIVITY_FOCAL * theta[i]]
    centre = [i for i, n in enumerate(model.names)
              if n in ("cx", "cy") and own[i] > SENSITIVITY_PX]
    d_focal = S[:, focal] @ (SENSITIVITY_FOCAL * theta[focal])
    sigma_focal = math.sqrt(max(float(d_focal @ info @ d_focal), 0.0))
    sigma_centre = SENSITIVITY_PX * math.sqrt(max(float(np.linalg.eigvalsh(
        S[:, centre].T @ info @ S[:, centre])[-1]), 0.0)) if centre else 0.0
    parts = []
    if sigma_centre > 1.0:
        parts.append(f"{SENSITIVITY_PX:g} px in the principal point by up to "
                     f"{sigma_centre:.2g} sigma (the data alone fix "
                     + ", ".join(f"{model.names[i]} to +- {own[i]:.2g} px" for i in centre)
                     + ", 3-sigma)")
    if sigma_focal > 1.0:
        parts.append(f"{100 * SENSITIVITY_FOCAL:g} % in the focal length by {sigma_focal:.2g} "
                     f"sigma (the data alone: +- {100 * max(own[i] / theta[i] for i in focal):.2g}"
                     " %)")
    if not parts:
        return None
    return ("the covariance takes the camera file's intrinsics as exact, and errors in them "
            "that these data cannot tell would move cam_from_base: an error of "
            + "; of ".join(parts) + "; trust the result no further than the camera file, "
            "or refine the intrinsics with more views (--refine-intrinsics)")


_AXES = {"x (right)": 0, "y (down)": 1, "z (forward)": 2}


def axis_name(v: FloatArray) -> str:
    """A camera-frame direction: its nearest axis when within 25 deg, else its components."""
    v = v / np.linalg.norm(v)
    i = int(np.argmax(np.abs(v)))
    if abs(v[i]) > math.cos(math.radians(25.0)):
        return f"the camera {list(_AXES)[i]} axis"
    return "[" + ", ".join(f"{c:+.2f}" for c in v) + "] (camera frame)"


def _best_normal(direction: FloatArray, rotation: bool, cam_from_base: gtsam.Pose3,
                 normals: FloatArray, distances: FloatArray, points: FloatArray
                 ) -> FloatArray | None:
    """Among normals within 45 deg of the mean mirror normal, the one whose image (at the
    median distance) adds the most information along ``direction`` (camera frame, [d_theta;
    d_t]), its own mirror marginalised; None when no candidate gives a valid view."""
    n = normals_around(mean_normal(normals))
    info, ok = view_information(cam_from_base, n, median(distances), points)
    if not ok.any():
        return None
    v = np.zeros(6)
    if rotation:
        v[:3] = direction
    else:
        v[3:] = direction
    gain = np.where(ok, np.einsum("i,cij,j->c", v, info, v), -np.inf)
    return n[int(np.argmax(gain))]


def weak_directions(covariance: FloatArray, cam_from_base: gtsam.Pose3, normals: FloatArray,
                    distances: FloatArray, points: FloatArray, units: str | None = None
                    ) -> list[str]:
    """Lines naming the poorly constrained attitude axis / position direction, with advice;
    a position's 1-sigma in the points' ``units`` (named when stated)."""
    return [w.text for w in weak_direction_records(covariance, cam_from_base, normals,
                                                   distances, points, units)]


def weak_direction_records(covariance: FloatArray, cam_from_base: gtsam.Pose3,
                           normals: FloatArray, distances: FloatArray, points: FloatArray,
                           units: str | None = None) -> list[WeakDirection]:
    """The weak directions of :func:`weak_directions` as records, each with its line."""
    out = []
    scale = max(float(np.linalg.norm(cam_from_base.inverse().translation())), 1e-12)
    for rotation, block, floor in ((True, covariance[:3, :3], math.radians(0.1)),
                                   (False, covariance[3:, 3:], 0.01 * scale)):
        vals, vecs = np.linalg.eigh(0.5 * (block + block.T))
        sd = np.sqrt(np.maximum(vals, 0.0))
        if sd[-1] <= floor or sd[-1] < WEAK_RATIO * max(sd[0], 1e-300):
            continue
        v = vecs[:, -1]
        size = (f"{math.degrees(sd[-1]):.2g} deg" if rotation
                else f"{sd[-1]:.3g}" + (f" {units}" if units else " (the points' unit)"))
        what = "attitude about" if rotation else "position along"
        ratio = float(sd[-1] / max(sd[0], 1e-300))
        line = (f"weak direction: the {what} {axis_name(v)} is known to {size} (1 sigma), "
                f"{ratio:.0f}x worse than the best-known one")
        best = _best_normal(v, rotation, cam_from_base, normals, distances, points)
        tilt = None
        if best is not None:
            mean = mean_normal(normals)
            tilt = math.degrees(math.acos(np.clip(best @ mean, -1.0, 1.0)))
            if tilt > 1.0:
                about = np.cross(mean, best)
                normal = ", ".join(f"{c:+.2f}" for c in best)
                line += (f"; to constrain it, add mirror poses tilted by about {tilt:.0f} deg "
                         f"about {axis_name(about)} (normal [{normal}])")
            else:
                line += "; more mirror poses facing the camera would constrain it most"
        out.append(WeakDirection(
            "attitude" if rotation else "position", _three(v), axis_name(v), float(sd[-1]),
            ratio, None if best is None else _three(best), tilt, line))
    return out


def _three(v: FloatArray) -> tuple[float, float, float]:
    return float(v[0]), float(v[1]), float(v[2])
