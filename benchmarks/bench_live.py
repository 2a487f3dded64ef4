"""Frames per second of ``mirror-calib live`` while its calibration runs, and the time from
an accepted pose to its updated guidance.

    python benchmarks/bench_live.py

A rendered video per size (640x480, 1280x720, 1920x1080; a 7x6 chessboard of 4 cm squares
seen in a mirror 0.6 m away, rendered as the detection tests do, the scene drawn for that
camera): ``--poses`` mirror poses, each showing the whole board (its white border too) and
at least 8 deg from every other (distinct poses, as the guidance's 15-45 deg tilts give:
not repeats), each held for ``--hold`` frames, with ``--moves`` frames of the mirror moving
between them (the board visible, at poses in between). ``live`` replays it as fast as it can (no
``--realtime``) with targets it cannot meet (it never stops early; the worker calibrates
after each new pose, a few tenths of a second each). Printed: frames per second of the
frame loop (quick detection, steadiness and repeat checks, full detection of candidate
frames; no drawing: the terminal status only) from its first frame to the video's end and
within the worker's solves, and the time from each accepted pose to the guidance that
includes it (median, max), the worker's solve time being part of it, and from the pose's
frame (its full detection, in a thread, added); and the poses accepted (the rendered poses
not accepted named by their index). ``--serve``: with the page served and a client on this
machine asking for it as the page does (the page once, then the state and its frame twice a
second; the count of requests answered is printed).
"""

from __future__ import annotations

import argparse
import io
import json
import statistics
import sys
import tempfile
import threading
import time
import urllib.request
from pathlib import Path
from typing import Any

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests" / "frontend"))
from scenes import chessboard_texture, facing_scene, render_plane  # noqa: E402

from mirror_factors.apps.live import LiveOptions, run  # noqa: E402
from mirror_factors.core.cameras import Camera  # noqa: E402
from mirror_factors.core.geometry import (  # noqa: E402
    normal_distance_from_plane,
    plane_from_normal_distance,
    reflect_points,
    transform_points,
)
from mirror_factors.errors import InputError  # noqa: E402
from mirror_factors.frontend.targets import ChessboardTarget  # noqa: E402

SIZES = ((640, 480), (1280, 720), (1920, 1080))
COLS, ROWS, SQUARE = 7, 6, 0.04


MIN_APART_DEG = 8.0  # the rendered poses' mirrors differ by at least this much


def distinct_poses(camera: Camera, poses: int, seed: int) -> tuple[Any, list[int]]:
    """A scene for ``camera`` and ``poses`` of its mirrors (indices) that show the whole
    board, its white border too, and whose normals lie at least :data:`MIN_APART_DEG`
    apart: distinct poses, as a person following the instructions (tilts of 15-45 deg)
    takes them, not repeats."""
    target = ChessboardTarget(COLS, ROWS, SQUARE)
    sc = facing_scene(target.points(), 20 * poses, seed, camera=camera)
    x, y = np.array([-1.0, COLS + 1.0]) * SQUARE, np.array([-1.0, ROWS + 1.0]) * SQUARE
    outline = np.array([[a, b, 0.0] for a in x for b in y])
    p_cam = transform_points(sc.cam_from_base, outline)
    chosen: list[int] = []
    for j, plane in enumerate(sc.mirrors):
        n, d = normal_distance_from_plane(plane)
        uv = camera.pixels_from_points(reflect_points(p_cam, n, d))
        apart = all(np.degrees(np.arccos(min(1.0, float(n @ normal_distance_from_plane(
            sc.mirrors[k])[0])))) >= MIN_APART_DEG for k in chosen)
        if camera.in_image(uv, -2.0).all() and apart:
            chosen.append(j)
            if len(chosen) == poses:
                return sc, chosen
    raise RuntimeError(f"only {len(chosen)} distinct mirror poses show the whole board")


