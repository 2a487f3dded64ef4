"""2. A robot in a world, a camera on it with unknown extrinsic, solved incrementally.

The camera sees world landmarks directly (known roughly, to +-0.3 m;
:class:`ExtrinsicProjectionFactor`) and, at every step, three body fiducials through a
hand-held mirror (:func:`add_mirror_image`). Odometry
(``BetweenFactorPose3``) links the body poses, a prior fixes the first. The extrinsic is
started from the analytical solution of the first five mirror images; then ``ISAM2`` takes
one step at a time.

The incremental pattern: each step's new factors and new variables go into a fresh graph
and ``Values``, and ``add_mirror_image(..., estimate=estimate)`` reads cam_from_base (to
fit the new mirror) from the solver's current estimate, so that the new-values container
holds only what ISAM2 does not have yet. :func:`isam2_params` (relinearisation threshold
1e-3, GTSAM's 0.1 stops far from the optimum) and :func:`isam2_relinearize` before the
final estimate reach the batch optimum: the script prints both graph errors.

    python examples/robot_isam2.py [--steps 60] [--seed 0] [--threshold 0.1 --no-relinearize]
"""

from __future__ import annotations

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, L, M, X

from mirror_factors import (
    ExtrinsicProjectionFactor,
    add_mirror_image,
    analytic_solution,
    isam2_params,
    isam2_relinearize,
    levenberg_marquardt,
    pose_error,
)
from mirror_factors.calibration.observations import parse_observations
from mirror_factors.core.simulation import DEFAULT_CAMERA, TRIANGLE, simulate


