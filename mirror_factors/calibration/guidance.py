"""Guided capture: which mirror pose to take next, said as one instruction, and when to stop.

Given the current estimate (cam_from_base, the mirrors of the poses taken so far, the points
in the base frame, the camera, the pixel sigma), :func:`suggest` scores the mirror poses a
hand can reach from the current one -- tilted by 15, 30 or 45 deg in eight directions,
and/or moved 25 % closer or 30 % farther, within 50 deg of the mean mirror so far, every
reflected point in front of the mirror and inside the image -- by the Cramer-Rao bound
after adding each: the current information plus the candidate mirror's Fisher information
with the mirror's own three parameters eliminated (Schur complement). The one that most
shrinks the worst-known direction (the largest eigenvalue of the covariance scaled by the
per-axis targets) is said as one instruction ("tilt the mirror's top towards the camera by
about 30 deg"), with the axis it fixes; "done" once the 1-sigma of every direction (so of
every axis) is within the targets and the verdict is good, the 1-sigma judged with room for
its own error (:func:`done_ratio`: it is computed at the estimate, not at the truth, and
perhaps at an estimated pixel sigma), so that a capture does not stop just short.

Frames and conventions: everything in the camera frame (x right, y down, z forward); the
mirror normal points from the camera to the mirror (``n . x = d`` on the mirror, ``d > 0``);
the pose error is ``[d_theta; d_t]`` (``R <- Exp(d_theta) R``, ``t <- t + d_t``), as the
calibration's covariance. A mirror's attitude is given by two angles (as the simulator's):
``top`` = atan2(-n_y, n_z), positive when the mirror's top edge is nearer the camera than
its bottom edge, and ``side`` = asin(n_x), positive when its right edge (right in the image)
is nearer. The Fisher information uses the pinhole part of the camera (focal lengths; the
distortion changes it little) and the points' unit for positions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import gtsam
import numpy as np
from numpy.typing import NDArray

from mirror_factors.calibration.quality import axis_name
from mirror_factors.core.cameras import Camera
from mirror_factors.core.geometry import transform_points
from mirror_factors.core.information import view_information

FloatArray = NDArray[np.float64]
TILTS_DEG = (15.0, 30.0, 45.0)  # candidate tilts from the current mirror
DIRECTIONS = 8  # tilt directions (top/bottom, sides, diagonals)
DISTANCE_FACTORS = (0.75, 1.0, 1.3)  # candidate distances relative to the current one
MAX_FROM_MEAN_DEG = 50.0  # a hand keeps the mirror within this of where it has been
IMAGE_MARGIN_PX = 10.0
AXES = ("attitude about x", "attitude about y", "attitude about z",
        "position along x", "position along y", "position along z")
# The first poses, before any estimate: (top, side) in degrees relative to the first pose;
# three normals not in one plane fix cam_from_base.
OPENING_DEG = ((0.0, 0.0), (25.0, 0.0), (0.0, 25.0))
# "done" needs the worst ratio plus this many of its own 1-sigma within the targets
# (:func:`done_ratio`; one-sided: ~0.1 % of the estimates whose bound is just at the targets
# would say done where the truth's is over them; 2 left some of 100 simulated guided
# captures ending up to 1.03x a target)
DONE_CONFIDENCE = 3.0
# the fewest mirror poses that determine cam_from_base; whether their covariance holds is the
# calibration's verdict (its profile check of the fit's nonlinearity), which "done" needs
MIN_POSES = 3


@dataclass(frozen=True)
class Targets:
    """Per-axis 1-sigma targets: attitude in radians, position in the points' unit."""

    rotation: float
    position: float

    def vector(self) -> FloatArray:
        return np.array([self.rotation] * 3 + [self.position] * 3)


