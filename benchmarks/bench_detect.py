"""Chessboard detection through a mirror: time per frame against OpenCV's own detector, and
the corners against the hand-checked ones, on the bundled real frames (1600 x 1200).

    python benchmarks/bench_detect.py

Per frame: ``cv2.findChessboardCornersSB`` alone (plain, and with the accuracy flag), the
project's ``find_chessboard`` (reduced-resolution search, full-resolution refinement), and
``board_view`` (detection plus every mirror-consistent ordering by reflected PnP), all on
the same frames; the mean / max distance of the detected corners to the corner files; and,
a measure that needs no reference, how well each frame's corners fit one homography once
undistorted with the intrinsics calibrated from these frames
(``docs/takahashi2012/result_no_camera.json``): RMS in pixels, for the detected corners and
for the corner files (these agree with a 5 px ``cornerSubPix`` window, so their distance to
the detected corners measures the window as much as the error).
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import cv2
import numpy as np

from mirror_factors.apps.datasets import takahashi2012, takahashi2012_dir
from mirror_factors.core.cameras import Camera
from mirror_factors.frontend.detect import detect_chessboard
from mirror_factors.frontend.targets import ChessboardTarget, board_view, find_chessboard
from mirror_factors.io.camera_files import camera_from_mapping
from mirror_factors.io.jsonio import read_json

ROOT = Path(__file__).resolve().parent.parent


def homography_rms(camera: Camera, corners: np.ndarray, cols: int, rows: int) -> float:
    """RMS (px, at the focal length) of the undistorted corners (N, 2), in OpenCV's order,
    from the best homography of the board's grid."""
    xy = camera.normalized_from_pixels(corners)
    j, i = np.mgrid[0:rows, 0:cols]
    grid = np.column_stack([i.ravel(), j.ravel()]).astype(float)
    H, _ = cv2.findHomography(grid, xy, 0)
    fit = cv2.perspectiveTransform(grid.reshape(-1, 1, 2), H).reshape(-1, 2)
    return float(np.sqrt(np.mean(np.sum((fit - xy) ** 2, axis=1))) * camera.focal_lengths[0])


def main() -> None:
    argparse.ArgumentParser(description=__doc__,
                            formatter_class=argparse.RawDescriptionHelpFormatter).parse_args()
    data = takahashi2012(70)
    camera = camera_from_mapping(data, "takahashi2012")
    target = ChessboardTarget(10, 7, 27.5)
    frames = [cv2.imread(str(takahashi2012_dir() / f"input{k}.jpg"), cv2.IMREAD_GRAYSCALE)
              for k in range(1, 6)]
    truth = [np.array(list(img["observations"].values())) for img in data["images"]]
    timing = {"SB plain": [], "SB accuracy": [], "find_chessboard": [], "board_view": []}
    errors = []
    refined = read_json(ROOT / "docs" / "takahashi2012" / "result_no_camera.json")["camera"]
    undistort = Camera(refined["model"], refined["width"], refined["height"],
                       tuple(refined["params"]))
    fits: dict[str, list[float]] = {"detected": [], "corner files": []}
    for gray, ref in zip(frames, truth, strict=True):
        for name, call in (
                ("SB plain", lambda g=gray: cv2.findChessboardCornersSB(g, (10, 7))),
                ("SB accuracy", lambda g=gray: cv2.findChessboardCornersSB(
                    g, (10, 7), flags=cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY)),
                ("find_chessboard", lambda g=gray: find_chessboard(g, target)),
                ("board_view", lambda g=gray: board_view("f", "", g, target, camera))):
            t = time.perf_counter()
            out = call()
            timing[name].append(time.perf_counter() - t)
            if name == "find_chessboard":
                errors.append(np.linalg.norm(out[:, None] - ref[None], axis=2).min(axis=1))
                fits["detected"].append(homography_rms(undistort, out, 10, 7))
                # the corner files' order: match them onto the detection's
                near = np.linalg.norm(out[:, None] - ref[None], axis=2).argmin(axis=1)
                fits["corner files"].append(homography_rms(undistort, ref[near], 10, 7))
    for name, ts in timing.items():
        print(f"{name:16s}: {1000 * np.mean(ts):7.1f} ms per frame")
    e = np.concatenate(errors)
    print(f"corners vs hand-checked: mean {e.mean():.3f} px, max {e.max():.3f} px "
          f"({e.size} corners)")
    for name, v in fits.items():
        print(f"homography fit after undistortion, {name:12s}: RMS {np.mean(v):.3f} px "
              f"(per frame {', '.join(f'{x:.3f}' for x in v)})")
    # the whole detection (every frame, orderings settled), on 1 thread and on one per core
    named = [(f"input{k}", "", g) for k, g in enumerate(frames, start=1)]
    for workers in sorted({1, os.cpu_count() or 1}):
        t = time.perf_counter()
        found = detect_chessboard(iter(named), target, camera, workers=workers)
        dt = time.perf_counter() - t
        print(f"detect_chessboard, {workers} thread(s): {1000 * dt / len(frames):7.1f} ms per "
              f"frame ({len(found.frames)} of {len(frames)} frames kept)")


if __name__ == "__main__":
    main()
