"""``mirror-calib live``: guided capture from a camera, a video or a folder being filled.

Per frame: a quick board detection on a reduced frame (OpenCV's fast check) measures how
much the board moved since the previous frame; a frame ending :data:`STEADY_FRAMES`
frames in which it moved less than ``steady_px`` each (no motion blur) and whose board
lies more than ``new_px`` (mean corner distance) from every accepted pose's is detected in
full, mirror-aware, by the functions
``detect`` uses (:func:`~mirror_factors.frontend.targets.board_view` and
:func:`~mirror_factors.frontend.targets.settle_orderings`, or
:func:`~mirror_factors.frontend.detect.detect_charuco`), in a thread so that the loop goes
on, and accepted as a mirror pose when that finds the board.

A worker process calibrates the accepted poses whenever it is free, on the newest set, and
asks :func:`~mirror_factors.calibration.guidance.suggest` for the next pose; the frame loop
never waits for it. The first solve, every fifth pose after it and any solve whose targets
look met run ``mirror_factors.calibrate`` (analytical solution, robust maximum likelihood,
the verdict); the others maximum likelihood warm-started from the previous estimate (the
public calibrate API has no warm start: this is GTSAM's Levenberg-Marquardt on the core's
``MirrorImageFactor``, the new mirror placed by ``initial_mirror``). "done" is said only on
a full calibration (and judged by :func:`~mirror_factors.calibration.guidance.done_ratio`,
which allows for the covariance's own error). When the targets are met and the verdict is
good, or on Ctrl-C, the accepted frames go to ``DIR/frames/`` (PNG, lossless), the
observation file to ``DIR/observations.json`` (what ``detect`` gives on those frames) and
``calibrate``'s result on it to ``DIR/result.json`` (the worker's, when its calibration
that said "done" had exactly these poses; else calibrated again), then the report to
``DIR/report/``; every file whole, none replaced without ``--force``. The source is opened
before the capture starts (a camera that cannot be opened fails at once); a bare camera
matrix takes the image size from the first frame, as ``detect``.
"""

from __future__ import annotations

import math
import os
import sys
import tempfile
import time
from collections.abc import Iterator
from concurrent.futures import Future, ProcessPoolExecutor, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from mirror_factors.core.cameras import Camera
from mirror_factors.core.observations import UNITS
from mirror_factors.errors import InputError, OutputExistsError
from mirror_factors.frontend import detect
from mirror_factors.frontend.detect import units_from_square
from mirror_factors.frontend.frames import IMAGE_SUFFIXES, VIDEO_SUFFIXES, to_gray
from mirror_factors.frontend.targets import (
    BoardView,
    CharucoTarget,
    ChessboardTarget,
    board_view,
    find_charuco_mirrored,
    settle_orderings,
)
from mirror_factors.io.output import check_output, write_json_atomic

Gray = NDArray[np.uint8]
FloatArray = NDArray[np.float64]
QUICK_WIDTH = 640  # px: the quick detection's frame width
FOLDER_POLL_S = 0.1
STEADY_FRAMES = 3  # a pose: the board still over this many consecutive frames


@dataclass
class LiveOptions:
    """What ``live`` needs besides its source (see the command's help)."""

    camera: Camera
    target: ChessboardTarget | CharucoTarget
    out: Path
    target_deg: float = 0.3
    target_len: float = 5.0  # in the points' unit
    units: str | None = None
    pixel_sigma: float | str = "auto"
    steady_px: float = 1.5
    new_px: float | None = None  # default: 2 % of the image diagonal
    realtime: bool = False
    force: bool = False
    seed: int = 0
    report: bool = True
    serve: int | None = None  # a port for the page on 127.0.0.1 (0: any free one)


# ---------------------------------------------------------------- sources


def _is_device(spec: str) -> bool:
    return spec.isdigit() or spec.startswith("/dev/video")


