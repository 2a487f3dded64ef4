"""A simulated 3-camera rig: are the pairwise transforms inside their reported uncertainty?

    python benchmarks/bench_rig.py --trials 100

Three cameras on one body (a pinhole, the strong-distortion OPENCV one, a pinhole), each with
its own mirror views (standard case, 1 px) of the same three body points and no common view.
Per pair: RMS attitude / position error of ``to_from_from`` and the mean NEES of its
propagated 6x6 covariance (6 expected).
"""

from __future__ import annotations

import argparse
import math
import os
from concurrent.futures import ProcessPoolExecutor

import gtsam
import numpy as np

from mirror_factors import pose_error
from mirror_factors.calibration.rig import calibrate_rig, relatives
from mirror_factors.core.simulation import STRONG_DISTORTION_CAMERA, simulate


def trial(job: tuple[int, int]) -> list[tuple[str, np.ndarray, float]]:
    seed, images = job
    rng = np.random.default_rng(seed)
    cams = [None, STRONG_DISTORTION_CAMERA, None]
    scenes = [simulate(rng, n_images=images, **({"camera": c} if c else {})) for c in cams]
    rig = calibrate_rig(["c0", "c1", "c2"],
                        [s.observation_set() for s in scenes], seed=seed)
    out = []
    for r in relatives(rig):
        i, j = int(r["from"][1]), int(r["to"][1])
        truth = scenes[j].cam_from_base * scenes[i].cam_from_base.inverse()
        est = gtsam.Pose3(gtsam.Rot3(np.array(r["rotation"])), np.array(r["translation"]))
        e = pose_error(est, truth)
        out.append((f"{r['to']}_from_{r['from']}", e,
                    float(e @ np.linalg.solve(np.array(r["covariance"]), e))))
    return out


def main() -> None:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--trials", type=int, default=100)
    p.add_argument("--images", type=int, default=50)
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    a = p.parse_args()
    with ProcessPoolExecutor(a.workers) as pool:
        rows = [x for out in pool.map(trial, [(s, a.images) for s in range(a.trials)])
                for x in out]
    print(f"3-camera rig, {a.images} images per camera, 1 px, {a.trials} trials")
    for pair in sorted({r[0] for r in rows}):
        e = np.array([r[1] for r in rows if r[0] == pair])
        nees = np.mean([r[2] for r in rows if r[0] == pair])
        rot = math.degrees(np.sqrt(np.mean(np.sum(e[:, :3] ** 2, axis=1))))
        pos = 100 * np.sqrt(np.mean(np.sum(e[:, 3:] ** 2, axis=1)))
        print(f"  {pair}: RMS {rot:.3f} deg, {pos:.3f} cm; mean NEES {nees:.2f} (6 expected)")


if __name__ == "__main__":
    main()
