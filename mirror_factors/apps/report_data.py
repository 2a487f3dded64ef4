"""A result file read once for the report: its solution (pose, points, mirrors, outliers)
parsed and validated, each image's reprojection, and the images decoded once (in full for
the PNG overlays, reduced for the page). Both writers of the report,
:mod:`mirror_factors.apps.report` (PNGs, markdown) and
:mod:`mirror_factors.apps.report_html` (the page), draw from one :class:`CameraData`.

Frames: ``cam_from_base`` 4x4 (``p_C = R p_B + t``), points in the base frame, mirror
planes ``{x : normal . x = distance}`` in the camera frame, pixels raw image pixels.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mirror_factors.calibration.observations import ObservationSet
from mirror_factors.core.cameras import Camera
from mirror_factors.core.geometry import plane_from_normal_distance
from mirror_factors.core.projection import BatchProjector, reproject_images
from mirror_factors.errors import InputError


def pose_matrix(entry: Any, where: str = "cam_from_base") -> np.ndarray:
    """The 4x4 matrix of a result file's pose entry, validated."""
    if not isinstance(entry, dict):
        raise InputError(f"{where}: expected an object with rotation and translation")
    try:
        R = np.asarray(entry["rotation"], dtype=float).reshape(3, 3)
        t = np.asarray(entry["translation"], dtype=float).reshape(3)
    except (KeyError, TypeError, ValueError, OverflowError):
        raise InputError(f"{where}: rotation must be 3x3 and translation 3 numbers") from None
    if not (np.all(np.isfinite(R)) and np.all(np.isfinite(t))
            and np.allclose(R @ R.T, np.eye(3), atol=1e-6)):
        raise InputError(f"{where}: not a finite rigid transform")
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


@dataclass(frozen=True)
class ImageReprojection:
    """One image of a result: point ``ids`` (k,), ``observed`` and ``predicted`` pixels
    (k, 2) (NaN where not predictable), ``outlier`` flags (k,), whether it was ``used``."""

    name: str
    ids: list[str]
    observed: np.ndarray
    predicted: np.ndarray
    outlier: np.ndarray
    used: bool
    path: str | None


@dataclass(frozen=True)
class Solution:
    """A result file's solution, parsed and validated once. ``cam_from_base`` (4x4);
    ``points_in_base``: every point id of the observation file and of the result's
    reconstructed ``points`` (which override the file's) with its position (3,; None where
    neither has one); ``mirrors`` the result's entries, one per image, in order; ``used``
    the images whose mirror was used and has a plane, with its unit ``normals`` (u, 3) and
    ``distances`` (u,); ``outliers`` the (image, point id) pairs flagged."""

    cam_from_base: np.ndarray
    points_in_base: dict[str, np.ndarray | None]
    mirrors: list[dict[str, Any]]
    used: list[int]
    normals: np.ndarray
    distances: np.ndarray
    outliers: frozenset[tuple[str, str]]


def parse_solution(result: dict[str, Any], obs: ObservationSet) -> Solution:
    """The :class:`Solution` of a result file's entry for the observations ``obs``; an
    :class:`InputError` naming the field where it is malformed or not for ``obs``."""
    T = pose_matrix(result.get("cam_from_base"))
    raw = result.get("outliers") or []
    if not (isinstance(raw, list) and all(isinstance(o, list) and len(o) == 2
                                          and all(isinstance(x, str) for x in o) for o in raw)):
        raise InputError("result: outliers must be a list of [image, point id] pairs")
    points = {k: (np.asarray(v, dtype=float) if v is not None else None)
              for k, v in obs.points_in_base.items()}
    found = result.get("points") or {}
    if not isinstance(found, dict):
        raise InputError("result: points must be an object of id -> {position}")
    for pid, entry in found.items():
        try:
            points[pid] = np.asarray(entry["position"], dtype=float).reshape(3)
        except (KeyError, TypeError, ValueError, OverflowError):
            raise InputError(f"result: points.{pid}: expected a position of 3 numbers") from None
    mirrors = result.get("mirrors", [])
    if not isinstance(mirrors, list) or not all(isinstance(m, dict) for m in mirrors):
        raise InputError("result: mirrors must be a list of objects")
    if len(mirrors) != len(obs.images):
        raise InputError(f"the result has {len(mirrors)} mirrors, the observation file "
                         f"{len(obs.images)} images: not the same calibration")
    for img, mirror in zip(obs.images, mirrors, strict=True):
        if mirror.get("image") != img.name:
            raise InputError(f"result mirror '{mirror.get('image')}' does not match image "
                             f"'{img.name}'")
    used = [j for j, m in enumerate(mirrors) if m.get("used") and m.get("normal") is not None]
    try:
        normals = np.array([np.asarray(mirrors[j]["normal"], dtype=float).reshape(3)
                            for j in used]).reshape(-1, 3)
        distances = np.array([float(mirrors[j]["distance"]) for j in used])
    except (KeyError, TypeError, ValueError, OverflowError):
        raise InputError("result: a used mirror needs a finite normal (3) and distance") from None
    size = np.linalg.norm(normals, axis=1)
    if not (np.all(np.isfinite(normals)) and np.all(np.isfinite(distances))
            and np.all(size > 0)):
        raise InputError("result: a used mirror needs a finite normal (3) and distance")
    return Solution(T, points, mirrors, used, normals / size[:, None], distances,
                    frozenset(tuple(o) for o in raw))


def result_camera(result: dict[str, Any], obs: ObservationSet) -> Camera:
    """The camera of a result: its refined ``camera`` when it has one (the intrinsics the
    pose was estimated with), else the observation file's."""
    block = result.get("camera")
    if block is None:
        return obs.camera
    return Camera.from_dict(block, "result: camera")