class Source:
    """The frames of a source, ``(name, grey frame)``, and the warnings about it (files
    skipped); opened when made, so that a camera that cannot be opened fails before the
    capture starts. :meth:`image_size` looks at the first frame without taking it (a bare
    camera matrix states no size)."""

    def __init__(self, spec: str, frames: Iterator[tuple[str, Gray | None]],
                 warnings: list[str]) -> None:
        self.spec, self.warnings, self._frames = spec, warnings, frames
        self._head: list[tuple[str, Gray | None]] = []

    def image_size(self) -> tuple[int, int]:
        """(width, height) of the first frame, which stays the first one given."""
        for item in self._head:
            if item[1] is not None:
                return item[1].shape[1], item[1].shape[0]
        for name, gray in self._frames:
            self._head.append((name, gray))
            if gray is not None:
                return gray.shape[1], gray.shape[0]
        raise InputError(f"{self.spec}: ended before its first frame")

    def __iter__(self) -> Iterator[tuple[str, Gray | None]]:
        while self._head:
            yield self._head.pop(0)
        yield from self._frames

    def close(self) -> None:
        close = getattr(self._frames, "close", None)
        if close is not None:
            close()


def open_source(spec: str, realtime: bool = False) -> Source:
    """``(name, grey frame)`` from a camera device (``0``, ``/dev/video0``), a video file
    (``realtime``: at its own frame rate) or a folder still being filled (files picked up as
    they appear and are no longer growing; ``("", None)`` while nothing new has come; a
    file that is not a readable image skipped with a warning; a stem seen twice named by
    its whole file name). Ends only for a video; a camera or video that cannot be opened
    (now), a camera that stops giving frames and a folder that is removed (when it happens)
    are an :class:`InputError`."""
    path = Path(spec)
    warnings: list[str] = []
    if _is_device(spec):
        cap = cv2.VideoCapture(int(spec) if spec.isdigit() else spec)
        if not cap.isOpened():
            raise InputError(f"camera {spec}: cannot be opened")
        return Source(spec, _device(spec, cap), warnings)
    if path.is_dir():
        return Source(spec, _folder(path, warnings), warnings)
    if path.is_file() and path.suffix.lower() in VIDEO_SUFFIXES:
        cap = cv2.VideoCapture(str(path))
        if not cap.isOpened():
            raise InputError(f"{path}: cannot open the video")
        return Source(spec, _video(path, cap, realtime), warnings)
    if path.exists():
        raise InputError(f"{spec}: not a camera device, video file or folder")
    raise InputError(f"{spec}: no such camera device, video file or folder")


def _device(spec: str, cap: cv2.VideoCapture) -> Iterator[tuple[str, Gray]]:
    k = 0
    try:
        while True:
            ok, frame = cap.read()
            if not ok:
                raise InputError(f"camera {spec}: no frame after {k} (disconnected?)")
            yield f"frame_{k:06d}", to_gray(frame)
            k += 1
    finally:
        cap.release()


def _video(path: Path, cap: cv2.VideoCapture, realtime: bool) -> Iterator[tuple[str, Gray]]:
    fps = cap.get(cv2.CAP_PROP_FPS)
    period = 1.0 / fps if realtime and fps and fps > 0 else 0.0
    start = time.perf_counter()
    k = 0
    try:
        while True:
            ok, frame = cap.read()
            if not ok:
                return
            if period:
                wait = start + k * period - time.perf_counter()
                if wait > 0:
                    time.sleep(wait)
            yield f"{path.stem}_{k:06d}", to_gray(frame)
            k += 1
    finally:
        cap.release()


def _folder(folder: Path, warnings: list[str]) -> Iterator[tuple[str, Gray | None]]:
    done: set[str] = set()  # file names taken or skipped
    named: set[str] = set()  # the frames' names given so far
    sizes: dict[str, int] = {}
    while True:
        if not folder.is_dir():
            raise InputError(f"{folder}: the folder was removed")
        try:
            names = sorted(f.name for f in folder.iterdir()
                           if f.suffix.lower() in IMAGE_SUFFIXES and f.name not in done)
        except OSError as e:
            raise InputError(f"{folder}: cannot be read ({e.strerror})") from None
        fresh = False
        for name in names:
            try:
                size = (folder / name).stat().st_size
            except OSError:
                continue
            if sizes.get(name) != size:  # new or still growing: look again next time
                sizes[name] = size
                continue
            done.add(name)
            img = cv2.imread(str(folder / name), cv2.IMREAD_UNCHANGED)
            if img is None:  # whole (no longer growing) yet not an image: once, skipped
                warnings.append(f"{folder / name}: not a readable image, skipped")
                continue
            fresh = True
            stem = Path(name).stem  # a.png and a.jpg: the second is "a.jpg"
            frame_name = stem if stem not in named else name
            while frame_name in named:
                frame_name += "_"
            named.add(frame_name)
            yield frame_name, to_gray(img)
        if not fresh:
            time.sleep(FOLDER_POLL_S)
            yield "", None  # a tick: the capture shows the guidance meanwhile


