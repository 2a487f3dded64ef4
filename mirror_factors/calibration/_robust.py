"""The robust stage of the pipeline: mirror refits, the chi-square outlier test, the
re-admission of inliers and the images that cannot be trusted.

Private to the calibration's stages (:mod:`mirror_factors.calibration.stages`); the
outlier test, the re-admission and the mirror refits share one gate on the residual norm
(:func:`~mirror_factors.calibration.statistics.mixture_gate`, 99.9 %). Each function returns
a new :class:`~mirror_factors.calibration.problem.Problem` (and new values) rather than
changing the ones it is given.
"""

from __future__ import annotations

from dataclasses import replace

import gtsam
import numpy as np
from gtsam.symbol_shorthand import M, X
from numpy.typing import NDArray

from mirror_factors.calibration.problem import Problem, image_residuals
from mirror_factors.calibration.statistics import (
    CHI2_1DOF_999,
    OutlierGate,
    chi2_gate,
    mixture_gate,
    sigma_from_norms,
)
from mirror_factors.core.geometry import (
    normal_distance_from_plane,
    plane_from_normal_distance,
    transform_points,
)
from mirror_factors.core.kernels import VectorKernel
from mirror_factors.core.mirror_fit import mirror_from_rays, robust_mirror
from mirror_factors.core.projection import BatchProjector, reflected_projection

FloatArray = NDArray[np.float64]
MAX_MEAN_LEVERAGE = 0.25  # beyond (images of fewer than ~6 points), the chi-square gate


def robust_kernel(name: str) -> VectorKernel | None:
    """The robust kernel (tuning constants of 95 % efficiency under Gaussian noise)."""
    if name in ("auto", "cauchy"):
        return VectorKernel("cauchy", 2.3849)
    if name == "huber":
        return VectorKernel("huber", 1.345)
    return None


def _other_pair_fits(problem: Problem, values: gtsam.Values, j: int) -> bool:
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
        fit = mirror_from_rays(pts, problem.camera.normalized_from_pixels(img.pixels[rows]))
        if fit is None:
            return True
        r = _gaussian_mirror(problem, values, j, rows, plane_from_normal_distance(*fit))
        if float(np.sum(r**2)) <= CHI2_1DOF_999 * problem.pixel_sigma**2:
            return True
    return False


def drop_weak_images(problem: Problem, values: gtsam.Values,
                     outliers: list[tuple[str, str]] = ()) -> tuple[Problem, list[str]]:
    """Drop images whose inlier known points cannot fix a mirror (fewer than 2), and those
    left with 2 of 3 by the outlier test where another pair fits as well
    (:func:`_other_pair_fits`): the outlier might be one of the two kept. Returns the
    problem without them and a line for each."""
    rejected = {name for name, _ in outliers}
    notes = []
    for j, img in enumerate(problem.obs.images):
        if not problem.used[j]:
            continue
        k = len(problem.known_rows(j))
        if k < 2:
            problem = problem.with_used(j, False)
            notes.append(f"image '{img.name}' dropped: fewer than 2 inlier known points")
        elif k == 2 and img.name in rejected and _other_pair_fits(problem, values, j):
            problem = problem.with_used(j, False)
            notes.append(f"image '{img.name}' dropped: its outlier cannot be told from "
                         "its other points")
    return problem, notes


