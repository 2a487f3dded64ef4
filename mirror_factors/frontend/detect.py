"""From frames to observations: one function per kind of target.

Each takes an iterable of grey frames (:func:`mirror_factors.frontend.frames.frames`) and
returns a :class:`Detection`: the base-frame points, one entry per frame with a usable
detection, the warnings, and a line saying how the correspondences were found.
:func:`observation_set` turns it into observations (an observation file when written).
"""

from __future__ import annotations

import os
from collections import deque
from collections.abc import Callable, Iterable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mirror_factors.core.cameras import Camera
from mirror_factors.core.observations import ImageObservations, ObservationSet
from mirror_factors.core.repeats import AUTO_REPEAT_SIGMA, repeated_images
from mirror_factors.errors import InputError
from mirror_factors.frontend.fiducials import Fiducials
from mirror_factors.frontend.frames import Frame, relpath
from mirror_factors.frontend.targets import (
    CharucoTarget,
    ChessboardTarget,
    board_view,
    find_charuco_mirrored,
    settle_orderings,
)
from mirror_factors.frontend.tracking import track_aruco, track_points
from mirror_factors.frontend.zhang import intrinsics_from_mirror_views, rough_camera

Progress = Callable[[int], object] | None


@dataclass
class FrameDetection:
    """One frame's pixels: ``observations`` maps point id to raw pixel (2,)."""

    name: str
    path: str
    observations: dict[str, np.ndarray]


@dataclass
class Detection:
    """``points`` (id -> base-frame [x, y, z] or None), the frames kept, warnings, method;
    ``camera``: intrinsics estimated from the views (when none were given), to refine."""

    points: dict[str, list[float] | None]
    frames: list[FrameDetection]
    warnings: list[str] = field(default_factory=list)
    method: str = ""
    camera: Camera | None = None
    symmetries: list[dict[str, str]] = field(default_factory=list)  # see ObservationSet


def _estimate_camera(detection: Detection, size: tuple[int, int] | None) -> None:
    """Zhang's intrinsics from the detected planar target (no camera given)."""
    if size is None or not detection.frames:
        return
    ids = [pid for pid, p in detection.points.items() if p is not None]
    views, points = [], []
    for f in detection.frames:
        seen = [pid for pid in ids if pid in f.observations]
        if len(seen) >= 6:
            views.append(np.array([f.observations[pid] for pid in seen]))
            points.append(np.array([detection.points[pid] for pid in seen]))
    if not views:
        return
    result = intrinsics_from_mirror_views(points, views, *size)
    detection.camera = result.camera
    detection.warnings += result.warnings
    detection.method += (f"; intrinsics by Zhang's method on the mirror views "
                         f"({result.rms_px:.2f} px), refined by calibrate")


def _frame_size(frames: Iterable[Frame], seen: list[tuple[int, int]],
                camera: Camera | None = None) -> Iterable[Frame]:
    """The frames, the first one's (width, height) appended to ``seen``; every frame must
    have the camera's size (intrinsics of another resolution would be silently wrong)."""
    for frame in frames:
        h, w = frame[2].shape[:2]
        if not seen:
            seen.append((w, h))
        if camera is not None and (w, h) != (camera.width, camera.height):
            raise InputError(f"{frame[0]}: the image is {w}x{h} px but the camera is "
                             f"{camera.width}x{camera.height}: intrinsics of another "
                             "resolution")
        yield frame


WRONG_SIZE_FRAMES = 3  # frames showing only a grid one corner smaller a side: a wrong size


def _wrong_size(target: ChessboardTarget, frames: list[str]) -> str:
    c, r = target.cols - 1, target.rows - 1
    shown = ", ".join(frames[:3]) + (f" and {len(frames) - 3} more" if len(frames) > 3 else "")
    return (f"no {target.cols}x{target.rows} chessboard found, but a {c}x{r} grid in "
            f"{len(frames)} frame(s) ({shown}): --chessboard COLSxROWS counts inner corners "
            f"(squares minus one a side): pass --chessboard {c}x{r}")


def _portrait_grid(target: ChessboardTarget, frame: FrameDetection) -> str:
    """Where P1 and the axes are when the grid is given with fewer columns than rows (a
    10x7 board given as 7x10 is found, and its base frame turned by 90 deg)."""
    px = frame.observations
    c, r = target.cols, target.rows

    def at(pid: str) -> str:
        return f"({px[pid][0]:.0f}, {px[pid][1]:.0f})"

    return (f"the grid is {c}x{r} (fewer corners per row than rows): x runs from P1 to P2 "
            f"along the {c}-corner side, y from P1 to P{c + 1} along the {r}-corner side; in "
            f"'{frame.name}' P1 is at pixel {at('P1')}, P2 at {at('P2')}, P{c + 1} at "
            f"{at(f'P{c + 1}')}. If the board was meant as {r}x{c}, pass --chessboard "
            f"{r}x{c} (the base frame turns by 90 deg)")


