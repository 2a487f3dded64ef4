"""Accuracy of the analytical step and of the MLE against ground truth and the CRB.

    python benchmarks/bench_accuracy.py --sigma 2 --trials 100
    python benchmarks/bench_accuracy.py --sigma 1 --trials 100
    python benchmarks/bench_accuracy.py --sigma 1 --trials 100 --distortion

Each trial draws a new geometry (seeded by its index) of the paper's standard case. Prints
RMS attitude (deg) and position (cm; the points are in metres) errors over trials, the RMS of
the per-trial Cramer-Rao bound, the mean NEES of the MLE with its reported covariance
(6 = honest), and LM iterations. Trials run in parallel processes.
"""

from __future__ import annotations

import argparse
import os
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from mirror_factors import calibrate, pose_error
from mirror_factors.apps.study import cramer_rao
from mirror_factors.core.simulation import DEFAULT_CAMERA, STRONG_DISTORTION_CAMERA, simulate


def trial(job: tuple[int, argparse.Namespace]) -> dict:
    s, a = job
    cam = STRONG_DISTORTION_CAMERA if a.distortion else DEFAULT_CAMERA
    sc = simulate(np.random.default_rng(s), n_images=a.images, pixel_sigma=a.sigma,
                  camera=cam, mirror_distance=a.mirror_distance, rotation_deg=a.rotation_deg)
    res = calibrate(sc.observation_set(), seed=s)
    e = pose_error(res.cam_from_base, sc.cam_from_base)
    return {"init": pose_error(res.estimate.initial, sc.cam_from_base), "mle": e,
            "nees": float(e @ np.linalg.solve(res.covariance, e)),
            "crb": cramer_rao(sc), "iterations": res.timing.iterations}


def rms(e: np.ndarray) -> tuple[float, float]:
    return (float(np.degrees(np.sqrt(np.mean(np.sum(e[:, :3] ** 2, 1))))),
            float(100 * np.sqrt(np.mean(np.sum(e[:, 3:] ** 2, 1)))))


def main() -> None:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sigma", type=float, default=1.0)
    p.add_argument("--trials", type=int, default=50)
    p.add_argument("--images", type=int, default=200)
    p.add_argument("--mirror-distance", type=float, default=0.5)
    p.add_argument("--rotation-deg", type=float, default=30.0)
    p.add_argument("--distortion", action="store_true")
    p.add_argument("--first-seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    a = p.parse_args()
    seeds = range(a.first_seed, a.first_seed + a.trials)
    with ProcessPoolExecutor(a.workers) as pool:
        out = list(pool.map(trial, [(s, a) for s in seeds]))
    crb = np.array([o["crb"] for o in out])
    c_rot = float(np.degrees(np.sqrt(np.mean(np.trace(crb[:, :3, :3], axis1=1, axis2=2)))))
    c_t = float(100 * np.sqrt(np.mean(np.trace(crb[:, 3:, 3:], axis1=1, axis2=2))))
    ri, ti = rms(np.array([o["init"] for o in out]))
    rm, tm = rms(np.array([o["mle"] for o in out]))
    model = "OPENCV (strong distortion)" if a.distortion else "PINHOLE"
    print(f"{a.images} images, {a.sigma} px, mirror {a.mirror_distance} m, "
          f"+-{a.rotation_deg} deg, {model}, {a.trials} trials")
    print(f"analytical  RMS {ri:.4f} deg  {ti:.3f} cm   ({ri / c_rot:.2f}x, {ti / c_t:.2f}x CRB)")
    print(f"MLE         RMS {rm:.4f} deg  {tm:.3f} cm   ({rm / c_rot:.2f}x, {tm / c_t:.2f}x CRB)")
    print(f"CRB         RMS {c_rot:.4f} deg  {c_t:.3f} cm")
    nees = np.array([o["nees"] for o in out])
    print(f"MLE NEES mean {nees.mean():.2f} (6 expected; 95% band for this many trials "
          f"{6 - 1.96 * np.sqrt(12 / len(nees)):.2f}-{6 + 1.96 * np.sqrt(12 / len(nees)):.2f}),"
          f" LM iterations mean {np.mean([o['iterations'] for o in out]):.1f}")


if __name__ == "__main__":
    main()