@dataclass
class Suggestion:
    """What to do next. ``done``: the targets are met and the verdict is good (the other
    fields then describe the state only). ``normal`` (3,) and ``distance``: the suggested
    mirror (camera frame); ``sigma`` / ``predicted`` (6,): the per-axis 1-sigma now and after
    the suggested pose (radians, points' unit); ``fixes``: the direction it improves most."""

    done: bool
    instruction: str
    sigma: FloatArray
    predicted: FloatArray | None = None
    normal: FloatArray | None = None
    distance: float | None = None
    fixes: str = ""
    top_deg: float = 0.0  # the tilt asked for (see the module docstring)
    side_deg: float = 0.0
    distance_factor: float = 1.0
    notes: list[str] = field(default_factory=list)


def mirror_angles(normal: FloatArray) -> tuple[float, float]:
    """``(top, side)`` in radians of mirror normals (..., 3): see the module docstring."""
    n = np.asarray(normal, dtype=float)
    return (np.arctan2(-n[..., 1], n[..., 2]),
            np.arcsin(np.clip(n[..., 0], -1.0, 1.0)))


def normal_from_angles(top: FloatArray | float, side: FloatArray | float) -> FloatArray:
    """The mirror normal (..., 3) of ``top`` and ``side`` angles (radians)."""
    top, side = np.asarray(top, dtype=float), np.asarray(side, dtype=float)
    return np.stack([np.sin(side), -np.sin(top) * np.cos(side), np.cos(top) * np.cos(side)],
                    axis=-1)


def visible(cam_from_base: gtsam.Pose3, normals: FloatArray, distances: FloatArray,
            points_in_base: FloatArray, camera: Camera, margin: float = IMAGE_MARGIN_PX
            ) -> NDArray[np.bool_]:
    """Per mirror (C,): every point in front of the mirror and its reflection inside the
    image by ``margin`` px. ``normals`` (C, 3), ``distances`` (C,), points (P, 3)."""
    p_cam = transform_points(cam_from_base, points_in_base)
    n = np.asarray(normals, dtype=float).reshape(-1, 3)
    d = np.asarray(distances, dtype=float).ravel()
    s = d[:, None] - n @ p_cam.T  # (C, P): > 0 for points on the camera's side
    reflected = p_cam[None] + 2.0 * s[..., None] * n[:, None, :]
    uv = camera.pixels_from_points(reflected.reshape(-1, 3))
    inside = camera.in_image(uv, -margin).reshape(s.shape)
    return (d > 0) & (s > 0).all(axis=1) & inside.all(axis=1)


def mirror_information(cam_from_base: gtsam.Pose3, normals: FloatArray, distances: FloatArray,
                       points_in_base: FloatArray, camera: Camera, pixel_sigma: float
                       ) -> FloatArray:
    """Fisher information (C, 6, 6) about ``[d_theta; d_t]`` of one image per mirror
    (``normals`` (C, 3), ``distances`` (C,)), its mirror's three parameters eliminated by the
    Schur complement, at ``pixel_sigma`` px (pinhole focal lengths): the core's
    :func:`~mirror_factors.core.information.view_information`, NaN where a point is behind
    the camera or the mirror."""
    fx, fy = camera.focal_lengths
    info, ok = view_information(cam_from_base, np.asarray(normals, dtype=float).reshape(-1, 3),
                                np.asarray(distances, dtype=float).ravel(),
                                np.asarray(points_in_base, dtype=float),
                                (fx / pixel_sigma, fy / pixel_sigma))
    info[~ok] = np.nan
    return info


def covariance_of(information: FloatArray) -> FloatArray:
    """The 6x6 covariance of an information matrix; infinite variances where it is
    singular (fewer than three mirrors)."""
    info = 0.5 * (information + information.T)
    vals, vecs = np.linalg.eigh(info)
    if vals[-1] <= 0 or vals[0] <= 1e-12 * vals[-1]:
        return np.full((6, 6), np.inf)
    return (vecs / vals) @ vecs.T


def per_axis_sigma(covariance: FloatArray) -> FloatArray:
    """The per-axis 1-sigma (6,) of a covariance of ``[d_theta; d_t]``."""
    return np.sqrt(np.maximum(np.diag(covariance), 0.0))