# ---------------------------------------------------------------- per-frame checks


def quick_corners(gray: Gray, target: ChessboardTarget | CharucoTarget
                  ) -> NDArray[np.float64] | None:
    """The board's corners (N, 2) in full-frame pixels, roughly, or None: OpenCV's fast
    chessboard check on a frame reduced to :data:`QUICK_WIDTH`, or the ChArUco corners."""
    if isinstance(target, CharucoTarget):
        hit = find_charuco_mirrored(gray, target)
        return None if hit is None else hit[1]
    scale = min(1.0, QUICK_WIDTH / gray.shape[1])
    small = gray if scale == 1.0 else cv2.resize(gray, None, fx=scale, fy=scale,
                                                 interpolation=cv2.INTER_AREA)
    ok, corners = cv2.findChessboardCorners(
        small, (target.cols, target.rows),
        flags=cv2.CALIB_CB_FAST_CHECK | cv2.CALIB_CB_ADAPTIVE_THRESH
        | cv2.CALIB_CB_NORMALIZE_IMAGE)
    if not ok:
        return None
    return (np.asarray(corners, dtype=float).reshape(-1, 2) + 0.5) / scale - 0.5


def corner_distance(a: NDArray[np.float64], b: NDArray[np.float64]) -> float:
    """Mean distance (px) from each corner of either set to the nearest of the other: the
    motion of a board between two views, whatever order the detector listed them in."""
    d = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=-1)
    return 0.5 * float(d.min(axis=1).mean() + d.min(axis=0).mean())


# ---------------------------------------------------------------- the solver process


FULL_EVERY = 5  # poses between full calibrations (verdict, outlier test) in the worker
# The worker process's last estimate: cam_from_base, the mirrors by image name, the verdict
# of the last full calibration and how many poses it had.
_STATE: dict[str, Any] = {}


def _warm_start(obs: Any) -> tuple[Any, list[Any], FloatArray, float, int | None] | None:
    """Maximum likelihood from the worker's last estimate (new images' mirrors in closed
    form from it, :func:`~mirror_factors.core.slam.initial_mirror`), every observation
    Gaussian at the pixel sigma: cam_from_base, the mirrors (None where not placed), its
    covariance (camera frame; at the a posteriori sigma where the file says "auto") and
    the sigma, and the degrees of freedom of that a posteriori sigma (None: the file's
    sigma). None when it does not converge (then a full calibration runs)."""
    import gtsam
    from gtsam.symbol_shorthand import M, X

    from mirror_factors.core.geometry import tangent_to_camera_frame
    from mirror_factors.core.optimize import levenberg_marquardt
    from mirror_factors.core.slam import add_mirror_image

    pose = _STATE["pose"]
    sigma = obs.pixel_sigma if obs.pixel_sigma is not None else _STATE["sigma"]
    cal = obs.camera.calibration()
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    values.insert(X(0), pose)
    placed: list[Any] = []
    count = 0
    noise = gtsam.noiseModel.Isotropic.Sigma(2, sigma)
    for j, img in enumerate(obs.images):
        pts = np.array([obs.points_in_base[k] for k in img.point_ids])
        try:  # the mirror of the last estimate, else fitted in closed form to this pose
            added = add_mirror_image(graph, values, img.pixels, pts, cal, noise, X(0), M(j),
                                     mirror=_STATE["mirrors"].get(img.name))
        except ValueError:  # no mirror in front of the camera explains it: not placed
            placed.append(None)
            continue
        placed.append(added.mirror)
        count += 2 * len(pts)
    step = levenberg_marquardt(graph, values)
    dof = count - step.values.dim()
    if not step.succeeded or dof <= 0:
        return None
    try:
        marginal = gtsam.Marginals(graph, step.values).marginalCovariance(X(0))
    except RuntimeError:
        return None
    estimated = None
    if obs.pixel_sigma is None:  # "auto": the a posteriori sigma, as calibrate
        fitted = sigma * float(np.sqrt(2.0 * step.error / dof))
        marginal, sigma, estimated = marginal * (fitted / sigma) ** 2, fitted, dof
    new_pose = step.values.atPose3(X(0))
    J = tangent_to_camera_frame(new_pose)
    mirrors = [step.values.atOrientedPlane3(M(j)) if plane is not None else None
               for j, plane in enumerate(placed)]
    return new_pose, mirrors, J @ marginal @ J.T, sigma, estimated


