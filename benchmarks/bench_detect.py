"""Chessboard detection through a mirror: time per frame against OpenCV's own detector, and
the corners against the hand-checked ones, on the bundled real frames (1600 x 1200).

    python benchmarks/bench_detect.py

Per frame: ``cv2.findChessboardCornersSB`` alone (plain, and with the accuracy flag), the
project's ``find_chessboard`` (reduced-resolution search, full-resolution refinement), and
``board_view`` (detection plus every mirror-consistent ordering by reflected PnP), all on
the same frames; and the mean / max distance of the detected corners to the corner files.
"""

from __future__ import annotations

import argparse
import os
import time

import cv2
import numpy as np

from mirror_factors.apps.datasets import takahashi2012, takahashi2012_dir
from mirror_factors.frontend.detect import detect_chessboard
from mirror_factors.frontend.targets import ChessboardTarget, board_view, find_chessboard
from mirror_factors.io.camera_files import camera_from_mapping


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
    for name, ts in timing.items():
        print(f"{name:16s}: {1000 * np.mean(ts):7.1f} ms per frame")
    e = np.concatenate(errors)
    print(f"corners vs hand-checked: mean {e.mean():.3f} px, max {e.max():.3f} px "
          f"({e.size} corners)")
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
