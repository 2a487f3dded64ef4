"""Does the verdict's covariance check hold with few mirror poses? Old rule against new.

    python benchmarks/bench_few_poses.py --trials 200

Clean simulated calibrations with few mirror poses: the paper's 3-point target at 3, 4 and 5
images (1 px and 2 px, stated), a 9x6 board (3 cm squares) at 3 images (0.3 px), and the
3-point target at 5 images with the sigma estimated ("auto"). Per case, for the former rule
(suspect under 4 usable mirror poses; every other rule as now) and the verdict as it is (the
profile check of the fit's nonlinearity, the camera-frame check of the covariance (counted
as "nonlinear (camera frame)"), and an estimated sigma's residual dof): the good
verdicts, their mean NEES and how many of them lie beyond the 99.9 % chi-square quantile
(22.46, 6 dof), and the reasons of the suspect ones. Refusals are counted apart.
"""

from __future__ import annotations

import argparse
import os
from collections import Counter
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import numpy as np

from mirror_factors import calibrate, parse_observations, pose_error
from mirror_factors.core.simulation import simulate
from mirror_factors.errors import InputError

BEYOND = 22.458  # chi-square 6 dof, 99.9 %
j, i = np.mgrid[0:6, 0:9]
BOARD = np.column_stack([0.03 * i.ravel(), 0.03 * j.ravel(), np.zeros(54)])
CASES: dict[str, dict[str, Any]] = {
    "3 points, 3 images, 1 px": dict(n_images=3),
    "3 points, 4 images, 1 px": dict(n_images=4),
    "3 points, 5 images, 1 px": dict(n_images=5),
    "3 points, 3 images, 2 px": dict(n_images=3, pixel_sigma=2.0),
    "3 points, 4 images, 2 px": dict(n_images=4, pixel_sigma=2.0),
    "3 points, 5 images, 2 px": dict(n_images=5, pixel_sigma=2.0),
    "9x6 board, 3 images, 0.3 px": dict(n_images=3, points_in_base=BOARD, rotation_deg=28,
                                        pixel_sigma=0.3),
    "3 points, 5 images, 1 px, auto sigma": dict(n_images=5, auto=True),
}
NEW_CODES = {"nonlinear", "few_dof"}  # the rules that replaced the image count


def trial(job: tuple[str, int]) -> dict[str, Any]:
    name, seed = job
    kw = dict(CASES[name])
    auto = kw.pop("auto", False)
    sc = simulate(np.random.default_rng(seed), **kw)
    data = sc.observation_set().to_dict()
    if auto:
        data["pixel_sigma"] = "auto"
    try:
        res = calibrate(parse_observations(data), seed=seed)
    except InputError as e:
        return {"refused": str(e)}
    e = pose_error(res.cam_from_base, sc.cam_from_base)
    codes = res.quality.codes
    # the camera-frame check (quality.chart_reason) is told apart from the profile's
    named = [f"{r.code} (camera frame)" if "translation bends" in r.text else r.code
             for r in res.quality.reasons]
    return {"nees": float(e @ np.linalg.solve(res.covariance, e)), "codes": codes,
            "named": named, "old_good": sum(res.data.used) >= 4 and not set(codes) - NEW_CODES}


def _summary(nees: np.ndarray, good: np.ndarray) -> str:
    if not good.any():
        return "good 0"
    return (f"good {int(good.sum())}, NEES {nees[good].mean():.2f}, beyond 99.9 % "
            f"{int((nees[good] > BEYOND).sum())} ({100 * np.mean(nees[good] > BEYOND):.1f} %)")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--trials", type=int, default=200)
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    p.add_argument("--cases", nargs="+", default=list(CASES), choices=list(CASES),
                   metavar="CASE", help="cases by name, quoted (default: all): "
                   + "; ".join(CASES))
    a = p.parse_args()
    with ProcessPoolExecutor(a.workers) as pool:
        for name in a.cases:
            out = list(pool.map(trial, [(name, s) for s in range(a.trials)]))
            done = [o for o in out if "refused" not in o]
            nees = np.array([o["nees"] for o in done])
            old = np.array([o["old_good"] for o in done], dtype=bool)
            new = np.array([not o["codes"] for o in done], dtype=bool)
            reasons = Counter(c for o in done for c in o["named"])
            print(f"{name}: refused {len(out) - len(done)}/{len(out)}, all NEES "
                  f"{nees.mean():.2f} (beyond {int((nees > BEYOND).sum())}); former rule: "
                  f"{_summary(nees, old)}; now: {_summary(nees, new)}; suspect reasons now "
                  f"{dict(reasons)}", flush=True)


if __name__ == "__main__":
    main()
