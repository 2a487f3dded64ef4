"""Every supported camera model calibrates at the Cramer-Rao bound, with an honest covariance.

    python benchmarks/bench_models.py --trials 50            # every model
    python benchmarks/bench_models.py --models EUCM FOV --trials 100

Per model (one example camera each, ``mirror_factors.core.simulation.MODEL_EXAMPLES``):
the standard case (3 points, 200 images, mirror 0.5 m, +-30 deg, 1 px) with a new geometry
each trial, calibrated by ``calibrate(robust="none")``. Prints the MLE's RMS attitude and
position errors over the RMS of the per-trial bound (inverse Fisher information at the truth,
mirrors marginalised), and the mean NEES of the reported covariance (6 expected).
"""

from __future__ import annotations

import argparse
import os
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from mirror_factors import calibrate, pose_error
from mirror_factors.apps.study import cramer_rao, rms_against_bound
from mirror_factors.core.simulation import MODEL_EXAMPLES, simulate


def trial(job: tuple[str, int, int]) -> tuple[np.ndarray, np.ndarray, float] | None:
    model, seed, images = job
    sc = simulate(np.random.default_rng(seed), n_images=images, pixel_sigma=1.0,
                  camera=MODEL_EXAMPLES[model])
    res = calibrate(sc.observation_set(), robust="none", seed=seed)
    err = pose_error(res.cam_from_base, sc.cam_from_base)
    return err, np.diag(cramer_rao(sc)), float(err @ np.linalg.solve(res.covariance, err))


def main() -> None:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--models", nargs="+", default=list(MODEL_EXAMPLES))
    p.add_argument("--trials", type=int, default=50)
    p.add_argument("--images", type=int, default=200)
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    a = p.parse_args()
    print(f"{a.images} images, 1 px, {a.trials} trials per model")
    print(f"{'model':28s} {'MLE deg':>8s} {'CRB deg':>8s} {'ratio':>6s} {'MLE cm':>7s} "
          f"{'CRB cm':>7s} {'ratio':>6s} {'NEES':>6s}")
    with ProcessPoolExecutor(a.workers) as pool:
        for model in a.models:
            out = list(pool.map(trial, [(model, s, a.images) for s in range(a.trials)]))
            r = rms_against_bound([o[0] for o in out], [o[1] for o in out])
            rot, rot_b = r["rot_deg"], r["crb_rot_deg"]
            pos, pos_b = 100 * r["pos"], 100 * r["crb_pos"]
            nees = np.mean([o[2] for o in out])
            print(f"{model:28s} {rot:8.4f} {rot_b:8.4f} {rot / rot_b:6.2f} {pos:7.3f} "
                  f"{pos_b:7.3f} {pos / pos_b:6.2f} {nees:6.2f}", flush=True)


if __name__ == "__main__":
    main()
