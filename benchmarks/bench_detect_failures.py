"""What a frame costs where the chessboard search fails, against one where it succeeds, and
what the glance that gives such frames up (``targets.glance``) costs in detections.

    python benchmarks/bench_detect_failures.py              # timings (~2 min idle)
    python benchmarks/bench_detect_failures.py --validate   # detections with and without

Timings (one thread, ``board_view``: what ``detect`` runs on each frame), with the glance and
without it (every fallback search run where the first fails, as before the glance):

* frames that succeed: the bundled real frames (1600 x 1200) and rendered 1280 x 720 ones;
* frames that fail: 1280 x 720 frames of a scene without a board (the bundled frames with
  the display's screen blanked, as if switched off: a desk, cables, an optical table's holes,
  a label; a panning crop with sensor noise), views that the mirror's edge cuts (rendered),
  and the bundled frames searched for 11x8 corners (the squares counted: 10x7 is right);
* ``mirror-calib detect`` on a 60-frame 1280 x 720 video (MJPG) of that board-free scene,
  to its "no usable detection", and on the bundled frames with ``--chessboard 11x8``, to its
  "pass --chessboard 10x7", on one thread per core.

``--validate`` counts the frames detected with the glance and without it on every frame of
the rendered captures of ``benchmarks/bench_captures.py`` (its chessboard scenarios: 640 x 480 to
1920 x 1080, printed and display boards, blur, defocus, JPEG, the board near the edge, cut
by the mirror's edge, fisheye, a video) and harder ones (stronger motion blur, small and
large boards, dim, tilted, a fast video), each seen through a mirror (handedness flipped),
and on the bundled real frames as they are, flipped (the board seen directly), turned,
reduced to 800 x 600 ... 400 x 300, cropped to 1280 x 720, darkened, blurred, noisy,
JPEG-20 and low in contrast. Any frame detected without the glance and not with it is
listed: the glance is not to be trusted while one is.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import io
import os
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from mirror_factors.apps.cli import main as cli
from mirror_factors.apps.datasets import takahashi2012, takahashi2012_dir
from mirror_factors.core.cameras import Camera
from mirror_factors.frontend import targets
from mirror_factors.frontend.rendering import Board, Defects, Scene, render_capture
from mirror_factors.frontend.targets import (
    ChessboardTarget,
    board_view,
    find_chessboard,
    search_image,
)

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_captures import DISPLAY, FISHEYE, FULL, HD, SCENARIOS, WEBCAM, Case  # noqa: E402

BUNDLED = ChessboardTarget(10, 7, 27.5)
EXTRA: dict[str, Case] = {
    "640x480 motion blur 10 px, dim": Case(WEBCAM, defects=Defects(
        motion_px=10.0, motion_deg=10.0, exposure=0.4, full_well=1000, read_noise=8)),
    "1280x720 motion blur 20 px": Case(HD, defects=Defects(motion_px=20.0, motion_deg=60.0)),
    "1280x720 defocus 6 px": Case(HD, defects=Defects(defocus_px=6.0)),
    "1280x720 dim (exposure 0.3)": Case(HD, defects=Defects(exposure=0.3, full_well=1500,
                                                            read_noise=6)),
    "1280x720 small board (0.2 of the width)": Case(HD, scene=Scene(board_fraction=0.2)),
    "1280x720 large board (0.7 of the width)": Case(HD, scene=Scene(board_fraction=0.7,
                                                                    tilt_deg=10.0)),
    "1280x720 tilt 35 deg": Case(HD, scene=Scene(tilt_deg=35.0)),
    "1280x720 FISHEYE small board near the edge": Case(FISHEYE, scene=Scene(
        board_fraction=0.2, placement="edge", tilt_deg=28.0)),
    "1920x1080 display near the edge": Case(FULL, board=DISPLAY, scene=Scene(
        placement="edge", tilt_deg=28.0)),
    "1920x1080 mirror edge cuts 4 of 8": Case(FULL, scene=Scene(cut=0.5, board_fraction=0.3)),
    "640x480 7x5 board": Case(WEBCAM, board=Board(7, 5, 0.03)),
    "1280x720 display video 30 frames, fast": Case(HD, board=DISPLAY, views=30, scene=Scene(
        video=True, tilt_deg=30.0), defects=Defects(jpeg=80)),
    "640x480 video 30 frames, fast": Case(WEBCAM, views=30, scene=Scene(video=True,
                                                                        tilt_deg=30.0)),
}


def chessboard_cases() -> dict[str, Case]:
    """The rendered chessboard scenarios: ``bench_captures``' and :data:`EXTRA` (its
    ChArUco boards and fiducial plates have no chessboard search)."""
    return {name: case for name, case in {**SCENARIOS, **EXTRA}.items()
            if isinstance(case.board, Board)}


def bundled_frames() -> list[np.ndarray]:
    return [cv2.imread(str(takahashi2012_dir() / f"input{k}.jpg"), cv2.IMREAD_GRAYSCALE)
            for k in range(1, 6)]


def board_free(gray: np.ndarray, corners: np.ndarray, rows: int, cols: int) -> np.ndarray:
    """The frame with the board's screen blanked (dark, as if switched off): the quadrilateral
    two square spacings beyond the outer inner corners (N, 2, OpenCV's order) along the grid,
    which takes in the outer squares and the white margin."""
    g = corners.reshape(rows, cols, 2)
    quad = []
    for i, j in ((0, 0), (0, -1), (-1, -1), (-1, 0)):
        along_row = g[i, j] - g[i, j + (1 if j == 0 else -1)]
        along_col = g[i, j] - g[i + (1 if i == 0 else -1), j]
        quad.append(g[i, j] + 2.0 * (along_row + along_col))
    out = gray.copy()
    cv2.fillConvexPoly(out, np.round(np.array(quad)).astype(np.int32), 14)
    return out


def board_free_video(n: int = 60, width: int = 1280, height: int = 720, seed: int = 0
                     ) -> list[np.ndarray]:
    """``n`` frames (height, width) of the bundled scene without its board: a crop panning
    over each blanked frame in turn, with Gaussian sensor noise (2 grey levels)."""
    rng = np.random.default_rng(seed)
    data = takahashi2012(70)
    scenes = [board_free(g, np.array(list(img["observations"].values())), 7, 10)
              for g, img in zip(bundled_frames(), data["images"], strict=True)]
    out = []
    for i in range(n):
        src = scenes[(i * len(scenes)) // n]
        t = i / max(n - 1, 1)
        x = int((src.shape[1] - width) * (0.5 + 0.5 * np.sin(2 * np.pi * t)))
        y = int((src.shape[0] - height) * (0.5 + 0.5 * np.cos(3 * np.pi * t)))
        frame = src[y:y + height, x:x + width] + rng.normal(0.0, 2.0, (height, width))
        out.append(np.clip(frame, 0, 255).astype(np.uint8))
    return out


@contextlib.contextmanager
def without_glance():
    """Every fallback search run where the first fails (the behaviour before the glance)."""
    keep = targets.find_chessboard
    targets.find_chessboard = functools.partial(keep, fail_fast=False)
    try:
        yield
    finally:
        targets.find_chessboard = keep


def per_frame(frames: list[np.ndarray], target: ChessboardTarget, camera: Camera
              ) -> tuple[float, int]:
    """Mean seconds per frame of ``board_view`` (one thread) and the frames detected."""
    found, t = 0, time.perf_counter()
    for g in frames:
        found += board_view("f", "", g, target, camera) is not None
    return (time.perf_counter() - t) / len(frames), found


def run_cli(argv: list[str]) -> tuple[int, str, float]:
    """Exit status, the last error line and seconds of ``mirror-calib ARGV``, in-process."""
    err = io.StringIO()
    t = time.perf_counter()
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
        rc = cli(argv)
    lines = [ln for ln in err.getvalue().splitlines() if ln.startswith("error:")]
    return rc, (lines[-1] if lines else ""), time.perf_counter() - t


def rendered(case: Case, seed: int) -> list[tuple[np.ndarray, bool]]:
    """The frames of a rendered capture, each with whether it shows the whole board."""
    cap = render_capture(case.camera, case.board, case.views, seed, case.defects, case.scene)
    return [(v.image, bool(v.seen.all())) for v in cap.views]


def timings(args: argparse.Namespace) -> None:
    data = takahashi2012(70)
    camera = Camera("PINHOLE", 1600, 1200, tuple(data["camera"]["params"]))
    hd_target = SCENARIOS["1280x720 OPENCV printed"].board.target
    printed = [g for g, _ in rendered(SCENARIOS["1280x720 OPENCV printed"], 0)]
    cut = [g for g, whole in rendered(SCENARIOS["1280x720 OPENCV mirror edge cuts 3 of 10"],
                                      0) if not whole]
    video = board_free_video(args.frames)
    # (name, frames, target, camera, the row of successes at the same frame size)
    rows: list[tuple[str, list[np.ndarray], ChessboardTarget, Camera, str]] = [
        ("succeeds: bundled 1600x1200, 10x7", bundled_frames(), BUNDLED, camera, ""),
        ("succeeds: rendered 1280x720, 10x7", printed, hd_target, HD, ""),
        ("fails: no board, 1280x720 (10 frames)", video[:10], BUNDLED, camera,
         "succeeds: rendered 1280x720, 10x7"),
        ("fails: cut by the mirror's edge, 1280x720", cut, hd_target, HD,
         "succeeds: rendered 1280x720, 10x7"),
        ("fails: bundled searched as 11x8", bundled_frames(), ChessboardTarget(11, 8, 27.5),
         camera, "succeeds: bundled 1600x1200, 10x7"),
    ]
    print(f"per frame, one thread (board_view; a failing frame against a successful one of its "
          f"size); load: {os.getloadavg()[0]:.1f}")
    took: dict[tuple[str, bool], float] = {}
    for name, frames, target, cam, like in rows:
        line = f"  {name:42s}"
        for glance in (True, False):
            ctx = contextlib.nullcontext() if glance else without_glance()
            with ctx:
                dt, found = per_frame(frames, target, cam)
            took[name, glance] = dt
            ratio = f" = {dt / took[like, glance]:4.1f}x" if like else ""
            line += (f" | {'with' if glance else 'without'} the glance {1000 * dt:6.0f} ms"
                     f"{ratio} ({found}/{len(frames)} found)")
        print(line, flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "no_board.avi"
        out = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 15,
                              (1280, 720), False)
        for f in video:
            out.write(f)
        out.release()
        cases = [(f"no board, {len(video)} frames 1280x720 video", [str(path)], "10x7"),
                 ("bundled 5 frames, --chessboard 11x8", [str(takahashi2012_dir())], "11x8"),
                 ("bundled 5 frames, --chessboard 10x7", [str(takahashi2012_dir())], "10x7")]
        print(f"mirror-calib detect, {os.cpu_count()} thread(s); load: "
              f"{os.getloadavg()[0]:.1f}")
        for name, src, size in cases:
            argv = ["detect", *src, "--chessboard", size, "--square", "27.5", "--units", "mm",
                    "-o", str(Path(tmp) / "obs.json"), "--force"]
            for glance in ((True, False) if args.without else (True,)):
                ctx = contextlib.nullcontext() if glance else without_glance()
                with ctx:
                    rc, msg, dt = run_cli(argv)
                print(f"  {name:38s} {'with' if glance else 'without'} the glance: {dt:5.1f} s, "
                      f"exit {rc} {msg[:110]}", flush=True)


def augmented(gray: np.ndarray, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """The bundled frame as it is and altered: what the validation runs on."""
    def resize(w: int, h: int) -> np.ndarray:
        return cv2.resize(gray, (w, h), interpolation=cv2.INTER_AREA)
    return {
        "as bundled": gray,
        "flipped (seen directly)": cv2.flip(gray, 1),
        "turned 180 deg": cv2.rotate(gray, cv2.ROTATE_180),
        "turned 90 deg": cv2.rotate(gray, cv2.ROTATE_90_CLOCKWISE),
        "800x600": resize(800, 600), "640x480": resize(640, 480), "400x300": resize(400, 300),
        "crop 1280x720": np.ascontiguousarray(gray[200:920, 100:1380]),
        "dark (x0.3)": (gray * 0.3).astype(np.uint8),
        "blur sigma 3 px": cv2.GaussianBlur(gray, (0, 0), 3.0),
        "blur sigma 5 px": cv2.GaussianBlur(gray, (0, 0), 5.0),
        "motion 15 px": cv2.filter2D(gray, -1, np.eye(15, dtype=np.float32) / 15),
        "noise sigma 25": np.clip(gray + rng.normal(0, 25, gray.shape), 0, 255).astype(
            np.uint8),
        "JPEG 20": cv2.imdecode(cv2.imencode(".jpg", gray, [cv2.IMWRITE_JPEG_QUALITY, 20])[1],
                                cv2.IMREAD_GRAYSCALE),
        "low contrast (100 + g/4)": (100 + gray * 0.25).astype(np.uint8),
    }


def validate(args: argparse.Namespace) -> None:
    groups: list[tuple[str, ChessboardTarget, Callable[[], list[np.ndarray]]]] = []
    for name, case in chessboard_cases().items():
        for seed in range(args.seed, args.seed + args.trials):
            groups.append((f"{name} (seed {seed})", case.board.target,
                           functools.partial(lambda c, s: [g for g, _ in rendered(c, s)],
                                             case, seed)))
    rng = np.random.default_rng(0)
    bundled: dict[str, list[np.ndarray]] = {}
    for g in bundled_frames():
        for k, img in augmented(g, rng).items():
            bundled.setdefault(k, []).append(img)
    for k, imgs in bundled.items():
        groups.append((f"bundled {k}", BUNDLED, functools.partial(lambda v: v, imgs)))
    free = board_free_video(20)
    groups.append(("bundled scene without its board (20 frames)", BUNDLED,
                   functools.partial(lambda v: v, free)))
    total = {True: 0, False: 0}
    frames_seen, lost, times = 0, [], {True: 0.0, False: 0.0}
    rescued = {True: 0, False: 0}  # found where the first search failed
    first_failed = 0
    for name, target, make in groups:
        frames = make()
        first = [bool(cv2.findChessboardCornersSB(search_image(g)[0],
                                                  (target.cols, target.rows))[0])
                 for g in frames]
        first_failed += first.count(False)
        found: dict[bool, list[bool]] = {}
        for fast in (True, False):
            t = time.perf_counter()
            found[fast] = [find_chessboard(g, target, fail_fast=fast) is not None
                           for g in frames]
            times[fast] += time.perf_counter() - t
            total[fast] += sum(found[fast])
            rescued[fast] += sum(f and not s for f, s in zip(found[fast], first, strict=True))
        frames_seen += len(frames)
        gone = [k for k, (a, b) in enumerate(zip(found[True], found[False], strict=True))
                if b and not a]
        lost += [f"{name} frame {k}" for k in gone]
        print(f"  {name:58s} {sum(found[True]):3d} with, {sum(found[False]):3d} without the "
              f"glance, of {len(frames)} (first search failed on {first.count(False)})"
              + (f"; LOST frames {gone}" if gone else ""), flush=True)
    print(f"frames {frames_seen}: detected {total[True]} with the glance ({times[True]:.0f} s), "
          f"{total[False]} without ({times[False]:.0f} s); the first search failed on "
          f"{first_failed}, of which the fallbacks found {rescued[False]} without the glance "
          f"and {rescued[True]} with it; lost: {len(lost)}")
    for k in lost:
        print(f"  lost: {k}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--validate", action="store_true",
                    help="count detections with and without the glance (renders; ~15 min)")
    ap.add_argument("--trials", type=int, default=1,
                    help="--validate: capture sets per rendered scenario (1)")
    ap.add_argument("--seed", type=int, default=0, help="--validate: first seed (0)")
    ap.add_argument("--frames", type=int, default=60, help="frames of the board-free video (60)")
    ap.add_argument("--without", action="store_true",
                    help="also run the detect commands without the glance (slow)")
    args = ap.parse_args()
    if args.validate:
        validate(args)
    else:
        timings(args)


if __name__ == "__main__":
    main()
