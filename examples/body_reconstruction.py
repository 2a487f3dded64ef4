"""4. Joint calibration and reconstruction of body points unknown in the base frame.

Three fiducials are known in the base frame; five more body points are not (``null`` in the
observation file). They are triangulated from their mirror views (the paper's Appendix 2,
eq. 24-25) and estimated with the calibration by maximum likelihood.

    python examples/body_reconstruction.py
"""

from __future__ import annotations

import numpy as np

from mirror_factors import calibrate
from mirror_factors.core.simulation import simulate


def main(n_images: int = 100, seed: int = 3, verbose: bool = True) -> dict[str, float]:
    sc = simulate(np.random.default_rng(seed), n_images=n_images, pixel_sigma=1.0,
                  n_unknown=5)
    result = calibrate(sc.observation_set(), seed=seed)
    errors, nees = [], []
    for pid, p in result.estimate.points.items():
        cov = result.uncertainty.points[pid]
        e = p - sc.points_in_base[pid]
        errors.append(float(np.linalg.norm(e)))
        nees.append(float(e @ np.linalg.solve(cov, e)))
        if verbose:
            sd3 = 3 * np.sqrt(np.diag(cov))
            print(f"{pid}: [{p[0]: .4f}, {p[1]: .4f}, {p[2]: .4f}] m, error "
                  f"{1000 * errors[-1]:.2f} mm, 3-sigma [{1000 * sd3[0]:.2f}, "
                  f"{1000 * sd3[1]:.2f}, {1000 * sd3[2]:.2f}] mm")
    rms = float(np.sqrt(np.mean(np.square(errors))))
    if verbose:
        print(f"RMS point error {1000 * rms:.2f} mm over {len(errors)} points, "
              f"{n_images} images at 1 px")
    return {"rms_m": rms, "mean_nees": float(np.mean(nees)), "points": len(errors)}


if __name__ == "__main__":
    main()