def _good(result: Any) -> bool:
    """Whether a :class:`~mirror_factors.CalibrationResult`'s verdict is good."""
    return result.quality is not None and result.quality.verdict == "good"


def solve(data: dict[str, Any], targets: tuple[float, float], seed: int) -> dict[str, Any]:
    """The running calibration of an observation file's data and what to do next (run in
    the worker): from the first poses (and every :data:`FULL_EVERY` poses, and whenever the
    targets look met) ``mirror_factors.calibrate`` (analytical solution, robust maximum
    likelihood, verdict); between those, maximum likelihood warm-started from the last
    estimate (:func:`_warm_start`), with the last verdict. Returns ``sigma`` (6,) per axis
    (radians, points' unit), ``verdict`` (and ``verdict_poses``: of how many poses),
    ``reasons``, ``done`` (only from a full calibration), ``instruction``, ``normals`` of the
    used mirrors and the ``suggested`` one (camera frame), ``full``, or ``error``."""
    from mirror_factors import DegenerateGeometryError, calibrate, parse_observations
    from mirror_factors.calibration import guidance
    from mirror_factors.core.geometry import normal_distance_from_plane

    start = time.perf_counter()
    obs = parse_observations(data)
    goal = guidance.Targets(*targets)
    points = np.array([obs.points_in_base[k] for k in obs.known_ids])

    def guide(pose: Any, mirrors: list[Any], cov: FloatArray, sigma: float,
              dof: int | None) -> tuple[Any, FloatArray, FloatArray]:
        nd = [normal_distance_from_plane(m) for m in mirrors if m is not None]
        normals = np.array([n for n, _ in nd])
        distances = np.array([d for _, d in nd])
        return guidance.suggest(pose, normals, distances, points, obs.camera, sigma, goal,
                                _STATE["verdict"], cov, data.get("units") or "",
                                sigma_dof=dof), normals, distances

    result = None
    warm = None
    if _STATE and len(obs.images) - _STATE["poses"] < FULL_EVERY:
        warm = _warm_start(obs)
        if warm is not None and guidance.targets_met(warm[2], goal):
            warm = None  # it may be done: say so only on a full calibration's verdict
    if warm is None:
        try:
            result = calibrate(obs, seed=seed)
        except (DegenerateGeometryError, InputError) as e:
            return {"error": str(e), "seconds": time.perf_counter() - start}
        quality = result.quality
        # poses the calibration set aside or found outliers in: named in the status
        odd = [img.name for img, used in zip(obs.images, result.data.used, strict=True)
               if not used]
        odd += sorted({name for name, _ in result.data.outliers} - set(odd))
        _STATE.update(verdict=quality.verdict if quality is not None else "suspect",
                      reasons=[str(r) for r in quality.reasons] if quality is not None else [],
                      poses=len(obs.images), odd=odd)
        sig = result.sigmas
        dof = sig.dof if sig.stated is None or sig.replaced else None  # sigma estimated
        warm_or_full = (result.cam_from_base, result.estimate.mirrors, result.covariance,
                        sig.used, dof)
    else:  # never done: its targets are not met (else the full calibration ran)
        warm_or_full = warm
    s, normals, distances = guide(*warm_or_full)
    pose, mirrors = warm_or_full[:2]
    _STATE.update(pose=pose, sigma=warm_or_full[3], mirrors={
        img.name: m for img, m in zip(obs.images, mirrors, strict=True) if m is not None})
    out = {"sigma": s.sigma.tolist(), "verdict": _STATE["verdict"],
           "verdict_poses": _STATE["poses"], "reasons": _STATE["reasons"],
           "odd": _STATE["odd"], "done": s.done, "instruction": s.instruction,
           "fixes": s.fixes, "notes": s.notes, "normals": normals.tolist(),
           "distances": distances.tolist(),
           "names": [img.name for img, m in zip(obs.images, mirrors, strict=True)
                     if m is not None],  # the page's normals figure: colour and names
           "suggested": None if s.normal is None else s.normal.tolist(),
           "poses": len(obs.images), "used": len(normals), "full": result is not None}
    if s.done and result is not None:  # the result file, as calibrate writes it: reused
        from mirror_factors.calibration.results import result_dict, summary

        out.update(result=result_dict(result), summary=summary(result), good=_good(result))
    out["seconds"] = time.perf_counter() - start
    return out


# ---------------------------------------------------------------- the capture


