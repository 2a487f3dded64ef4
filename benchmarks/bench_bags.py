"""Reading ROS bags: frames per second against detect's own time per frame.

    python benchmarks/bench_bags.py [--messages 100] [--workers 0]

The bundled real frames (1600 x 1200, a 10 x 7 chessboard through a mirror), letterboxed to
1280 x 720 and cycled, are written with ``rosbags``' writers as ROS 1, ROS 2 sqlite and ROS 2
MCAP bags of raw ``sensor_msgs/Image`` (mono8 and bgr8) and of JPEG ``CompressedImage``, in a
temporary folder. For each: the frames per second that ``detect --bag`` reads (open the
bag, deserialize, decode, convert to grey: the :class:`FrameSource` the detectors get),
then ``detect_chessboard``'s time per frame on frames already in memory and on the bag's
frame stream (reading runs on the main thread while the detection threads work: where
reading is not the bottleneck the two agree).
"""

from __future__ import annotations

import argparse
import itertools
import os
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from mirror_factors.apps.datasets import TAKAHASHI_IMAGES, takahashi2012_dir
from mirror_factors.frontend.bags import open_bag, write_image_bag
from mirror_factors.frontend.detect import detect_chessboard
from mirror_factors.frontend.targets import ChessboardTarget

WIDTH, HEIGHT = 1280, 720


def letterboxed() -> list[np.ndarray]:
    """The bundled frames (BGR) scaled to 720 rows and centred in 1280 x 720."""
    out = []
    for k in range(1, TAKAHASHI_IMAGES + 1):
        img = cv2.imread(str(takahashi2012_dir() / f"input{k}.jpg"))
        w = round(img.shape[1] * HEIGHT / img.shape[0])
        small = cv2.resize(img, (w, HEIGHT), interpolation=cv2.INTER_AREA)
        frame = np.full((HEIGHT, WIDTH, 3), 128, np.uint8)
        x0 = (WIDTH - w) // 2
        frame[:, x0:x0 + w] = small
        out.append(frame)
    return out


def read_rate(bag: Path, topic: str) -> tuple[float, int]:
    """Frames per second of the bag's frame stream (opening included), and the frame count."""
    t = time.perf_counter()
    source = open_bag(bag, topic, [], want_camera=False)
    n = sum(1 for _ in source)
    return n / (time.perf_counter() - t), n


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter,
                                     epilog=__doc__.split("\n\n", 2)[2])
    parser.add_argument("--messages", type=int, default=100,
                        help="image messages per bag (default 100)")
    parser.add_argument("--detect", type=int, default=10,
                        help="frames detected for the per-frame time (default 10)")
    parser.add_argument("--workers", type=int, default=0,
                        help="detection threads (0: one per core)")
    args = parser.parse_args()
    workers = args.workers or os.cpu_count() or 1
    colour = letterboxed()
    frames = [colour[k % len(colour)] for k in range(args.messages)]
    grey = [cv2.cvtColor(f, cv2.COLOR_BGR2GRAY) for f in frames]
    target = ChessboardTarget(10, 7, 27.5)
    rates: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        variants = [("ros1", "mono8", None), ("ros1", "bgr8", None), ("ros1", "jpeg", "jpeg"),
                    ("sqlite", "mono8", None), ("sqlite", "jpeg", "jpeg"),
                    ("mcap", "mono8", None), ("mcap", "jpeg", "jpeg")]
        bags = {}
        for storage, kind, compressed in variants:
            bag = Path(tmp) / f"{storage}_{kind}{'.bag' if storage == 'ros1' else ''}"
            topic = "/cam/image_raw" + ("/compressed" if compressed else "")
            images = grey if kind == "mono8" else frames
            write_image_bag(bag, images, topic, storage=storage, encoding=kind,
                            compressed=compressed)
            bags[storage, kind] = bag, topic
            rate, n = read_rate(bag, topic)
            size = sum(f.stat().st_size for f in ([bag] if bag.is_file() else bag.iterdir()))
            rates[f"{storage} {kind}"] = rate
            print(f"read {storage:6s} {kind:5s}: {rate:7.0f} frames/s ({1000 / rate:6.2f} ms "
                  f"per frame; {n} frames of {WIDTH}x{HEIGHT}, {size / 2**20:.0f} MiB)")
        n = min(args.detect, len(grey))
        named = [(str(k), "", g) for k, g in enumerate(grey[:n])]
        t = time.perf_counter()
        found = detect_chessboard(named, target, None, workers=workers)
        per_frame = (time.perf_counter() - t) / n
        print(f"detect_chessboard, frames in memory, {workers} thread(s): "
              f"{1000 * per_frame:6.1f} ms per frame ({len(found.frames)} of {n} kept)")
        for key in (("ros1", "mono8"), ("mcap", "jpeg")):
            bag, topic = bags[key]
            t = time.perf_counter()
            stream = itertools.islice(open_bag(bag, topic, [], want_camera=False), n)
            found = detect_chessboard(stream, target, None, workers=workers)
            dt = (time.perf_counter() - t) / n
            print(f"detect_chessboard, from the {' '.join(key)} bag, {workers} thread(s): "
                  f"{1000 * dt:6.1f} ms per frame ({len(found.frames)} of {n} kept)")
    slowest = min(rates, key=rates.get)
    print(f"(load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores: under "
          "contention every time grows, the ratio below much less)")
    print(f"slowest reading ({slowest}) is {rates[slowest] * per_frame:.0f}x detect's rate: "
          f"reading is {'not ' if rates[slowest] * per_frame > 1 else ''}the bottleneck")


if __name__ == "__main__":
    main()