def main(steps: int = 20, seed: int = 0, verbose: bool = True,
         threshold: float = 1e-3, settle: bool = True) -> dict[str, float]:
    rng = np.random.default_rng(seed)
    cal = DEFAULT_CAMERA.calibration()
    # Body: x forward, y left, z up. Camera optical frame: z forward, x right, y down.
    base_from_cam_R = gtsam.Rot3(np.array([[0.0, 0, 1], [-1, 0, 0], [0, -1, 0]]))
    base_from_cam = gtsam.Pose3(base_from_cam_R.compose(gtsam.Rot3.Ypr(0.05, -0.03, 0.02)),
                                [0.25, 0.05, 0.40])
    cam_from_base = base_from_cam.inverse()
    fiducials = TRIANGLE + [0.05, -0.1, 0.3]  # on the robot, beside the camera
    mirror_views = simulate(rng, n_images=steps, pixel_sigma=1.0, points_in_base=fiducials,
                            cam_from_base=cam_from_base, rotation_deg=25.0)
    landmarks = np.column_stack([rng.uniform(4, 12, 60), rng.uniform(-5, 5, 60),
                                 rng.uniform(-0.5, 3.0, 60)])
    poses = [gtsam.Pose3(gtsam.Rot3.Yaw(0.04 * k), [0.3 * k, 0.02 * k**1.5, 0.0])
             for k in range(steps)]
    odo_noise = gtsam.noiseModel.Diagonal.Sigmas([0.01] * 3 + [0.02] * 3)
    pix_noise = gtsam.noiseModel.Isotropic.Sigma(2, 1.0)

    # Start the extrinsic from the analytical solution of the first five mirror images.
    first = mirror_views.observation_set().to_dict()
    first["images"] = first["images"][:5]
    guess = analytic_solution(parse_observations(first)).cam_from_base

    isam = gtsam.ISAM2(isam2_params(threshold))
    seen: set[int] = set()
    estimate = gtsam.Values()  # the solver's current estimate (empty before the first step)
    everything, start = gtsam.NonlinearFactorGraph(), gtsam.Values()  # for the batch check
    for k in range(steps):
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        if k == 0:
            graph.add(gtsam.PriorFactorPose3(B(0), poses[0],
                                             gtsam.noiseModel.Isotropic.Sigma(6, 1e-4)))
            values.insert(B(0), poses[0])
            values.insert(X(0), guess)
        else:
            odo = poses[k - 1].between(poses[k])
            graph.add(gtsam.BetweenFactorPose3(B(k - 1), B(k), odo.retract(
                odo_noise.sigmas() * rng.normal(size=6)), odo_noise))
            values.insert(B(k), estimate.atPose3(B(k - 1)).compose(odo))
        world_from_cam = poses[k].compose(base_from_cam)
        for i, p in enumerate(landmarks):
            p_cam = world_from_cam.transformTo(p)
            if p_cam[2] <= 0.5:
                continue
            uv = cal.uncalibrate(p_cam[:2] / p_cam[2])
            if not DEFAULT_CAMERA.in_image(uv[None])[0]:
                continue
            graph.add(ExtrinsicProjectionFactor(uv + rng.normal(size=2), pix_noise, B(k), X(0),
                                                L(i), cal))
            if i not in seen:  # a rough map: +-0.3 m, held by a weak 1 m prior
                seen.add(i)
                rough = p + rng.normal(scale=0.3, size=3)
                values.insert(L(i), rough)
                graph.add(gtsam.PriorFactorPoint3(L(i), rough,
                                                  gtsam.noiseModel.Isotropic.Sigma(3, 1.0)))
        obs = mirror_views.observations[k]
        # the new mirror M(k) is fitted from cam_from_base in values (step 0) or estimate
        add_mirror_image(graph, values, np.array(list(obs.values())),
                         np.array([mirror_views.points_in_base[i] for i in obs]), cal,
                         pix_noise, X(0), M(k), estimate=estimate)
        isam.update(graph, values)
        estimate = isam.calculateEstimate()
        everything.push_back(graph)
        start.insert(values)
    if settle:  # relinearise what relinearizeSkip left behind
        estimate = isam2_relinearize(isam)
    # the batch optimum of the same graph from the same initial values, for comparison
    batch = levenberg_marquardt(everything, start).values
    err0 = pose_error(guess, cam_from_base)
    err = pose_error(estimate.atPose3(X(0)), cam_from_base)
    err_batch = pose_error(batch.atPose3(X(0)), cam_from_base)
    out = {"initial_rot_deg": float(np.degrees(np.linalg.norm(err0[:3]))),
           "initial_trans_m": float(np.linalg.norm(err0[3:])),
           "rot_deg": float(np.degrees(np.linalg.norm(err[:3]))),
           "trans_m": float(np.linalg.norm(err[3:])),
           "last_pose_err_m": float(np.linalg.norm(
               estimate.atPose3(B(steps - 1)).translation() - poses[-1].translation())),
           "graph_error": float(everything.error(estimate)),
           "batch_graph_error": float(everything.error(batch)),
           "batch_rot_deg": float(np.degrees(np.linalg.norm(err_batch[:3]))),
           "batch_trans_m": float(np.linalg.norm(err_batch[3:]))}
    if verbose:
        print(f"extrinsic from 5 mirror images (analytical): {out['initial_rot_deg']:.3f} deg, "
              f"{100 * out['initial_trans_m']:.2f} cm from the truth")
        print(f"after {steps} ISAM2 steps with odometry, {len(seen)} landmarks and "
              f"{steps} mirror images: {out['rot_deg']:.3f} deg, {100 * out['trans_m']:.2f} cm;"
              f" last body pose {100 * out['last_pose_err_m']:.2f} cm off")
        print(f"graph error: ISAM2 {out['graph_error']:.1f}, batch optimum "
              f"{out['batch_graph_error']:.1f} (batch extrinsic {out['batch_rot_deg']:.3f} deg,"
              f" {100 * out['batch_trans_m']:.2f} cm)")
    return out


if __name__ == "__main__":
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=20, help="robot poses (mirror images)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threshold", type=float, default=1e-3,
                        help="ISAM2 relinearisation threshold (GTSAM's default: 0.1)")
    parser.add_argument("--no-relinearize", action="store_true",
                        help="read the estimate without isam2_relinearize first")
    args = parser.parse_args()
    main(args.steps, args.seed, threshold=args.threshold, settle=not args.no_relinearize)