@dataclass
class Accepted:
    name: str
    gray: Gray
    view: Any  # BoardView (chessboard) or FrameDetection (ChArUco)
    quick: NDArray[np.float64]
    seen: float  # when its frame came (perf_counter)
    when: float  # when it was accepted: its full detection done


@dataclass
class Capture:
    """The state of a capture: the accepted poses, the latest solve, the loop's figures."""

    options: LiveOptions
    accepted: list[Accepted] = field(default_factory=list)
    latest: dict[str, Any] | None = None
    frames: int = 0
    started: float = field(default_factory=time.perf_counter)
    latency: list[float] = field(default_factory=list)  # accepted pose -> its guidance (s)
    since_seen: list[float] = field(default_factory=list)  # its frame -> its guidance (s)
    lines: int = 0  # lines of the status block on a terminal
    last_frame: float = 0.0  # when the last frame was done with
    solves: list[dict[str, Any]] = field(default_factory=list)  # every solve's outcome
    shown: tuple[Gray, FloatArray | None] | None = None  # the latest frame and its corners
    frame_times: list[float] = field(default_factory=list)  # when each frame was done
    busy: list[tuple[float, float]] = field(default_factory=list)  # solves: submitted, taken
    warnings: list[str] = field(default_factory=list)  # about the source (files skipped)
    warned: int = 0  # of them written off a terminal
    solved_data: dict[str, Any] | None = None  # the observation data of the latest solve

    def frames_dir(self) -> Path:
        return self.options.out / "frames"

    def observation_data(self) -> dict[str, Any]:
        """The observation file of the accepted poses, as ``detect`` makes it."""
        o = self.options
        if isinstance(o.target, ChessboardTarget):
            views: list[BoardView] = [a.view for a in self.accepted]
            warnings: list[str] = []
            kept = settle_orderings(views, o.target, warnings)
            found = [detect.FrameDetection(v.name, v.path, dict(zip(
                o.target.ids, v.corners[order], strict=True))) for v, order in kept]
            points = {pid: p.tolist() for pid, p in zip(o.target.ids, o.target.points(),
                                                        strict=True)}
        else:
            found = [a.view for a in self.accepted]
            points = {f"C{i}": p.tolist() for i, p in enumerate(o.target.points())}
        symmetries = o.target.symmetries() if isinstance(o.target, ChessboardTarget) else []
        detection = detect.Detection(points, found, symmetries=symmetries)
        obs, _ = detect.observation_set(detection, o.camera, o.pixel_sigma, o.out, o.units)
        return obs.to_dict()


def _full_view(name: str, path: str, gray: Gray, o: LiveOptions) -> Any:
    if isinstance(o.target, ChessboardTarget):
        return board_view(name, path, gray, o.target, o.camera)
    found = detect.detect_charuco([(name, path, gray)], o.target, camera=o.camera).frames
    return found[0] if found else None


def _status(cap: Capture, warnings: bool = False) -> list[str]:
    """The status lines; ``warnings``: the latest three about the source among them."""
    o = cap.options
    fps = cap.frames / max(time.perf_counter() - cap.started, 1e-9)
    unit = o.units or "units"
    lines = [f"frames {cap.frames} ({fps:.1f} fps), poses accepted {len(cap.accepted)}"]
    if warnings and cap.warnings:
        more = len(cap.warnings) - 3
        lines += [f"warning: {w}" for w in cap.warnings[-3:]]
        if more > 0:
            lines.append(f"({more} earlier warning(s))")
    r = cap.latest
    if r is None or "sigma" not in r:
        from mirror_factors.calibration.guidance import opening

        if r is not None:
            lines.append(f"no estimate yet: {r['error']}")
        lines.append(f"next: {opening(len(cap.accepted))}")
        return lines
    s = r["sigma"]
    lines.append("1-sigma attitude x/y/z: " + "/".join(f"{math.degrees(v):.3g}" for v in s[:3])
                 + f" deg (target {o.target_deg:g}); position x/y/z: "
                 + "/".join(f"{v:.3g}" for v in s[3:]) + f" {unit} (target {o.target_len:g})")
    lines.append(f"verdict {r['verdict']} (of the calibration of {r['verdict_poses']} poses; "
                 f"{r['used']} of {r['poses']} used now)"
                 + (": " + "; ".join(r["reasons"]) if r["reasons"] else ""))
    if r.get("odd"):
        lines.append("poses set aside or with outliers (kept): " + ", ".join(r["odd"]))
    lines.append(("" if r["done"] else "next: ") + r["instruction"])
    lines += [f"note: {n}" for n in r["notes"]]
    return lines


