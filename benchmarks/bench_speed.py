"""Whole-command time and peak memory of `mirror-calib calibrate`, and its phases.

    python benchmarks/bench_speed.py                       # images 10..2000 x 3 points
    python benchmarks/bench_speed.py --images 200 --points 3 10 30 100

Each run is a fresh process (start-up, load, initializer, LM, marginals, write), timed from
outside; peak memory is that child's maximum resident set (from os.wait4). The result
file's ``timing_s`` gives the initializer and the refinement (LM + marginals) separately.
Prints the fitted growth exponent of each time in the varied size; ``--repeats`` gives the
median of several runs per size. Run it on an idle machine.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def run(cmd: list[str]) -> tuple[float, float]:
    """Wall time (s) and peak RSS (MB) of one child process."""
    t = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(proc.pid, 0)
    dt = time.perf_counter() - t
    if os.waitstatus_to_exitcode(status) != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed: {proc.stderr.read().decode()}")
    return dt, usage.ru_maxrss / 1024


def main() -> None:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--images", type=int, nargs="+", default=[10, 30, 100, 300, 1000, 2000])
    p.add_argument("--points", type=int, nargs="+", default=[3])
    p.add_argument("--repeats", type=int, default=1, help="runs per size (median reported)")
    a = p.parse_args()
    if len(a.images) > 1 and len(a.points) > 1:
        p.error("vary either --images or --points")
    cli = [sys.executable, "-m", "mirror_factors.apps.cli"]
    sizes, rows = [], []
    with tempfile.TemporaryDirectory() as d:
        for n in a.images:
            for k in a.points:
                obs, truth, res = (Path(d) / f"{x}_{n}_{k}.json" for x in ("o", "t", "r"))
                extra = [] if k == 3 else ["--extra-points", str(k - 3)]
                subprocess.run(cli + ["simulate", "-o", str(obs), "--truth", str(truth),
                                      "--images", str(n), *extra], check=True,
                               capture_output=True)
                runs = []
                for _ in range(a.repeats):
                    res.unlink(missing_ok=True)
                    wall, peak = run(cli + ["calibrate", str(obs), "-o", str(res)])
                    runs.append((wall, peak, json.loads(res.read_text())["timing_s"]))
                wall, peak, timing = sorted(runs, key=lambda r: r[0])[len(runs) // 2]
                sizes.append(n if len(a.images) > 1 else k)
                rows.append((wall, timing["initializer"], timing["refinement"]))
                print(f"{n:5d} images x {k:3d} points: command {wall:6.2f} s (initializer "
                      f"{timing['initializer']:.2f} s, refinement {timing['refinement']:.2f} s)"
                      f", peak RSS {peak:5.0f} MB")
    if len(sizes) > 2:
        big = [i for i, s in enumerate(sizes) if s >= np.median(sizes)]
        x = np.log([sizes[i] for i in big])
        for name, col in (("command", 0), ("initializer", 1), ("refinement", 2)):
            slope = np.polyfit(x, np.log([rows[i][col] for i in big]), 1)[0]
            print(f"{name:12s} time ~ size^{slope:.2f} (fitted over the larger half)")


if __name__ == "__main__":
    main()