def refit_mirrors(problem: Problem, values: gtsam.Values, kernel: VectorKernel | None,
                  gate: float, residuals: list[FloatArray] | None = None
                  ) -> tuple[Problem, gtsam.Values, int]:
    """Mirrors of suspicious images re-chosen robustly given the current cam_from_base.

    An image's analytical mirror comes from its own P3P, which an outlier among its few
    points corrupts, and a robust solve started there can stay in that basin. For every image
    with a residual norm above ``gate`` (px), :func:`robust_mirror` also tries the mirror
    of every pair of its points. Images the initializer could not use (2 known points) get a
    mirror here too. Returns the problem (those images used), the values with the new
    mirrors (a copy) and the number of mirrors changed or added. ``residuals``: the
    :func:`~mirror_factors.calibration.problem.image_residuals` at ``values``, where made.
    """
    obs = problem.obs
    if residuals is None:
        residuals = image_residuals(problem, values)
    values = gtsam.Values(values)
    changed = 0
    pose = values.atPose3(X(0))
    focal = 0.5 * sum(problem.camera.focal_lengths)
    scale = focal / problem.pixel_sigma
    if kernel is None:
        def cost(r):
            return float(np.sum(np.where(np.isfinite(r), (scale * r) ** 2, 1e30)))
    else:
        def cost(r):
            finite = np.isfinite(r)
            return float(np.sum(np.where(finite, kernel.loss(scale * np.where(finite, r, 0.0)),
                                         1e30)))
    for j, img in enumerate(obs.images):
        if problem.used[j] and not np.any(~(residuals[j] <= gate) & problem.active[j]):
            continue  # every active observation fits
        rows = [i for i, pid in enumerate(img.point_ids) if obs.points_in_base[pid] is not None]
        if len(rows) < 2:
            continue
        if j in problem.excluded or (not problem.used[j] and len(rows) >= 3):
            continue  # the initializer had a reason (collinear, no solution, a repeat)
        pts = transform_points(pose, np.array([obs.points_in_base[img.point_ids[i]]
                                               for i in rows]))
        xy = problem.camera.normalized_from_pixels(img.pixels[rows])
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
            problem = problem.with_used(j, True)
    return problem, values, changed


def reject_outliers(problem: Problem, values: gtsam.Values, gate: float,
                    residuals: list[FloatArray] | None = None
                    ) -> tuple[Problem, list[tuple[str, str]]]:
    """The problem without the observations whose residual norm is above ``gate`` (px), and
    those (image name, point id); ``residuals`` as :func:`refit_mirrors`'."""
    if residuals is None:
        residuals = image_residuals(problem, values)
    outliers = []
    active = []
    for j, r in enumerate(residuals):
        img = problem.obs.images[j]
        with np.errstate(invalid="ignore"):
            bad = np.isinf(r) | (np.isfinite(r) & (r > gate))
        bad &= problem.active[j]
        active.append(problem.active[j] & ~bad)
        outliers += [(img.name, img.point_ids[i]) for i in np.flatnonzero(bad)]
    return replace(problem, active=tuple(active)), outliers