def video(path: Path, camera: Camera, poses: int, hold: int, moves: int, seed: int) -> int:
    sc, chosen = distinct_poses(camera, poses, seed)
    sc.mirrors = [sc.mirrors[j] for j in chosen]
    for j in range(poses - 1):  # the mirror on its way from pose j to pose j + 1
        (n0, d0), (n1, d1) = (normal_distance_from_plane(sc.mirrors[k]) for k in (j, j + 1))
        for a in np.linspace(0.0, 1.0, moves + 2)[1:-1]:
            n = (1 - a) * n0 + a * n1
            sc.mirrors.append(plane_from_normal_distance(n / np.linalg.norm(n),
                                                         (1 - a) * d0 + a * d1))
    px = max(8, camera.width // 32)
    tex = chessboard_texture(COLS, ROWS, px)
    out = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), 30.0,
                          (camera.width, camera.height), False)
    n = 0
    for j in range(poses):
        still = render_plane(tex, px / SQUARE, np.array([SQUARE, SQUARE]), sc, j, camera)
        for _ in range(hold):
            out.write(still)
            n += 1
        for k in range(moves if j < poses - 1 else 0):
            out.write(render_plane(tex, px / SQUARE, np.array([SQUARE, SQUARE]), sc,
                                   poses + j * moves + k, camera))
            n += 1
    out.release()
    return n


def poll_page(stream: io.StringIO, stop: threading.Event, counts: list[int]) -> None:
    """Ask the served page for what the browser asks: ``/`` once, then ``/state`` and its
    frame every 0.5 s, until ``stop``; ``counts``: requests answered."""
    direct = urllib.request.build_opener(urllib.request.ProxyHandler({}))
    while "the capture's page: " not in stream.getvalue():
        if stop.wait(0.05):
            return
    url = stream.getvalue().split("the capture's page: ", 1)[1].split()[0]
    try:
        direct.open(url, timeout=30).read()
        counts[0] += 1
        while not stop.wait(0.5):
            frames = json.loads(direct.open(url + "state", timeout=30).read())["frames"]
            direct.open(f"{url}frame.jpg?n={frames}", timeout=30).read()
            counts[0] += 2
    except OSError:
        return  # the capture ended and its server with it


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--poses", type=int, default=12)
    ap.add_argument("--hold", type=int, default=15, help="frames per held pose")
    ap.add_argument("--moves", type=int, default=15, help="frames of motion between poses")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--serve", action="store_true",
                    help="serve the page and poll it as a browser does")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        for w, h in SIZES:
            camera = Camera("PINHOLE", w, h, (0.68 * w, 0.68 * w, w / 2, h / 2))
            path = Path(tmp) / f"v{w}.avi"
            frames = video(path, camera, args.poses, args.hold, args.moves, args.seed)
            o = LiveOptions(camera, ChessboardTarget(COLS, ROWS, SQUARE), Path(tmp) / f"o{w}",
                            target_deg=1e-4, target_len=1e-6, units="m", pixel_sigma=0.5,
                            report=False, serve=0 if args.serve else None)
            keep: list = []
            stream, stop, polls = io.StringIO(), threading.Event(), [0]
            client = threading.Thread(target=poll_page, args=(stream, stop, polls))
            if args.serve:
                client.start()
            start = time.perf_counter()
            try:
                run(str(path), o, stream=stream, tty=False, keep=keep)
            except InputError:
                pass  # the video ends before these targets: as intended
            finally:
                stop.set()
                if args.serve:
                    client.join()
            cap = keep[0]
            # the loop's own rate: frames over the time to the video's end (not the final
            # wait for the last solve)
            loop = cap.frames / max(cap.last_frame - cap.started, 1e-9)
            lat = cap.latency
            # the rate while the worker is solving: frames done within its solves
            times = np.array(cap.frame_times)
            spans = [(a, min(b, cap.last_frame)) for a, b in cap.busy if a < cap.last_frame]
            inside = sum(int(np.sum((times > a) & (times <= b))) for a, b in spans)
            span = sum(b - a for a, b in spans)
            solve = [r["seconds"] for r in cap.solves]
            taken = {int(a.name.rsplit("_", 1)[1]) // (args.hold + args.moves)
                     for a in cap.accepted}
            missed = sorted(set(range(args.poses)) - taken)
            print(f"{w}x{h}: {cap.frames}/{frames} frames, {loop:.1f} fps overall, "
                  f"{inside / max(span, 1e-9):.1f} fps during the solves ({span:.1f} s); "
                  f"{len(cap.accepted)} of {args.poses} poses accepted"
                  f"{f' (not: {missed})' if missed else ''}, accepted -> guidance median "
                  f"{statistics.median(lat):.2f} s, max {max(lat):.2f} s over {len(lat)} "
                  f"updates (solve median {statistics.median(solve):.2f} s; from the pose's "
                  f"frame, with its full detection: median "
                  f"{statistics.median(cap.since_seen):.2f} s); total "
                  f"{time.perf_counter() - start:.1f} s"
                  + (f"; page served, {polls[0]} requests" if args.serve else ""), flush=True)


if __name__ == "__main__":
    main()
