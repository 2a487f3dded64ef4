"""Gross outliers: are they found, do inliers stay, is the pose spoiled?

    python benchmarks/bench_outliers.py --fractions 0 0.02 0.05 --trials 20

Standard case (3 points, 200 images, 1 px) with a fraction of the observations moved by
20-100 px in a random direction. Per fraction: planted outliers removed from the estimate
(flagged, or their whole image dropped), false alarms among the images kept, images
dropped, the RMS attitude and position error of the result and its mean NEES (6 = honest).
Trials run in parallel processes, seeded by their index.
"""

from __future__ import annotations

import argparse
import os
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from mirror_factors import calibrate, pose_error
from mirror_factors.core.simulation import simulate


def trial(job: tuple[int, float, int]) -> tuple[int, int, int, int, float, float, float]:
    seed, fraction, n_images = job
    sc = simulate(np.random.default_rng(seed), n_images=n_images, outlier_fraction=fraction)
    res = calibrate(sc.observation_set(), seed=seed)
    names = [f"sim_{j:04d}" for j in range(n_images)]
    dropped = {n for n, used in zip(names, res.data.used, strict=True) if not used}
    planted = {(names[j], k) for j, k in sc.outliers}
    flagged = {tuple(o) for o in res.data.outliers}
    removed = {o for o in planted if o[0] in dropped or o in flagged}
    false_alarms = {o for o in flagged - planted if o[0] not in dropped}
    e = pose_error(res.cam_from_base, sc.cam_from_base)
    nees = float(e @ np.linalg.solve(res.covariance, e))
    return (len(planted), len(removed), len(false_alarms), len(dropped),
            float(np.degrees(np.linalg.norm(e[:3]))), float(np.linalg.norm(e[3:])), nees)


def main() -> None:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--fractions", type=float, nargs="+", default=[0.0, 0.02, 0.05])
    p.add_argument("--trials", type=int, default=20)
    p.add_argument("--images", type=int, default=200)
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    a = p.parse_args()
    with ProcessPoolExecutor(a.workers) as ex:
        for fraction in a.fractions:
            rows = np.array(list(ex.map(trial, [(s, fraction, a.images)
                                                for s in range(a.trials)])))
            planted, removed, false_alarms, dropped = rows[:, :4].sum(axis=0).astype(int)
            rot = np.sqrt(np.mean(rows[:, 4] ** 2))
            pos = 100 * np.sqrt(np.mean(rows[:, 5] ** 2))
            n_obs = 3 * a.images * a.trials
            print(f"outliers {100 * fraction:4.1f} %: planted {planted}, removed {removed} "
                  f"(flagged or image dropped), false alarms in kept images {false_alarms} of "
                  f"{n_obs} observations, images dropped {dropped} of {a.images * a.trials}; "
                  f"RMS {rot:.3f} deg {pos:.3f} cm, NEES {rows[:, 6].mean():.2f}")


if __name__ == "__main__":
    main()
