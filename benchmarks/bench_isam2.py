"""ISAM2 over a long trajectory with mirror images: how the time per step grows.

    python benchmarks/bench_isam2.py --poses 1000 2000

A body with odometry (``BetweenFactorPose3``), a rough prior on the extrinsic (0.1 rad /
0.1 m), a mirror image of 3 body fiducials at every 10th pose (``add_mirror_image``: one
``MirrorImageFactor`` and one mirror variable each), one ``ISAM2.update`` per pose; the
next pose and the extrinsic are read with ``calculateEstimatePose3(key)`` (the whole
``calculateEstimate()`` every step is itself O(poses)). Printed: the time of the last 10 %
of the steps per step, and the fitted growth exponent of that time in the number of poses.
The Python factors are called by ISAM2 with its internal ``Values``, which the bindings
copy on each call (the reason the project's batch LM exists): the cost per relinearised
mirror factor grows with the size of the graph.
"""

from __future__ import annotations

import argparse
import time

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, M, X

from mirror_factors import add_mirror_image
from mirror_factors.core.simulation import simulate


def run(n_poses: int, seed: int = 0) -> float:
    rng = np.random.default_rng(seed)
    sc = simulate(rng, n_images=n_poses // 10 + 1, rotation_deg=25.0)
    cal = sc.camera.calibration()
    pts = np.array(list(sc.points_in_base.values()))
    odo_noise = gtsam.noiseModel.Diagonal.Sigmas([0.01] * 3 + [0.02] * 3)
    pix = gtsam.noiseModel.Isotropic.Sigma(2, 1.0)
    params = gtsam.ISAM2Params()
    params.setRelinearizeThreshold(1e-3)
    isam = gtsam.ISAM2(params)
    pose = gtsam.Pose3()
    times = []
    for k in range(n_poses):
        t0 = time.perf_counter()
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        step = gtsam.Pose3(gtsam.Rot3.Yaw(0.01), [0.1, 0.0, 0.0])
        if k == 0:
            graph.add(gtsam.PriorFactorPose3(B(0), pose, gtsam.noiseModel.Isotropic.Sigma(6,
                                                                                      1e-4)))
            values.insert(B(0), pose)
            guess = sc.cam_from_base.retract(0.01 * rng.normal(size=6))
            values.insert(X(0), guess)
            # a rough prior on the extrinsic (one mirror image alone does not fix it)
            graph.add(gtsam.PriorFactorPose3(X(0), guess,
                                             gtsam.noiseModel.Isotropic.Sigma(6, 0.1)))
        else:
            graph.add(gtsam.BetweenFactorPose3(B(k - 1), B(k), step, odo_noise))
            values.insert(B(k), isam.calculateEstimatePose3(B(k - 1)).compose(step))
        if k % 10 == 0:
            obs = sc.observations[k // 10]
            current = gtsam.Values(values)
            if k > 0:
                current.insert(X(0), isam.calculateEstimatePose3(X(0)))
            add_mirror_image(graph, current, np.array(list(obs.values())), pts, cal, pix,
                             X(0), M(k // 10))
            values.insert(M(k // 10), current.atOrientedPlane3(M(k // 10)))
        isam.update(graph, values)
        times.append(time.perf_counter() - t0)
    tail = times[int(0.9 * n_poses):]
    return float(np.mean(tail))


def main() -> None:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--poses", type=int, nargs="+", default=[500, 1000, 2000])
    a = p.parse_args()
    rows = []
    for n in a.poses:
        per_step = run(n)
        rows.append((n, per_step))
        print(f"{n:6d} poses ({n // 10} mirror images): last 10 % of the steps "
              f"{1000 * per_step:.2f} ms per step", flush=True)
    if len(rows) >= 2:
        x, y = np.log([r[0] for r in rows]), np.log([r[1] for r in rows])
        print(f"time per step ~ poses^{np.polyfit(x, y, 1)[0]:.2f}")


if __name__ == "__main__":
    main()