def _show(cap: Capture, stream: Any, tty: bool, final: bool = False) -> None:
    """The status: on a terminal a block redrawn in place (the latest warnings in it), off
    one a line per update (``final``: none) and each warning once on stderr, as detect's."""
    if tty:
        import shutil

        lines = _status(cap, warnings=True)
        width = max(shutil.get_terminal_size().columns - 1, 20)  # no wrapped lines
        if cap.lines:
            stream.write(f"\x1b[{cap.lines}F\x1b[J")
        stream.write("\n".join(ln[:width] for ln in lines) + "\n")
        cap.lines = len(lines)
    else:
        for w in cap.warnings[cap.warned:]:
            sys.stderr.write(f"warning: {w}\n")
        if not final:
            stream.write(" | ".join(_status(cap)) + "\n")
    cap.warned = len(cap.warnings)
    stream.flush()


def check_outputs(out: Path, force: bool, report: bool = True) -> None:
    """Refuse early (before any capture) when the outputs cannot be written."""
    if out.exists() and not out.is_dir():
        raise InputError(f"{out} exists and is not a directory (-o takes a folder)")
    if out.is_dir():
        for name in ("observations.json", "result.json"):
            check_output(out / name, force)
        if (out / "frames").exists() and not force:
            raise OutputExistsError(f"{out / 'frames'} exists")
        if report and not force:
            from mirror_factors.apps.report import existing_outputs

            clash = existing_outputs(out / "report")
            if clash:
                raise OutputExistsError(f"{clash[0]} exists")
    elif not out.parent.is_dir() and str(out.parent):
        raise InputError(f"{out.parent}: no such directory")


class _Loop:
    """The frame loop's helpers: the detection thread, the solver process, the display."""

    def __init__(self, cap: Capture, stream: Any, tty: bool) -> None:
        import multiprocessing

        self.cap, self.stream, self.tty = cap, stream, tty
        o = cap.options
        self.targets = (math.radians(o.target_deg), o.target_len)
        self.new_px = o.new_px if o.new_px is not None else 0.02 * math.hypot(
            o.camera.width, o.camera.height)
        self.pool = ProcessPoolExecutor(max_workers=1, initializer=_quiet_worker,
                                        mp_context=multiprocessing.get_context("spawn"))
        self.pool.submit(_warm)
        self.detector = ThreadPoolExecutor(max_workers=1)
        self.pending: list[tuple[str, Gray, FloatArray, float, Future]] = []
        self.running: tuple[Future, int, float, dict[str, Any]] | None = None
        self.solved = 0  # poses in the latest guidance
        self.recent: list[FloatArray | None] = []  # the last frames' quick corners

    def frame(self, name: str, gray: Gray) -> None:
        """Quick detection, steadiness and repeat checks; a candidate to the detector."""
        o, cap = self.cap.options, self.cap
        cap.frames += 1
        quick = quick_corners(gray, o.target)
        cap.shown = (gray, quick)
        self.recent = [*self.recent[1 - STEADY_FRAMES:], quick]
        steady = (quick is not None and len(self.recent) == STEADY_FRAMES
                  and all(q is not None and len(q) == len(quick) for q in self.recent)
                  and all(corner_distance(a, b) < o.steady_px
                          for a, b in zip(self.recent, self.recent[1:], strict=False)))
        taken = [a.quick for a in cap.accepted] + [p[2] for p in self.pending]
        if steady and all(corner_distance(quick, q) > self.new_px for q in taken):
            # the full detection (0.3-2 s at these sizes) in a thread: OpenCV releases the
            # GIL, the loop goes on
            path = str(cap.frames_dir() / f"{name}.png")
            self.pending.append((name, gray, quick, time.perf_counter(),
                                 self.detector.submit(_full_view, name, path, gray, o)))
        cap.last_frame = time.perf_counter()
        cap.frame_times.append(cap.last_frame)

    def service(self, wait: bool = False) -> bool:
        """Take finished detections and solves, start the next solve; True when done.
        ``wait``: for every detection and solve (the source has ended)."""
        cap = self.cap
        while self.pending and (wait or self.pending[0][4].done()):
            name, gray, quick, seen, job = self.pending.pop(0)
            view = job.result()
            if view is not None:
                cap.accepted.append(Accepted(name, gray, view, quick, seen,
                                             time.perf_counter()))
        if self.running is not None and (wait or self.running[0].done()):
            future, n, submitted, cap.solved_data = self.running
            cap.latest = future.result()
            cap.solves.append(cap.latest)
            self.solved, self.running = n, None
            now = time.perf_counter()
            cap.busy.append((submitted, now))
            cap.latency.append(now - cap.accepted[n - 1].when)
            cap.since_seen.append(now - cap.accepted[n - 1].seen)
            self.show()
        if self.solved == len(cap.accepted):
            return bool(cap.latest and cap.latest.get("done"))
        if len(cap.accepted) < 3:  # no estimate yet: the opening instructions
            self.solved = len(cap.accepted)
            self.show()
        elif self.running is None:
            data = cap.observation_data()
            self.running = (self.pool.submit(solve, data, self.targets, cap.options.seed),
                            len(cap.accepted), time.perf_counter(), data)
            if wait:
                return self.service(wait=True)
        return False

    def show(self, final: bool = False) -> None:
        _show(self.cap, self.stream, self.tty, final)

    def close(self) -> None:
        self.pool.shutdown(wait=False, cancel_futures=True)
        self.detector.shutdown(wait=True, cancel_futures=True)


