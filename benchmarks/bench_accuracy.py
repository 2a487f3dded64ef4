"""Accuracy of the analytical step and of the MLE against ground truth and the CRB.

    python benchmarks/bench_accuracy.py --sigma 2 --trials 20            # issue 3 target
    python benchmarks/bench_accuracy.py --sigma 1 --trials 20 --distortion   # issue 4

Prints RMS attitude (deg) and position (same unit as the points, here m -> cm) errors over
trials, the RMS of the per-trial Cramer-Rao bound, and the mean NEES of the MLE (6 = honest).
"""

from __future__ import annotations

import argparse

import numpy as np
from common import cramer_rao

from mirror_factors.geometry import pose_error
from mirror_factors.observations import parse_observations
from mirror_factors.pipeline import calibrate
from mirror_factors.simulation import DEFAULT_CAMERA, STRONG_DISTORTION_CAMERA, simulate


def rms(e: np.ndarray) -> tuple[float, float]:
    return (float(np.degrees(np.sqrt(np.mean(np.sum(e[:, :3] ** 2, 1))))),
            float(100 * np.sqrt(np.mean(np.sum(e[:, 3:] ** 2, 1)))))


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--sigma", type=float, default=1.0)
    p.add_argument("--trials", type=int, default=20)
    p.add_argument("--images", type=int, default=200)
    p.add_argument("--mirror-distance", type=float, default=0.5)
    p.add_argument("--distortion", action="store_true")
    a = p.parse_args()
    cam = STRONG_DISTORTION_CAMERA if a.distortion else DEFAULT_CAMERA
    E_init, E_mle, nees, crb, its = [], [], [], [], []
    for s in range(a.trials):
        sc = simulate(np.random.default_rng(s), n_images=a.images, pixel_sigma=a.sigma,
                      camera=cam, mirror_distance=a.mirror_distance)
        obs = parse_observations(sc.observation_dict())
        res = calibrate(obs, seed=s)
        E_init.append(pose_error(res.initial, sc.cam_from_base))
        e = pose_error(res.cam_from_base, sc.cam_from_base)
        E_mle.append(e)
        nees.append(float(e @ np.linalg.solve(res.covariance, e)))
        crb.append(cramer_rao(sc, a.sigma))
        its.append(res.iterations)
    crb = np.array(crb)
    c_rot = float(np.degrees(np.sqrt(np.mean(np.trace(crb[:, :3, :3], axis1=1, axis2=2)))))
    c_t = float(100 * np.sqrt(np.mean(np.trace(crb[:, 3:, 3:], axis1=1, axis2=2))))
    ri, ti = rms(np.array(E_init))
    rm, tm = rms(np.array(E_mle))
    print(f"standard case, {a.images} images, {a.sigma} px, {cam.model}, {a.trials} trials")
    print(f"analytical  RMS {ri:.3f} deg  {ti:.2f} cm   ({ri / c_rot:.2f}x, {ti / c_t:.2f}x CRB)")
    print(f"MLE         RMS {rm:.3f} deg  {tm:.2f} cm   ({rm / c_rot:.2f}x, {tm / c_t:.2f}x CRB)")
    print(f"CRB         RMS {c_rot:.3f} deg  {c_t:.2f} cm")
    print(f"MLE mean NEES {np.mean(nees):.2f} (6 expected), mean LM iterations {np.mean(its):.1f}")


if __name__ == "__main__":
    main()