def _gaussian_mirror(problem: Problem, values: gtsam.Values, j: int, rows: NDArray[np.intp],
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


def reinstate(problem: Problem, values: gtsam.Values, outliers: list[tuple[str, str]],
              gate: float) -> tuple[Problem, list[tuple[str, str]]]:
    """Give back the flagged known-point observations of images that pass the test whole.

    A robust kernel prefers to explain an image's noise by one large residual (the mirror
    fits the other points closely), so at the robust estimate an inlier can fail the
    outlier test. An image whose residual norms are all within ``gate`` (px) after a plain
    least-squares refit of its mirror on all its known points, cam_from_base fixed, had
    none: they are active again. Returns the problem and the outliers that remain.
    """
    obs = problem.obs
    flagged: dict[str, set[str]] = {}
    for name, pid in outliers:
        flagged.setdefault(name, set()).add(pid)
    back: set[tuple[str, str]] = set()
    active = list(problem.active)
    for j, img in enumerate(obs.images):
        ids = flagged.get(img.name)
        if not ids or not problem.used[j] or not values.exists(M(j)):
            continue
        rows = np.array([i for i, pid in enumerate(img.point_ids)
                         if obs.points_in_base[pid] is not None
                         and (problem.active[j][i] or pid in ids)], dtype=np.intp)
        if len(rows) < 3 or not all(obs.points_in_base[pid] is not None for pid in ids):
            continue
        if np.all(_gaussian_mirror(problem, values, j, rows) <= gate):
            active[j] = active[j].copy()
            for i, pid in enumerate(img.point_ids):
                if pid in ids:
                    active[j][i] = True
                    back.add((img.name, pid))
    return replace(problem, active=tuple(active)), [o for o in outliers if o not in back]


def _active_norms(problem: Problem, residuals: list[FloatArray]) -> FloatArray:
    """The finite residual norms (px) of the active observations of the used images."""
    return np.concatenate([r[a & np.isfinite(r)] for j, (r, a) in
                           enumerate(zip(residuals, problem.active, strict=True))
                           if problem.used[j]])


def robust_sigma(problem: Problem, values: gtsam.Values,
                 residuals: list[FloatArray] | None = None) -> float | None:
    """Per-axis pixel sigma from the median residual norm of the active observations
    (:func:`~mirror_factors.calibration.statistics.sigma_from_norms`); ``residuals`` as
    :func:`refit_mirrors`'."""
    if residuals is None:
        residuals = image_residuals(problem, values)
    return sigma_from_norms(_active_norms(problem, residuals), values.dim())


def _mirror_leverages(problem: Problem, values: gtsam.Values, j: int) -> FloatArray:
    """Per observation of image j, its leverage on its own mirror (the mean of the 2x2
    diagonal block of the hat matrix of the mirror's 3 parameters over the active known
    points; 0 elsewhere): a residual's variance is ``sigma^2 (1 - h)``."""
    img = problem.obs.images[j]
    h = np.zeros(len(img.point_ids))
    rows = problem.known_rows(j)
    if len(rows) < 2:
        return h
    plane = values.atOrientedPlane3(M(j))
    pts = np.array([problem.obs.points_in_base[img.point_ids[i]] for i in rows])
    _, valid, H = reflected_projection(values.atPose3(X(0)).matrix(),
                                       plane.planeCoefficients(), pts,
                                       BatchProjector(problem.calibration),
                                       plane.normal().basis())
    A = H["plane"][valid]  # (k, 2, 3)
    if len(A) < 2:
        return h
    info = np.einsum("kia,kib->ab", A, A)
    try:
        inv = np.linalg.inv(info)
    except np.linalg.LinAlgError:
        return h
    lev = 0.5 * np.einsum("kia,ab,kib->k", A, inv, A)
    h[np.asarray(rows)[valid]] = np.clip(lev, 0.0, 0.95)
    return h


def standardized_norms(problem: Problem, values: gtsam.Values,
                       residuals: list[FloatArray] | None = None
                       ) -> tuple[FloatArray, float]:
    """The finite residual norms (px) of the active observations of the used images, each
    divided by ``sqrt(1 - h)`` of its leverage ``h`` on its mirror (residuals of very
    different variances would look heavy-tailed together), and the mean leverage;
    ``residuals`` as :func:`refit_mirrors`'."""
    if residuals is None:
        residuals = image_residuals(problem, values)
    out, lev = [], []
    for j, (r, a) in enumerate(zip(residuals, problem.active, strict=True)):
        if problem.used[j]:
            keep = a & np.isfinite(r)
            h = _mirror_leverages(problem, values, j)[keep]
            out.append(r[keep] / np.sqrt(1.0 - h))
            lev.append(h)
    if not out:
        return np.zeros(0), 0.0
    return np.concatenate(out), float(np.mean(np.concatenate(lev)))


def outlier_gate(problem: Problem, values: gtsam.Values, stated_kept: bool,
                 residuals: list[FloatArray] | None = None) -> OutlierGate:
    """The gate of the outlier test from the active residual norms standardized by their
    leverage (:func:`standardized_norms`; the degrees of freedom of the shared variables
    corrected as :func:`~mirror_factors.calibration.statistics.sigma_from_norms` does), by
    :func:`~mirror_factors.calibration.statistics.mixture_gate` started at the sigma in
    use, gross errors uniform over the camera's image. Where the mirrors take more than
    :data:`MAX_MEAN_LEVERAGE` of the residual space (a few points per image: a robust fit
    passes a mirror through the good points of an image with a gross error, and the
    residuals' shape says little about the errors' tail), the 99.9 % chi-square gate at
    the sigma in use. Where that sigma is a stated one the residuals agree with
    (``stated_kept``), never below that chi-square gate: the user's word on the noise.
    ``residuals`` as :func:`refit_mirrors`'."""
    cam = problem.camera
    norms, leverage = standardized_norms(problem, values, residuals)
    if leverage > MAX_MEAN_LEVERAGE:
        return chi2_gate(problem.pixel_sigma)
    shared = values.dim() - 3 * sum(1 for j in range(len(problem.used))
                                    if problem.used[j] and values.exists(M(j)))
    gate = mixture_gate(norms, max(shared, 0), problem.pixel_sigma,
                        float(cam.width * cam.height))
    floor = chi2_gate(problem.pixel_sigma).gate
    if stated_kept and gate.gate < floor:
        gate = replace(gate, gate=floor)
    return gate