def run(source: str | Source, o: LiveOptions, stream: Any = None, tty: bool | None = None,
        keep: list[Capture] | None = None) -> int:
    """Capture from ``source`` (a spec for :func:`open_source`, or what it opened) until
    done (or Ctrl-C), write the outputs; exit status. ``keep``: the :class:`Capture` is
    appended to it (its figures, for benchmarks)."""
    stream = stream or sys.stdout
    tty = stream.isatty() if tty is None else tty
    check_outputs(o.out, o.force, o.report)
    frames = source if isinstance(source, Source) else open_source(source, o.realtime)
    source = frames.spec
    cap = Capture(o, warnings=frames.warnings)
    if keep is not None:
        keep.append(cap)
    server = None
    if o.serve is not None:
        from mirror_factors.apps.live_page import LiveServer

        server = LiveServer(cap, o.serve)
        stream.write(f"the capture's page: {server.url}\n")
    loop = _Loop(cap, stream, tty)
    interrupted = done = False
    try:
        loop.show()
        for name, gray in frames:
            if gray is not None:  # None: the folder has nothing new yet
                h, w = gray.shape[:2]
                if (w, h) != (o.camera.width, o.camera.height):
                    raise InputError(f"{source}: frame {name} is {w}x{h} px but the camera "
                                     f"is {o.camera.width}x{o.camera.height}: intrinsics of "
                                     "another resolution")
                loop.frame(name, gray)
            if len(cap.warnings) > cap.warned:  # a file skipped: said at once
                loop.show()
            if loop.service():
                done = True
                break
        if not done and not loop.service(wait=True):
            raise InputError(
                f"{source}: the video ended after {cap.frames} frame(s) with "
                f"{len(cap.accepted)} pose(s) accepted, before the targets were met; "
                "nothing written (Ctrl-C during a capture writes what it has)")
    except KeyboardInterrupt:
        interrupted = True
    finally:
        loop.close()
        frames.close()
        if server is not None:
            server.close()
    if len(cap.accepted) < 3:
        raise InputError(f"{'interrupted' if interrupted else 'stopped'} with "
                         f"{len(cap.accepted)} pose(s) accepted: a calibration needs 3; "
                         "nothing written")
    return _finish(cap, stream, tty, interrupted)


