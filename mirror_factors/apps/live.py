"""``mirror-calib live``: guided capture from a camera, a video or a folder being filled.

Per frame: a quick board detection on a reduced frame (OpenCV's fast check) measures how
much the board moved since the previous frame; a frame where it moved less than
``steady_px`` (no motion blur) and whose board lies more than ``new_px`` (mean corner
distance) from every accepted pose's is detected in full, mirror-aware, by the functions
``detect`` uses (:func:`~mirror_factors.frontend.targets.board_view` and
:func:`~mirror_factors.frontend.targets.settle_orderings`, or
:func:`~mirror_factors.frontend.detect.detect_charuco`) and accepted as a mirror pose.

A worker process calibrates the accepted poses (``mirror_factors.calibrate``: the
analytical solution, then maximum likelihood) whenever it is free, on the newest set, and
asks :func:`~mirror_factors.calibration.guidance.suggest` for the next pose; the frame loop
never waits for it. The public calibrate API has no warm start: each update solves from the
analytical solution (0.1-0.5 s for tens of poses). When the targets are met and the verdict
is good, or on Ctrl-C, the accepted frames go to ``DIR/frames/`` (PNG, lossless), the
observation file to ``DIR/observations.json`` (what ``detect`` gives on those frames) and
``calibrate``'s result on it to ``DIR/result.json``, then the report to ``DIR/report/``;
every file whole, none replaced without ``--force``.
"""

from __future__ import annotations

import math
import os
import sys
import tempfile
import time
from collections.abc import Iterator
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from mirror_factors.core.cameras import Camera
from mirror_factors.errors import InputError, OutputExistsError
from mirror_factors.frontend import detect
from mirror_factors.frontend.frames import IMAGE_SUFFIXES, VIDEO_SUFFIXES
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
QUICK_WIDTH = 640  # px: the quick detection's frame width
FOLDER_POLL_S = 0.1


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


# ---------------------------------------------------------------- sources


def _is_device(spec: str) -> bool:
    return spec.isdigit() or spec.startswith("/dev/video")


def open_source(spec: str, realtime: bool = False) -> Iterator[tuple[str, Gray]]:
    """``(name, grey frame)`` from a camera device (``0``, ``/dev/video0``), a video file
    (``realtime``: at its own frame rate) or a folder still being filled (files picked up as
    they appear and are no longer growing). Ends only for a video; a camera that cannot be
    opened or stops giving frames and a folder that is removed are an :class:`InputError`."""
    path = Path(spec)
    if _is_device(spec):
        return _device(spec)
    if path.is_dir():
        return _folder(path)
    if path.is_file() and path.suffix.lower() in VIDEO_SUFFIXES:
        return _video(path, realtime)
    if path.exists():
        raise InputError(f"{spec}: not a camera device, video file or folder")
    raise InputError(f"{spec}: no such camera device, video file or folder")


def _gray(frame: NDArray) -> Gray:
    return cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY) if frame.ndim == 3 else frame


def _device(spec: str) -> Iterator[tuple[str, Gray]]:
    cap = cv2.VideoCapture(int(spec) if spec.isdigit() else spec)
    if not cap.isOpened():
        raise InputError(f"camera {spec}: cannot be opened")
    k = 0
    try:
        while True:
            ok, frame = cap.read()
            if not ok:
                raise InputError(f"camera {spec}: no frame after {k} (disconnected?)")
            yield f"frame_{k:06d}", _gray(frame)
            k += 1
    finally:
        cap.release()


def _video(path: Path, realtime: bool) -> Iterator[tuple[str, Gray]]:
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise InputError(f"{path}: cannot open the video")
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
            yield f"{path.stem}_{k:06d}", _gray(frame)
            k += 1
    finally:
        cap.release()


def _folder(folder: Path) -> Iterator[tuple[str, Gray]]:
    done: set[str] = set()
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
            img = cv2.imread(str(folder / name), cv2.IMREAD_GRAYSCALE)
            if img is None:
                continue
            done.add(name)
            fresh = True
            yield Path(name).stem, img
        if not fresh:
            time.sleep(FOLDER_POLL_S)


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


def solve(data: dict[str, Any], targets: tuple[float, float], seed: int) -> dict[str, Any]:
    """Calibrate an observation file's data and say what to do next (run in the worker):
    ``sigma`` (6,) per axis (radians, points' unit), ``verdict``, ``reasons``, ``done``,
    ``instruction``, ``normals`` of the used mirrors and the ``suggested`` one (camera
    frame), or ``error``."""
    from mirror_factors import DegenerateGeometryError, calibrate, parse_observations
    from mirror_factors.calibration import guidance
    from mirror_factors.core.geometry import normal_distance_from_plane

    start = time.perf_counter()
    obs = parse_observations(data)
    try:
        result = calibrate(obs, seed=seed)
    except (DegenerateGeometryError, InputError) as e:
        return {"error": str(e), "seconds": time.perf_counter() - start}
    mirrors = [normal_distance_from_plane(m) for m in result.mirrors if m is not None]
    normals = np.array([n for n, _ in mirrors])
    distances = np.array([d for _, d in mirrors])
    points = np.array([obs.points_in_base[k] for k in obs.known_ids])
    quality = result.quality
    verdict = quality.verdict if quality is not None else "suspect"
    s = guidance.suggest(result.cam_from_base, normals, distances, points, obs.camera,
                         result.pixel_sigma_used, guidance.Targets(*targets), verdict,
                         result.covariance, data.get("units") or "")
    return {"sigma": s.sigma.tolist(), "verdict": verdict,
            "reasons": list(quality.reasons) if quality is not None else [],
            "done": s.done, "instruction": s.instruction, "fixes": s.fixes,
            "notes": s.notes, "normals": normals.tolist(),
            "suggested": None if s.normal is None else s.normal.tolist(),
            "poses": len(data["images"]), "used": int(sum(result.used)),
            "seconds": time.perf_counter() - start}


