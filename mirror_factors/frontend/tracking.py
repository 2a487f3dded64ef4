"""Fiducials followed through a video: pyramidal KLT with a forward-backward check; ArUco
markers are detected (in the mirror view) in every frame, their tracks filling in for a
marker not detected.

A point that is lost (status, or forward-backward error above 1 px) stays lost until it is
detected again (ArUco) or for the rest of the sequence (clicked points).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable

import cv2
import numpy as np
from numpy.typing import NDArray

from mirror_factors.core.cameras import Camera
from mirror_factors.frontend.frames import Frame
from mirror_factors.frontend.targets import aruco_detector, find_aruco_centres_mirrored

FloatArray = NDArray[np.float64]


class KltTracker:
    """Pyramidal KLT of a few points with a forward-backward check; a point lost stays lost
    until :meth:`start` is called again."""

    def __init__(self, window: int = 21, levels: int = 3, max_fb_error: float = 1.0) -> None:
        self.lk = {"winSize": (window, window), "maxLevel": levels,
                   "criteria": (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01)}
        self.max_fb_error = max_fb_error
        self.prev: NDArray[np.uint8] | None = None
        self.pts = np.zeros((0, 1, 2), np.float32)
        self.alive = np.zeros(0, dtype=bool)

    def start(self, gray: NDArray[np.uint8], pixels: FloatArray) -> None:
        self.prev = gray
        self.pts = np.asarray(pixels, dtype=np.float32).reshape(-1, 1, 2)
        self.alive = np.ones(len(self.pts), dtype=bool)

    def step(self, gray: NDArray[np.uint8]) -> tuple[NDArray[np.bool_], FloatArray]:
        """Track into ``gray``: alive mask (k,) and pixels (k, 2)."""
        if self.prev is not None and self.alive.any():
            nxt, st, _ = cv2.calcOpticalFlowPyrLK(self.prev, gray, self.pts, None, **self.lk)
            back, st_b, _ = cv2.calcOpticalFlowPyrLK(gray, self.prev, nxt, None, **self.lk)
            fb = np.linalg.norm((back - self.pts).reshape(-1, 2), axis=1)
            h, w = gray.shape
            inside = ((nxt[:, 0, 0] >= 0) & (nxt[:, 0, 0] < w) & (nxt[:, 0, 1] >= 0)
                      & (nxt[:, 0, 1] < h))
            self.alive &= ((st.ravel() == 1) & (st_b.ravel() == 1)
                           & (fb < self.max_fb_error) & inside)
            self.pts = nxt
        self.prev = gray
        return self.alive.copy(), self.pts.reshape(-1, 2).astype(float)


def track_points(gray_frames: Iterable[Frame],
                 first_pixels: FloatArray, window: int = 21, levels: int = 3,
                 max_fb_error: float = 1.0,
                 progress: Callable[[int], object] | None = None
                 ) -> list[tuple[str, str, NDArray[np.bool_], FloatArray]]:
    """Pyramidal KLT of points (k, 2) from the first frame: per frame (name, path, alive
    mask (k,), pixels (k, 2)). A point lost once stays lost."""
    tracker = KltTracker(window, levels, max_fb_error)
    out = []
    for k, (name, path, gray) in enumerate(gray_frames):
        if k == 0:  # the given pixels, not tracked onto themselves
            tracker.start(gray, first_pixels)
            alive, px = tracker.alive.copy(), tracker.pts.reshape(-1, 2).astype(float)
        else:
            alive, px = tracker.step(gray)
        out.append((name, path, alive, px))
        if progress:
            progress(1)
    return out


def track_aruco(gray_frames: Iterable[Frame], dictionary: str,
                marker_ids: dict[str, int], min_points: int = 3,
                progress: Callable[[int], object] | None = None,
                camera: Camera | None = None
                ) -> list[tuple[str, str, dict[str, FloatArray]]]:
    """Fiducials that are ArUco markers, detected (in the mirror view) in every frame and
    tracked by KLT: detections replace or add points, a marker not detected in a frame
    keeps its track (motion blur in a video). Per frame (name, path, {point id: pixel}); a
    frame is given no points until ``min_points`` of them have been detected together.
    ``camera``: the intrinsics the centres are found with (:func:`find_aruco_centres_mirrored`).

    Every frame is detected, not only those where a track is lost: a detected centre is
    0.02-0.03 px from the truth on rendered plates, a KLT track from another mirror pose up
    to 0.5 px (6 of 100 frames of ``benchmarks/bench_captures.py``'s fiducial plate kept such
    tracks when only lost tracks were re-detected)."""
    detector = aruco_detector(dictionary)
    tracker = KltTracker()
    ids: list[str] = []
    out = []
    for name, path, gray in gray_frames:
        alive, px = tracker.step(gray)
        seen = {i: p for i, p, a in zip(ids, px, alive, strict=True) if a}
        found = find_aruco_centres_mirrored(gray, detector, marker_ids, camera)
        if found and len(seen | found) >= min_points:
            seen |= found
            ids = list(seen)
            tracker.start(gray, np.array([seen[i] for i in ids]))
        out.append((name, path, seen))
        if progress:
            progress(1)
    return out
