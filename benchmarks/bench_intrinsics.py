"""Intrinsics estimated through the mirror, jointly with cam_from_base, against the bound.

    python benchmarks/bench_intrinsics.py --trials 50

A 9x6 chessboard (3 cm squares) on the body, an OPENCV camera (1024 x 768, f = 600 px,
k1 = -0.28), mirror 0.5 m, +-30 deg, 0.5 px; 5, 10 and 20 mirror poses. ``calibrate`` gets
the camera with its focal lengths 10 % too long and principal point 20 px off, and refines
focal, principal point and distortion (``refine_intrinsics``). Printed per setting: RMS
attitude / position error over the bound with the intrinsics free (inverse Fisher
information, mirrors and intrinsics marginalised), RMS focal error over its bound, the mean
NEES of the reported 6x6 covariance (6 expected) and of the reported intrinsic covariance
over the parameters refined (8 expected when none is held), the distortion terms held at
their input values (here the true ones: the views do not determine the camera over the
whole image) and the verdicts.
"""

from __future__ import annotations

import argparse
import os
from collections import Counter
from concurrent.futures import ProcessPoolExecutor

import gtsam
import numpy as np
from gtsam.symbol_shorthand import K

from mirror_factors import calibrate, parse_observations, pose_error
from mirror_factors.apps.study import cramer_rao, rms_against_bound, scenario_graph
from mirror_factors.core.simulation import STRONG_DISTORTION_CAMERA, simulate

GROUPS = ("focal", "principal", "distortion")
j, i = np.mgrid[0:6, 0:9]
BOARD = np.column_stack([0.03 * i.ravel() - 0.12, 0.03 * j.ravel() - 0.075, np.zeros(54)])


def trial(job: tuple[int, int]) -> tuple[np.ndarray, ...]:
    images, seed = job
    cam = STRONG_DISTORTION_CAMERA
    sc = simulate(np.random.default_rng(seed), n_images=images, pixel_sigma=0.5, camera=cam,
                  points_in_base=BOARD)
    data = sc.observation_set().to_dict()
    p = list(cam.params)
    p[0] *= 1.1
    p[1] *= 1.1
    p[2] += 20.0
    p[3] -= 20.0
    data["camera"]["params"] = p
    res = calibrate(parse_observations(data), robust="none", seed=seed,
                    refine_intrinsics=GROUPS)
    err = pose_error(res.cam_from_base, sc.cam_from_base)
    d_cam = np.asarray(res.estimate.camera.params) - np.asarray(cam.params)
    graph, truth = scenario_graph(sc, GROUPS)
    cov_k = gtsam.Marginals(graph, truth).marginalCovariance(K(0))
    crb = cramer_rao(sc, GROUPS)
    names = str(cam.params_info).split(", ")
    free = np.array([names.index(n) for n in res.uncertainty.refined_parameters])
    nees_k = float(d_cam[free] @ np.linalg.solve(res.uncertainty.camera[np.ix_(free, free)],
                                                 d_cam[free]))
    return (err, np.diag(crb), float(err @ np.linalg.solve(res.covariance, err)), d_cam,
            np.diag(cov_k), nees_k, len(free), tuple(res.uncertainty.held_parameters),
            res.quality.verdict)


def main() -> None:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--trials", type=int, default=50)
    p.add_argument("--images", type=int, nargs="+", default=[5, 10, 20])
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    a = p.parse_args()
    print(f"9x6 board, OPENCV camera, 0.5 px, start 10 % / 20 px off, {a.trials} trials")
    with ProcessPoolExecutor(a.workers) as pool:
        for n in a.images:
            out = list(pool.map(trial, [(n, s) for s in range(a.trials)]))
            r = rms_against_bound([o[0] for o in out], [o[1] for o in out])
            rot, rot_b = r["rot_deg"], r["crb_rot_deg"]
            pos, pos_b = 100 * r["pos"], 100 * r["crb_pos"]
            df = np.array([o[3][:2] for o in out])
            f_b = np.sqrt(np.mean([o[4][:2].sum() for o in out]))
            f_rms = np.sqrt(np.mean(np.sum(df**2, axis=1)))
            print(f"{n:3d} mirror poses: attitude {rot:.4f} deg (bound {rot_b:.4f}, "
                  f"{rot / rot_b:.2f}x), position {pos:.3f} cm (bound {pos_b:.3f}, "
                  f"{pos / pos_b:.2f}x), focal {f_rms:.3f} px (bound {f_b:.3f}, "
                  f"{f_rms / f_b:.2f}x), NEES {np.mean([o[2] for o in out]):.2f} "
                  f"(6), intrinsics NEES {np.mean([o[5] for o in out]):.2f} "
                  f"({np.mean([o[6] for o in out]):.3g}); held {dict(Counter(o[7] for o in out))}"
                  f", verdicts {dict(Counter(o[8] for o in out))}", flush=True)


if __name__ == "__main__":
    main()