def worst_ratio(covariance: FloatArray, targets: Targets) -> float:
    """The 1-sigma of the worst-known direction in target units: the square root of the
    largest eigenvalue of the covariance scaled by the targets (1: exactly at the targets).
    It bounds every axis' 1-sigma over its target, and off-axis directions too."""
    D = targets.vector()
    S = np.asarray(covariance, dtype=float) / np.outer(D, D)
    if not np.all(np.isfinite(S)):
        return math.inf
    return math.sqrt(max(float(np.linalg.eigvalsh(0.5 * (S + S.T))[-1]), 0.0))


def targets_met(covariance: FloatArray, targets: Targets) -> bool:
    """Every direction's 1-sigma within the targets (so every axis' too): per-axis 1-sigma
    alone would let a direction between two axes stay up to sqrt(3)x a target."""
    return worst_ratio(covariance, targets) <= 1.0


def done_ratio(covariance: FloatArray, targets: Targets, cam_from_base: gtsam.Pose3,
               normals: FloatArray, distances: FloatArray, points_in_base: FloatArray,
               camera: Camera, pixel_sigma: float, sigma_dof: int | None = None,
               confidence: float = DONE_CONFIDENCE) -> float:
    """:func:`worst_ratio` of ``covariance`` made an upper bound that allows for its own
    error: the covariance is judged at the estimate ``cam_from_base``, not at the truth, and
    its pixel sigma may be estimated. How much the worst ratio of the bound of these mirrors
    (``normals`` (J, 3), ``distances`` (J,), camera frame) changes when cam_from_base moves
    by 1-sigma along each principal direction of ``covariance`` gives, to first order, the
    ratio's own 1-sigma from the pose's error (central differences, added in quadrature);
    ``sigma_dof``: the degrees of freedom of an estimated pixel sigma (None: it was given),
    whose relative 1-sigma ``1 / sqrt(2 dof)`` scales every 1-sigma alike. Returned: the
    ratio plus ``confidence`` times its 1-sigma (1: at the targets)."""
    ratio = worst_ratio(covariance, targets)
    if not math.isfinite(ratio):
        return math.inf
    pts = np.asarray(points_in_base, dtype=float)

    def bound_ratio(pose: gtsam.Pose3) -> float:
        info = mirror_information(pose, normals, distances, pts, camera, pixel_sigma)
        return worst_ratio(covariance_of(np.nansum(info, axis=0)), targets)

    at = bound_ratio(cam_from_base)
    if not math.isfinite(at) or at <= 0:
        return math.inf
    vals, vecs = np.linalg.eigh(0.5 * (covariance + covariance.T))
    R, t = cam_from_base.rotation(), cam_from_base.translation()
    slopes = []
    for val, vec in zip(vals, vecs.T, strict=True):
        e = math.sqrt(max(float(val), 0.0)) * vec
        up, down = (bound_ratio(gtsam.Pose3(gtsam.Rot3.Expmap(k * e[:3]) * R, t + k * e[3:]))
                    for k in (1.0, -1.0))
        slopes.append(0.5 * (up - down))
    relative = math.hypot(*slopes) / at  # the ratio's relative 1-sigma from the pose's error
    if sigma_dof is not None:
        relative = math.hypot(relative, 1.0 / math.sqrt(2.0 * max(sigma_dof, 1)))
    if not math.isfinite(relative):
        return math.inf
    return ratio * (1.0 + confidence * relative)