def detect_chessboard(frames: Iterable[Frame], target: ChessboardTarget,
                      camera: Camera | None, progress: Progress = None,
                      workers: int | None = None) -> Detection:
    """Chessboard corners in every frame, ordered onto ``P1..`` (see ``targets``), the
    frames detected in parallel on ``workers`` threads (default: one per core).

    Without ``camera``, orderings are told apart with a rough pinhole guess (handedness does
    not depend on the focal length) and the intrinsics are then estimated from the views
    (:mod:`~mirror_factors.frontend.zhang`)."""
    warnings: list[str] = []
    views = []
    size: list[tuple[int, int]] = []
    guess = camera
    # OpenCV's detector releases the GIL: frames are detected on a thread each, at most
    # 2 per worker decoded ahead, results taken in frame order
    workers = workers or os.cpu_count() or 1
    pending: deque[tuple[str, list[tuple[int, int]], Future]] = deque()
    other: list[str] = []  # frames that show a grid of one corner less a side, and no board

    def collect(limit: int) -> None:
        while len(pending) > limit:
            name, seen, future = pending.popleft()
            view = future.result()
            if view is not None:
                views.append(view)
            elif seen:
                other.append(name)
                warnings.append(f"{name}: no {target.cols}x{target.rows} chessboard, but a "
                                f"{seen[0][0]}x{seen[0][1]} grid of inner corners")
            else:
                warnings.append(f"{name}: no mirror view of the {target.cols}x{target.rows} "
                                "chessboard found")
            if progress:
                progress(1)
            if not views and len(other) >= WRONG_SIZE_FRAMES:
                raise InputError(_wrong_size(target, other))

    pool = ThreadPoolExecutor(max_workers=workers)
    try:
        for name, path, gray in _frame_size(frames, size, camera):
            if guess is None:
                guess = rough_camera(gray.shape[1], gray.shape[0])
            seen: list[tuple[int, int]] = []
            pending.append((name, seen, pool.submit(board_view, name, path, gray, target,
                                                    guess, seen)))
            collect(2 * workers)
        collect(0)
    finally:  # an early stop leaves the frames decoded ahead undone
        pool.shutdown(wait=True, cancel_futures=True)
    if not views and other:
        raise InputError(_wrong_size(target, other))
    kept = settle_orderings(views, target, warnings) if views else []
    points = {pid: p.tolist() for pid, p in zip(target.ids, target.points(), strict=True)}
    found = [FrameDetection(v.name, v.path, dict(zip(target.ids, v.corners[order],
                                                     strict=True)))
             for v, order in kept]
    if found and target.cols < target.rows:
        warnings.append(_portrait_grid(target, found[0]))
    how = ("colour of the first square" if target.colour_breaks_symmetry
           else "the geometry in calibrate (the file's symmetries)")
    detection = Detection(points, found, warnings,
                          f"orderings by reflected PnP handedness, 180 deg symmetry by {how}",
                          symmetries=target.symmetries())
    if camera is None:
        _estimate_camera(detection, size[0] if size else None)
    return detection


def detect_charuco(frames: Iterable[Frame], target: CharucoTarget,
                   progress: Progress = None, estimate_camera: bool = False,
                   camera: Camera | None = None) -> Detection:
    """ChArUco corners, their ids decoded in the flipped image and their pixels refined over
    the marker-free part of each corner's window (``targets.find_charuco_mirrored``);
    ``estimate_camera``: the intrinsics from the views (Zhang's method); ``camera``: the
    given one (its size is checked against the frames; the corners are refined through its
    lens)."""
    warnings: list[str] = []
    points = {f"C{i}": p.tolist() for i, p in enumerate(target.points())}
    found = []
    size: list[tuple[int, int]] = []
    for name, path, gray in _frame_size(frames, size, camera):
        hit = find_charuco_mirrored(gray, target, camera=camera)
        if hit is None:
            warnings.append(f"{name}: no mirrored ChArUco board found")
        else:
            ids, px = hit
            found.append(FrameDetection(name, path, {f"C{i}": uv for i, uv in
                                                     zip(ids, px, strict=True)}))
        if progress:
            progress(1)
    detection = Detection(points, found, warnings, "ChArUco ids decoded in the flipped image, "
                          "corners refined clear of the markers")
    if estimate_camera:
        _estimate_camera(detection, size[0] if size else None)
    return detection


