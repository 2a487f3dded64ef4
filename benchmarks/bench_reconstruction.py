"""Unknown body points: accuracy and honesty of their reported covariance.

    python benchmarks/bench_reconstruction.py --trials 50

Standard case (200 images, 1 px) with 4 extra body points within 20 cm of the known ones,
written as null. Prints the RMS position error of the reconstructed points and their mean
normalised error squared with the reported 3x3 covariance (3 expected).
"""

from __future__ import annotations

import argparse
import os
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from mirror_factors import calibrate
from mirror_factors.core.simulation import simulate


def trial(job):
    seed, n_images, sigma = job
    sc = simulate(np.random.default_rng(seed), n_images=n_images, pixel_sigma=sigma,
                  n_unknown=4)
    res = calibrate(sc.observation_set(), seed=seed)
    out = []
    for pid, p in res.estimate.points.items():
        cov = res.uncertainty.points[pid]
        e = p - sc.points_in_base[pid]
        out.append((float(e @ e), float(e @ np.linalg.solve(cov, e))))
    return out, res.timing.seconds


def main() -> None:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--trials", type=int, default=50)
    p.add_argument("--images", type=int, default=200)
    p.add_argument("--sigma", type=float, default=1.0)
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    a = p.parse_args()
    with ProcessPoolExecutor(a.workers) as pool:
        results = list(pool.map(trial, [(s, a.images, a.sigma) for s in range(a.trials)]))
    pts = [x for r, _ in results for x in r]
    rms = np.sqrt(np.mean([x[0] for x in pts]))
    nees = np.mean([x[1] for x in pts])
    band = 1.96 * np.sqrt(6 / len(pts))
    print(f"{a.images} images, {a.sigma} px, {a.trials} trials, {len(pts)} reconstructed "
          f"points (of {4 * a.trials})")
    print(f"RMS point error {1000 * rms:.2f} mm; mean NEES {nees:.2f} (3 expected, 95% band "
          f"{3 - band:.2f}-{3 + band:.2f} if independent); mean calibrate time "
          f"{np.mean([t for _, t in results]):.2f} s")


if __name__ == "__main__":
    main()