def candidates(normal: FloatArray, distance: float, mean_normal: FloatArray,
               reach_deg: float = MAX_FROM_MEAN_DEG
               ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The mirror poses a hand can reach from the current one (``normal`` (3,) at
    ``distance``): tilts of :data:`TILTS_DEG` in :data:`DIRECTIONS` directions and the
    untilted one, each at the :data:`DISTANCE_FACTORS`; the current pose itself and those
    more than ``reach_deg`` from ``mean_normal`` left out. Returns normals (C, 3),
    distances (C,) and the (top, side, distance factor) changes (C, 3), angles in radians."""
    top0, side0 = mirror_angles(normal)
    moves = [(0.0, 0.0)]
    for tilt in TILTS_DEG:
        for k in range(DIRECTIONS):
            phi = 2 * math.pi * k / DIRECTIONS
            moves.append((math.radians(tilt) * math.cos(phi), math.radians(tilt) * math.sin(phi)))
    rows = [(a, b, f) for a, b in moves for f in DISTANCE_FACTORS
            if not (a == 0.0 and b == 0.0 and f == 1.0)]
    change = np.array(rows)
    n = normal_from_angles(top0 + change[:, 0], side0 + change[:, 1])
    mean = np.asarray(mean_normal, dtype=float)
    mean = mean / np.linalg.norm(mean)
    keep = n @ mean >= math.cos(math.radians(reach_deg))
    return n[keep], distance * change[keep, 2], change[keep]


def _round5(deg: float) -> int:
    return int(5 * round(abs(deg) / 5.0))


def instruction(top_change: float, side_change: float, distance_factor: float,
                distance: float | None = None, units: str = "") -> str:
    """One sentence for a change of the mirror's ``top`` / ``side`` angles (radians) and of
    its distance (a factor; ``distance`` the new one, shown when given)."""
    parts = []
    top, side = math.degrees(top_change), math.degrees(side_change)
    if _round5(top):
        parts.append(f"tilt the mirror's top {'towards' if top > 0 else 'away from'} the "
                     f"camera by about {_round5(top)} deg")
    if _round5(side):
        parts.append(f"turn its right side (right in the image) "
                     f"{'towards' if side > 0 else 'away from'} the camera by about "
                     f"{_round5(side)} deg")
    if distance_factor < 0.9 or distance_factor > 1.1:
        where = "closer" if distance_factor < 1 else "farther away"
        at = "" if distance is None else f" (to about {distance:.3g}{' ' + units if units else ''})"
        parts.append(f"move the mirror {where}{at}")
    if not parts:
        return "hold the mirror as it is, a little differently"
    text = " and ".join(parts)
    return text[0].upper() + text[1:]


def worst_direction(covariance: FloatArray, targets: Targets) -> tuple[str, FloatArray]:
    """The worst-known direction relative to the targets: its name and its unit vector
    (6,) in ``[d_theta; d_t]``."""
    D = targets.vector()
    S = covariance / np.outer(D, D)
    vals, vecs = np.linalg.eigh(0.5 * (S + S.T))
    v = vecs[:, -1] * D
    rot, pos = v[:3] / targets.rotation, v[3:] / targets.position
    if np.linalg.norm(rot) >= np.linalg.norm(pos):
        return f"the attitude about {axis_name(v[:3])}", v / np.linalg.norm(v)
    return f"the position along {axis_name(v[3:])}", v / np.linalg.norm(v)


def _describe(sigma: FloatArray, units: str) -> str:
    rot = "/".join(f"{math.degrees(s):.2g}" for s in sigma[:3])
    pos = "/".join(f"{s:.3g}" for s in sigma[3:])
    return f"attitude x/y/z {rot} deg, position {pos}{' ' + units if units else ''}"


def suggest(cam_from_base: gtsam.Pose3, normals: FloatArray, distances: FloatArray,
            points_in_base: FloatArray, camera: Camera, pixel_sigma: float, targets: Targets,
            verdict: str = "good", covariance: FloatArray | None = None, units: str = "",
            reach_deg: float = MAX_FROM_MEAN_DEG, sigma_dof: int | None = None) -> Suggestion:
    """The next mirror pose (see the module docstring). ``normals`` (J, 3) and ``distances``
    (J,) are the mirrors of the poses taken so far, the last one the current; ``covariance``
    (6, 6): the calibration's (else the bound of these mirrors at ``pixel_sigma``);
    ``verdict``: the calibration's; ``units``: of the points (for the text); ``reach_deg``:
    how far from the mean mirror so far a suggestion may go; ``sigma_dof``: the degrees of
    freedom of ``pixel_sigma`` where it was estimated (see :func:`done_ratio`, which
    judges "done")."""
    normals = np.asarray(normals, dtype=float).reshape(-1, 3)
    distances = np.asarray(distances, dtype=float).ravel()
    pts = np.asarray(points_in_base, dtype=float)
    if covariance is None:
        info_now = np.nansum(mirror_information(cam_from_base, normals, distances, pts,
                                                camera, pixel_sigma), axis=0)
        covariance = covariance_of(info_now)
    else:
        covariance = np.asarray(covariance, dtype=float)
        info_now = np.linalg.pinv(0.5 * (covariance + covariance.T), hermitian=True)
    sigma = per_axis_sigma(covariance)
    enough = len(normals) >= MIN_POSES
    notes = []
    if targets_met(covariance, targets) and verdict == "good" and enough:
        upper = done_ratio(covariance, targets, cam_from_base, normals, distances, pts,
                           camera, pixel_sigma, sigma_dof)
        if upper <= 1.0:
            return Suggestion(True, "done: every direction is within the targets ("
                              + _describe(sigma, units) + ")", sigma)
        notes.append(f"the worst direction is at {worst_ratio(covariance, targets):.2f}x its "
                     f"target, {upper:.2f}x allowing for the estimate's own error: not done")
    mean = normals.mean(axis=0)
    cand_n, cand_d, change = candidates(normals[-1], float(distances[-1]), mean, reach_deg)
    ok = visible(cam_from_base, cand_n, cand_d, pts, camera)
    if verdict != "good":
        notes.append("the verdict is suspect: see the calibration's reasons")
    if not ok.any():
        return Suggestion(False, "Move the mirror so that the whole target shows in the image, "
                          "facing the camera more", sigma, notes=notes)
    cand_n, cand_d, change = cand_n[ok], cand_d[ok], change[ok]
    info = mirror_information(cam_from_base, cand_n, cand_d, pts, camera, pixel_sigma)
    D = targets.vector()
    scores = np.full(len(cand_n), np.inf)
    traces = np.full(len(cand_n), np.inf)
    for c in range(len(cand_n)):
        if not np.all(np.isfinite(info[c])):
            continue
        cov = covariance_of(info_now + info[c]) / np.outer(D, D)
        if not np.all(np.isfinite(cov)):
            continue
        vals = np.linalg.eigvalsh(0.5 * (cov + cov.T))
        scores[c], traces[c] = vals[-1], vals.sum()
    if not np.isfinite(scores).any():
        return Suggestion(False, "Tilt the mirror about another axis than before, by about "
                          "30 deg", sigma, notes=notes)
    best = min(range(len(cand_n)), key=lambda c: (round(scores[c], 9), traces[c]))
    predicted = per_axis_sigma(covariance_of(info_now + info[best]))
    fixes, _ = worst_direction(covariance, targets)
    text = instruction(change[best, 0], change[best, 1], change[best, 2], float(cand_d[best]),
                       units)
    if not enough and targets_met(covariance, targets):
        notes.append(f"at least {MIN_POSES} poses are needed to determine the calibration")
    return Suggestion(False, f"{text}: it fixes {fixes}", sigma, predicted, cand_n[best],
                      float(cand_d[best]), fixes, math.degrees(change[best, 0]),
                      math.degrees(change[best, 1]), float(change[best, 2]), notes)


def opening(poses_taken: int) -> str:
    """The instruction for the first poses, before there is an estimate: facing the camera,
    then tilted about two different axes (:data:`OPENING_DEG`), each said relative to the
    pose before."""
    if poses_taken == 0:
        return "Hold the mirror facing the camera so that the whole target shows in the image"
    k = min(poses_taken, len(OPENING_DEG) - 1)
    top, side = OPENING_DEG[k]
    prev_top, prev_side = OPENING_DEG[k - 1]
    if poses_taken >= len(OPENING_DEG):
        return ("Tilt the mirror about another axis than before, by about 25 deg, keeping the "
                "target in view")
    return instruction(math.radians(top - prev_top), math.radians(side - prev_side), 1.0)