# ---------------------------------------------------------------- the capture


@dataclass
class Accepted:
    name: str
    gray: Gray
    view: Any  # BoardView (chessboard) or FrameDetection (ChArUco)
    quick: NDArray[np.float64]
    when: float


@dataclass
class Capture:
    """The state of a capture: the accepted poses, the latest solve, the loop's figures."""

    options: LiveOptions
    accepted: list[Accepted] = field(default_factory=list)
    latest: dict[str, Any] | None = None
    frames: int = 0
    started: float = field(default_factory=time.perf_counter)
    latency: list[float] = field(default_factory=list)  # accepted pose -> its guidance (s)
    lines: int = 0  # lines of the status block on a terminal

    def frames_dir(self) -> Path:
        return self.options.out / "frames"

    def observation_data(self) -> dict[str, Any]:
        """The observation file of the accepted poses, as ``detect`` makes it."""
        o = self.options
        if isinstance(o.target, ChessboardTarget):
            views: list[BoardView] = [a.view for a in self.accepted]
            warnings: list[str] = []
            kept = settle_orderings(views, o.target, o.camera, warnings)
            found = [detect.FrameDetection(v.name, v.path, dict(zip(
                o.target.ids, v.corners[order], strict=True))) for v, order in kept]
            points = {pid: p.tolist() for pid, p in zip(o.target.ids, o.target.points(),
                                                        strict=True)}
        else:
            found = [a.view for a in self.accepted]
            points = {f"C{i}": p.tolist() for i, p in enumerate(o.target.points())}
        detection = detect.Detection(points, found)
        return detect.observation_dict(detection, o.camera, o.pixel_sigma, o.out, o.units)


def _full_view(name: str, path: str, gray: Gray, o: LiveOptions) -> Any:
    if isinstance(o.target, ChessboardTarget):
        return board_view(name, path, gray, o.target, o.camera)
    found = detect.detect_charuco([(name, path, gray)], o.target, camera=o.camera).frames
    return found[0] if found else None


def _status(cap: Capture) -> list[str]:
    o = cap.options
    fps = cap.frames / max(time.perf_counter() - cap.started, 1e-9)
    unit = o.units or "units"
    lines = [f"frames {cap.frames} ({fps:.1f} fps), poses accepted {len(cap.accepted)}"]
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
    lines.append(f"verdict {r['verdict']} ({r['used']} of {r['poses']} poses used)"
                 + (": " + "; ".join(r["reasons"]) if r["reasons"] else ""))
    lines.append(("" if r["done"] else "next: ") + r["instruction"])
    lines += [f"note: {n}" for n in r["notes"]]
    return lines


def _show(cap: Capture, stream: Any, tty: bool, final: bool = False) -> None:
    lines = _status(cap)
    if tty:
        if cap.lines:
            stream.write(f"\x1b[{cap.lines}F\x1b[J")
        stream.write("\n".join(ln[:200] for ln in lines) + "\n")
        cap.lines = len(lines)
    elif not final:
        stream.write(" | ".join(lines) + "\n")
    stream.flush()


def check_outputs(out: Path, force: bool) -> None:
    """Refuse early (before any capture) when the outputs cannot be written."""
    if out.exists() and not out.is_dir():
        raise InputError(f"{out} exists and is not a directory (-o takes a folder)")
    if out.is_dir():
        for name in ("observations.json", "result.json"):
            check_output(out / name, force)
        if (out / "frames").exists() and not force:
            raise OutputExistsError(f"{out / 'frames'} exists")
    elif not out.parent.is_dir() and str(out.parent):
        raise InputError(f"{out.parent}: no such directory")


