"""Whole-command time and peak memory of `mirror-calib calibrate` against image count.

    python benchmarks/bench_speed.py --images 100 300 1000 2000

Each run is a fresh process (start-up, load, initializer, LM, marginals, write); peak memory
is the child's maximum resident set. Prints the fitted growth exponent of time in N.
"""

from __future__ import annotations

import argparse
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--images", type=int, nargs="+", default=[100, 300, 1000, 2000])
    a = p.parse_args()
    cli = [sys.executable, "-m", "mirror_factors.cli"]
    times = []
    with tempfile.TemporaryDirectory() as d:
        for n in a.images:
            obs, truth, res = (Path(d) / f"{k}{n}.json" for k in ("obs", "truth", "res"))
            subprocess.run(cli + ["simulate", "-o", str(obs), "--truth", str(truth),
                                  "--images", str(n)], check=True, capture_output=True)
            t = time.perf_counter()
            subprocess.run(cli + ["calibrate", str(obs), "-o", str(res)], check=True,
                           capture_output=True)
            dt = time.perf_counter() - t
            peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
            times.append(dt)
            print(f"{n:5d} images x 3 points: {dt:6.2f} s, peak RSS so far {peak:6.0f} MB")
    if len(times) > 1:
        slope = np.polyfit(np.log(a.images), np.log(times), 1)[0]
        print(f"time ~ N^{slope:.2f}")


if __name__ == "__main__":
    main()