def _finish(cap: Capture, stream: Any, tty: bool, interrupted: bool) -> int:
    """Write the frames, the observation file, the result and the report."""
    from mirror_factors import calibrate, parse_observations
    from mirror_factors.calibration.results import result_dict, summary

    o = cap.options
    data = cap.observation_data()
    obs = parse_observations(data, str(o.out / "observations.json"))
    r = cap.latest or {}
    if "result" in r and cap.solved_data == data:  # the worker's "done" on exactly these
        content, text, good = r["result"], r["summary"], r["good"]
    else:  # interrupted, or poses came after the last full calibration
        result = calibrate(obs, seed=o.seed)
        content, text, good = result_dict(result), summary(result), _good(result)
    o.out.mkdir(parents=True, exist_ok=True)
    check_outputs(o.out, o.force, report=False)
    tmp = Path(tempfile.mkdtemp(prefix=".frames.", dir=o.out))
    try:
        for a in cap.accepted:
            if not cv2.imwrite(str(tmp / f"{a.name}.png"), a.gray):
                raise InputError(f"{o.out}: cannot write the frames")
        target = cap.frames_dir()
        if target.exists() and o.force:
            for f in target.glob("*.png"):
                f.unlink()
            target.rmdir()
        os.rename(tmp, target)
    except OSError as e:
        raise InputError(f"{o.out}: cannot write the frames ({e.strerror})") from None
    finally:
        if tmp.exists():
            for f in tmp.iterdir():
                f.unlink()
            tmp.rmdir()
    write_json_atomic(o.out / "observations.json", data, force=o.force)
    write_json_atomic(o.out / "result.json", content, force=o.force)
    written = ["frames/", "observations.json", "result.json"]
    if o.report:
        from mirror_factors.apps.report import existing_outputs, make_report

        if not existing_outputs(o.out / "report") or o.force:
            make_report(o.out / "result.json", obs, o.out / "observations.json",
                        o.out / "report")
            written.append("report/")
        else:  # made meanwhile by something else: not replaced
            written.append("not the report (report/ exists; --force replaces it)")
    _show(cap, stream, tty, final=True)
    stream.write(text + "\n")
    how = "interrupted: what it has so far" if interrupted else "done"
    stream.write(f"{how}: {len(cap.accepted)} poses from {cap.frames} frames; "
                 f"{', '.join(written)} written to {o.out}\n")
    stream.flush()
    return 0 if good else 3


def _quiet_worker() -> None:
    """The solver process leaves Ctrl-C to the frame loop (which writes what it has)."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _warm() -> None:
    """Load the calibration in the worker before the first poses need it."""
    import mirror_factors.calibration.guidance  # noqa: F401
    import mirror_factors.calibration.pipeline  # noqa: F401


def command(args: Any) -> int:
    """The ``live`` subcommand (arguments from :mod:`mirror_factors.apps.cli`)."""
    from mirror_factors.apps.cli import _parse_grid
    from mirror_factors.io.camera_files import read_camera

    if args.fiducials is not None:
        raise InputError("live does not track --fiducials: record a video and use detect")
    if (args.chessboard is None) == (args.charuco is None):
        raise InputError("give exactly one target: --chessboard or --charuco")
    if args.square is None:  # detect may count in squares; live's --target-mm needs a length
        raise InputError(f"{'--chessboard' if args.chessboard else '--charuco'} needs "
                         "--square, the side of a square (e.g. --square 27.5 --units mm): "
                         "the targets and the result are lengths")
    for flag, value in (("--square", args.square), ("--target-deg", args.target_deg),
                        ("--target-mm", args.target_mm), ("--steady-px", args.steady_px)):
        if not (value > 0 and math.isfinite(value)):
            raise InputError(f"{flag} must be positive, got {value}")
    if args.new_px is not None and not (args.new_px > 0 and math.isfinite(args.new_px)):
        raise InputError(f"--new-px must be positive, got {args.new_px}")
    if args.serve is not None and not 0 <= args.serve <= 65535:
        raise InputError(f"--serve takes a port from 0 to 65535, got {args.serve}")
    board = args.chessboard or args.charuco
    cols, rows = _parse_grid(board, "--chessboard" if args.chessboard else "--charuco")
    if args.chessboard is not None:
        target: ChessboardTarget | CharucoTarget = ChessboardTarget(cols, rows, args.square,
                                                                    args.first_square)
    else:
        if args.marker is None:
            raise InputError("--charuco needs --marker (the marker side length)")
        target = CharucoTarget(cols, rows, args.square, args.marker, args.dictionary)
    units = args.units or units_from_square(args.square)[0]
    if units is None:
        raise InputError(f"--square {args.square:g} could be cm or in: pass --units")
    per_mm = 1e-3 / UNITS[units]  # the points' unit per millimetre
    out = Path(args.output)
    check_outputs(out, args.force, not args.no_report)
    source = open_source(args.source, args.realtime)  # a camera that cannot open: now
    try:  # a bare camera matrix: the image size of the first frame, as detect takes it
        camera = read_camera(args.camera, source.image_size)
    except BaseException:
        source.close()
        raise
    o = LiveOptions(camera, target, out, args.target_deg, args.target_mm * per_mm, units,
                    args.pixel_sigma, args.steady_px, args.new_px, args.realtime, args.force,
                    args.seed, not args.no_report, args.serve)
    return run(source, o)