def _first_frame_inside(frames: Iterable[Frame], fiducials: Fiducials) -> Iterable[Frame]:
    """The frames; the given first-frame pixels must lie inside the first frame."""
    for k, frame in enumerate(frames):
        if k == 0:
            h, w = frame[2].shape[:2]
            for pid, (u, v) in fiducials.first_frame.items():
                if not (0 <= u < w and 0 <= v < h):
                    raise InputError(f"first_frame.{pid}: [{u:g}, {v:g}] is outside the first "
                                     f"frame ({w}x{h} px)")
        yield frame


def detect_fiducials(frames: Iterable[Frame], fiducials: Fiducials,
                     progress: Progress = None, min_points: int = 3,
                     camera: Camera | None = None) -> Detection:
    """Fiducials tracked from their first-frame pixels, or ArUco markers detected in every
    frame (centres from sub-pixel fits of their outer edges in ``camera``'s normalised plane,
    :func:`~mirror_factors.frontend.targets.find_aruco_centres_mirrored`) and tracked where
    not detected (:func:`~mirror_factors.frontend.tracking.track_aruco`); frames with fewer
    than ``min_points`` are left out. ``camera`` is required (a few points cannot calibrate
    the intrinsics)."""
    if camera is None:
        raise InputError("--fiducials needs --camera (a few points cannot calibrate the "
                         "intrinsics)")
    frames = _frame_size(frames, [], camera)
    if fiducials.aruco is None:
        frames = _first_frame_inside(frames, fiducials)
        ids = list(fiducials.first_frame)
        first = np.array([fiducials.first_frame[i] for i in ids])
        tracks = [(name, path, {i: uv for i, uv, a in zip(ids, px, alive, strict=True) if a})
                  for name, path, alive, px in track_points(frames, first, progress=progress)]
        method = "pyramidal KLT with forward-backward check"
    else:
        dictionary, markers = fiducials.aruco
        tracks = track_aruco(frames, dictionary, markers, progress=progress, camera=camera)
        method = ("ArUco markers decoded in the flipped image in every frame, centres from "
                  "sub-pixel fits of their outer edges, tracked by pyramidal KLT where not "
                  "detected")
    warnings, found = [], []
    for name, path, seen in tracks:
        if len(seen) < min_points:
            warnings.append(f"{name}: fewer than {min_points} fiducials found or tracked; "
                            "dropped")
        else:
            found.append(FrameDetection(name, path, seen))
    return Detection(dict(fiducials.points), found, warnings, method)


def units_from_square(square: float) -> tuple[str | None, str]:
    """The unit a board's square side is most likely in, and the warning that says so: board
    makers print millimetres (5 or more), a square under 0.5 is surely metres; between them
    (cm or in?) none."""
    units = "mm" if square >= 5 else "m" if square < 0.5 else None
    return units, (f"units not given: the --square {square:g} is taken as {units} (pass "
                   "--units)" if units else f"units not given and --square {square:g} could "
                   "be cm or in: none recorded (pass --units)")


def observation_set(detection: Detection, camera: Camera | None, pixel_sigma: float | str,
                    folder: Path, units: str | None = None, square: float | None = None
                    ) -> tuple[ObservationSet, list[str]]:
    """The observations of a detection and the warnings about them.

    Image paths relative to ``folder`` (where the file goes), names made unique (a stem seen
    in two folders gets its index in front). Without ``camera``, the detection's estimated
    one, marked to be refined; ``units``: the unit of the points (None with a board's
    ``square`` given: guessed from it, with a warning); ``pixel_sigma``: pixels or "auto".
    A warning counts the frames that repeat an earlier mirror pose (a still mirror)."""
    if not detection.frames:
        raise InputError("no usable detection in any frame")
    refine: tuple[str, ...] = ()
    if camera is None:
        if detection.camera is None:
            raise InputError("no intrinsics given and none could be estimated from the views")
        camera = detection.camera
        refine = ("focal", "principal", "distortion")
    warnings = []
    if units is None and square is not None:
        units, note = units_from_square(square)
        warnings.append(note)
    names = [f.name for f in detection.frames]
    unique = len(set(names)) == len(names)
    images = [ImageObservations(f.name if unique else f"{k:05d}_{f.name}",
                                list(f.observations),
                                np.array([np.asarray(uv, dtype=float) for uv in
                                          f.observations.values()]).reshape(-1, 2),
                                relpath(f.path, folder))
              for k, f in enumerate(detection.frames)]
    obs = ObservationSet.from_arrays(camera, detection.points, images,
                                     None if pixel_sigma == "auto" else float(pixel_sigma),
                                     refine, units, detection.symmetries)
    sigma = obs.pixel_sigma if obs.pixel_sigma is not None else AUTO_REPEAT_SIGMA
    repeats = repeated_images(obs, sigma)
    if repeats:
        warnings.append(f"{len(repeats)} frame(s) repeat the mirror pose of an earlier one "
                        "(a still mirror): calibrate counts each pose once")
    return obs, warnings