def run(source: str, o: LiveOptions, stream: Any = None, tty: bool | None = None) -> int:
    """Capture from ``source`` until done (or Ctrl-C), write the outputs; exit status."""
    stream = stream or sys.stdout
    tty = stream.isatty() if tty is None else tty
    check_outputs(o.out, o.force)
    frames = open_source(source, o.realtime)
    cap = Capture(o)
    diag = math.hypot(o.camera.width, o.camera.height)
    new_px = o.new_px if o.new_px is not None else 0.02 * diag
    targets = (math.radians(o.target_deg), o.target_len)
    import multiprocessing

    pool = ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"),
                               initializer=_quiet_worker)
    pool.submit(_warm)
    running: tuple[Future, int, float] | None = None
    solved = 0  # poses in the latest solve
    previous = None
    interrupted = False
    try:
        _show(cap, stream, tty)
        for name, gray in frames:
            h, w = gray.shape[:2]
            if (w, h) != (o.camera.width, o.camera.height):
                raise InputError(f"{source}: frame {name} is {w}x{h} px but the camera is "
                                 f"{o.camera.width}x{o.camera.height}: intrinsics of another "
                                 "resolution")
            cap.frames += 1
            quick = quick_corners(gray, o.target)
            steady = (quick is not None and previous is not None
                      and len(quick) == len(previous)
                      and corner_distance(quick, previous) < o.steady_px)
            previous = quick
            if steady and all(corner_distance(quick, a.quick) > new_px for a in cap.accepted):
                path = str(cap.frames_dir() / f"{name}.png")
                view = _full_view(name, path, gray, o)
                if view is not None:
                    cap.accepted.append(Accepted(name, gray, view, quick, time.perf_counter()))
            if running is not None and running[0].done():
                future, n, _ = running
                cap.latest = future.result()
                solved = n
                cap.latency.append(time.perf_counter() - cap.accepted[n - 1].when)
                running = None
                _show(cap, stream, tty)
                if cap.latest.get("done") and n == len(cap.accepted):
                    break
            if running is None and len(cap.accepted) >= 3 and solved < len(cap.accepted):
                n = len(cap.accepted)
                running = (pool.submit(solve, cap.observation_data(), targets, o.seed), n,
                           time.perf_counter())
            elif running is None and len(cap.accepted) < 3 and solved < len(cap.accepted):
                solved = len(cap.accepted)
                _show(cap, stream, tty)
        else:  # the video ended: the guidance of every pose taken, then the verdict
            if running is not None:
                cap.latest, solved, running = running[0].result(), running[1], None
            if len(cap.accepted) >= 3 and solved < len(cap.accepted):
                cap.latest = pool.submit(solve, cap.observation_data(), targets,
                                         o.seed).result()
                solved = len(cap.accepted)
            if not (cap.latest and cap.latest.get("done") and solved == len(cap.accepted)):
                raise InputError(
                    f"{source}: the video ended after {cap.frames} frame(s) with "
                    f"{len(cap.accepted)} pose(s) accepted, before the targets were met; "
                    "nothing written (Ctrl-C during a capture writes what it has)")
    except KeyboardInterrupt:
        interrupted = True
    finally:
        pool.shutdown(wait=False, cancel_futures=True)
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
    result = calibrate(obs, seed=o.seed)
    o.out.mkdir(parents=True, exist_ok=True)
    check_outputs(o.out, o.force)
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
    write_json_atomic(o.out / "result.json", result_dict(result, obs), force=o.force)
    written = ["frames/", "observations.json", "result.json"]
    if o.report:
        from mirror_factors.apps.report import existing_outputs, make_report

        if not existing_outputs(o.out / "report") or o.force:
            make_report(o.out / "result.json", obs, o.out / "observations.json",
                        o.out / "report")
            written.append("report/")
    _show(cap, stream, tty, final=True)
    stream.write(summary(result, obs) + "\n")
    how = "interrupted: what it has so far" if interrupted else "done"
    stream.write(f"{how}: {len(cap.accepted)} poses from {cap.frames} frames; "
                 f"{', '.join(written)} written to {o.out}\n")
    stream.flush()
    verdict = result.quality.verdict if result.quality is not None else "suspect"
    return 0 if verdict == "good" else 3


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
    for flag, value in (("--square", args.square), ("--target-deg", args.target_deg),
                        ("--target-mm", args.target_mm), ("--steady-px", args.steady_px)):
        if not (value > 0 and math.isfinite(value)):
            raise InputError(f"{flag} must be positive, got {value}")
    camera = read_camera(args.camera)
    board = args.chessboard or args.charuco
    cols, rows = _parse_grid(board, "--chessboard" if args.chessboard else "--charuco")
    if args.chessboard is not None:
        target: ChessboardTarget | CharucoTarget = ChessboardTarget(cols, rows, args.square,
                                                                    args.first_square)
    else:
        if args.marker is None:
            raise InputError("--charuco needs --marker (the marker side length)")
        target = CharucoTarget(cols, rows, args.square, args.marker, args.dictionary)
    units = args.units or ("mm" if args.square >= 5 else "m" if args.square < 0.5 else None)
    if units is None:
        raise InputError(f"--square {args.square:g} could be cm or in: pass --units")
    per_mm = {"m": 1e-3, "cm": 0.1, "mm": 1.0, "in": 1 / 25.4}[units]
    o = LiveOptions(camera, target, Path(args.output), args.target_deg,
                    args.target_mm * per_mm, units, args.pixel_sigma, args.steady_px,
                    args.new_px, args.realtime, args.force, args.seed, not args.no_report)
    return run(args.source, o)