def _labels(result: dict[str, Any], obs: ObservationSet) -> dict[str, int]:
    """The result's ``initializer.labels`` (image -> index into the file's symmetries)."""
    init = result.get("initializer")
    labels = init.get("labels", {}) if isinstance(init, dict) else {}
    if not (isinstance(labels, dict) and all(
            type(k) is int and 0 <= k <= len(obs.symmetries) for k in labels.values())):
        raise InputError("result: initializer.labels must map image names to 1.."
                         f"{len(obs.symmetries)} (the observation file's symmetries)")
    return labels


def reprojections(result: dict[str, Any], obs: ObservationSet,
                  solution: Solution | None = None, camera: Camera | None = None
                  ) -> list[ImageReprojection]:
    """Per image, the observed and predicted pixels of a result file's solution (parsed
    here unless given), projected with :func:`result_camera` (read here unless given; a
    symmetric target's images relabelled as the result's initializer settled them)."""
    from initializers.labels import relabelled  # the initializer: only when reprojecting

    obs = relabelled(obs, _labels(result, obs))
    sol = solution if solution is not None else parse_solution(result, obs)
    camera = camera if camera is not None else result_camera(result, obs)
    project = BatchProjector(camera.calibration())
    points = sol.points_in_base
    rows = {j: [i for i, pid in enumerate(obs.images[j].point_ids)
                if points.get(pid) is not None] for j in sol.used}
    planes = np.array([plane_from_normal_distance(n, float(d)).planeCoefficients()
                       for n, d in zip(sol.normals, sol.distances, strict=True)]).reshape(-1, 4)
    predicted = reproject_images(sol.cam_from_base, planes, [
        np.array([points[obs.images[j].point_ids[i]] for i in rows[j]]).reshape(-1, 3)
        for j in sol.used], project)
    by_image = dict(zip(sol.used, predicted, strict=True))
    out = []
    for j, (img, mirror) in enumerate(zip(obs.images, sol.mirrors, strict=True)):
        pred = np.full((len(img.point_ids), 2), np.nan)
        if j in by_image:
            pred[rows[j]] = by_image[j]
        flags = np.array([(img.name, pid) in sol.outliers for pid in img.point_ids])
        out.append(ImageReprojection(img.name, img.point_ids, img.pixels, pred, flags,
                                     bool(mirror.get("used")), img.path))
    return out


class Images:
    """The images of a result's observations (by image index), each read from disk at most
    once: in full where :meth:`keep` asked for it (the PNG overlays), else decoded reduced
    to what the page asks for (JPEG's 1/2, 1/4, 1/8 decoding: 4x faster)."""

    def __init__(self, reps: list[ImageReprojection], folder: Path, full_side: int) -> None:
        self.reps, self.folder, self.full_side = reps, folder, full_side
        self.kept: dict[int, np.ndarray | None] = {}

    def path(self, i: int) -> Path | None:
        """Where image ``i`` is (relative paths from the observation file's folder)."""
        p = self.reps[i].path
        if not p:
            return None
        return Path(p) if Path(p).is_absolute() else self.folder / p

    def keep(self, indices: Iterable[int]) -> None:
        """Read these images in full (BGR) and keep them."""
        import cv2

        for i in indices:
            if i not in self.kept and (p := self.path(i)) is not None:
                self.kept[i] = cv2.imread(str(p), cv2.IMREAD_COLOR)

    def full(self, i: int) -> np.ndarray | None:
        """Image ``i`` in full (BGR); None when it has no path or cannot be read."""
        self.keep([i])
        return self.kept.get(i)

    def reduced(self, i: int, max_side: int) -> np.ndarray | None:
        """Image ``i`` (BGR) with its longer side at most ``max_side`` px; None as
        :meth:`full`."""
        import cv2

        if i in self.kept:
            img = self.kept[i]
        else:
            p = self.path(i)
            if p is None:
                return None
            flag = cv2.IMREAD_COLOR
            for factor, reduced in ((8, cv2.IMREAD_REDUCED_COLOR_8),
                                    (4, cv2.IMREAD_REDUCED_COLOR_4),
                                    (2, cv2.IMREAD_REDUCED_COLOR_2)):
                if self.full_side / factor >= max_side:
                    flag = reduced
                    break
            img = cv2.imread(str(p), flag)
        if img is None:
            return None
        scale = max_side / max(img.shape[:2])
        if scale < 1.0:
            img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        return img


@dataclass
class CameraData:
    """One camera's result as both writers of the report draw it: the ``result`` entry, its
    observations ``obs`` (from ``obs_folder``), the parsed ``solution``, the per-image
    reprojections ``reps`` with the ``camera`` they were projected with, and the
    ``images``."""

    result: dict[str, Any]
    obs: ObservationSet
    obs_folder: Path
    solution: Solution
    reps: list[ImageReprojection]
    camera: Camera
    images: Images

    @property
    def cam_from_base(self) -> np.ndarray:
        return self.solution.cam_from_base

    @property
    def unit(self) -> str:
        u = self.result.get("units")
        return u if isinstance(u, str) else ""


def camera_data(result: dict[str, Any], obs: ObservationSet, obs_path: Path) -> CameraData:
    """One camera's result entry parsed once, with its reprojections."""
    solution = parse_solution(result, obs)
    camera = result_camera(result, obs)
    reps = reprojections(result, obs, solution, camera)
    return CameraData(result, obs, obs_path.parent, solution, reps, camera,
                      Images(reps, obs_path.parent, max(camera.width, camera.height)))
