"""Hard cases for getting to the global minimum, each over many trials.

    python benchmarks/bench_hard_cases.py --trials 100

Cases: a 9x6 board (3 cm squares) in 10 mirror poses with 5 % of the observations replaced
by random pixels; the paper's robot geometry (3 fiducials near the camera, mirror 1.35-1.65
m away, +-20 deg, 50 images, 1 px); 4 images at 1 px and at 2 px; the standard case with the
points 30 m from the base origin and in millimetres. Per case: refusals (exit 2) although
the bound is finite, results worse than 5x the bound (attitude or position error over the
RMS Cramer-Rao bound of that trial), the fraction at the global minimum (the final cost on
the result's inliers no higher than that of LM started from the truth on the same factors),
images dropped on clean data, and the mean NEES. For the offset / unit case also the
largest difference of the analytical attitude from the one in metres at the origin.
"""

from __future__ import annotations

import argparse
import json
import math
import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from typing import Any

import gtsam
import numpy as np
from gtsam.symbol_shorthand import M, X

from mirror_factors import calibrate, levenberg_marquardt, parse_observations, pose_error
from mirror_factors.apps.study import cramer_rao
from mirror_factors.calibration.problem import Problem, build_graph
from mirror_factors.core.geometry import rotation_angle_deg
from mirror_factors.core.simulation import perturbed, simulate
from mirror_factors.errors import InputError

j, i = np.mgrid[0:6, 0:9]
BOARD = np.column_stack([0.03 * i.ravel(), 0.03 * j.ravel(), np.zeros(54)])
CASES: dict[str, dict[str, Any]] = {
    "board 10 images, 5 % outliers": dict(n_images=10, points_in_base=BOARD, rotation_deg=28,
                                          outliers=0.05),
    "robot geometry, 50 images": dict(n_images=50, mirror_distance=1.5, rotation_deg=20),
    "4 images, 1 px": dict(n_images=4),
    "4 images, 2 px": dict(n_images=4, pixel_sigma=2.0),
    "points 30 m off, millimetres": dict(n_images=200, offset=30.0, scale=1000.0),
}


def _corrupt(data: dict[str, Any], fraction: float, rng: np.random.Generator) -> None:
    w, h = data["camera"]["width"], data["camera"]["height"]
    for img in data["images"]:
        for k in img["observations"]:
            if rng.uniform() < fraction:
                img["observations"][k] = [float(rng.uniform(0, w)), float(rng.uniform(0, h))]


def trial(job: tuple[str, int]) -> dict[str, Any]:
    name, seed = job
    kw = dict(CASES[name])
    fraction = kw.pop("outliers", 0.0)
    offset, scale = kw.pop("offset", 0.0), kw.pop("scale", 1.0)
    rng = np.random.default_rng(seed)
    sc = simulate(rng, **kw)
    data = sc.observation_set().to_dict()
    crb_full = cramer_rao(sc)
    if offset or scale != 1.0:  # the bound in the shifted, scaled base frame
        Ro = sc.cam_from_base.rotation().matrix() @ np.full(3, offset)
        skew = np.array([[0, -Ro[2], Ro[1]], [Ro[2], 0, -Ro[0]], [-Ro[1], Ro[0], 0]])
        J = np.eye(6)
        J[3:, :3], J[3:, 3:] = -scale * skew, scale * np.eye(3)
        crb_full = J @ crb_full @ J.T
    crb = np.diag(crb_full)
    bound = (math.sqrt(crb[:3].sum()), math.sqrt(crb[3:].sum()))
    out: dict[str, Any] = {"bound_finite": bool(np.all(np.isfinite(crb)))}
    if fraction:
        _corrupt(data, fraction, np.random.default_rng([seed, 7]))
    truth = sc.cam_from_base
    if offset or scale != 1.0:
        data["points"] = {k: [scale * (x - offset) for x in v] for k, v in data["points"].items()}
        data["units"] = "mm"
        # p_C = R p_B + t with p_B = p'/s + off: t' = s (t + R off)
        R = truth.rotation().matrix()
        truth = gtsam.Pose3(truth.rotation(), scale * (truth.translation() + R @ np.full(3,
                                                                                     offset)))
        from initializers import analytic_solution

        ref = analytic_solution(sc.observation_set(), seed=seed)
        mine = analytic_solution(parse_observations(data), seed=seed)
        out["init_rot_diff_deg"] = rotation_angle_deg(mine.cam_from_base.rotation().matrix(),
                                                      ref.cam_from_base.rotation().matrix())
    try:
        res = calibrate(parse_observations(data), seed=seed)
    except InputError as e:
        out["refused"] = str(e)
        return out
    e = pose_error(res.cam_from_base, truth)
    out["ratio"] = max(np.linalg.norm(e[:3]) / bound[0], np.linalg.norm(e[3:]) / bound[1])
    out["nees"] = float(e @ np.linalg.solve(res.covariance, e))
    out["dropped"] = len(res.data.used) - sum(res.data.used)
    out["verdict"] = res.quality.verdict
    # global minimum: LM from the truth on the result's own inlier factors
    obs = parse_observations(data)
    bad = {tuple(o) for o in res.data.outliers}
    problem = replace(Problem.of(obs, used=res.data.used, pixel_sigma=res.sigmas.used),
                      active=tuple(np.array([(img.name, pid) not in bad for pid in
                                             img.point_ids]) for img in obs.images))
    start = gtsam.Values()
    start.insert(X(0), truth)
    mine = gtsam.Values()
    mine.insert(X(0), res.cam_from_base)
    for jj, used in enumerate(res.data.used):
        if used:
            start.insert(M(jj), sc.mirrors[jj] if scale == 1.0 else res.estimate.mirrors[jj])
            mine.insert(M(jj), res.estimate.mirrors[jj])
    graph = build_graph(problem, None, start)
    best = levenberg_marquardt(graph, start).values
    out["global"] = bool(graph.error(mine) <= graph.error(best) * (1 + 1e-6) + 1e-9)
    return out


SLAM_CASE = "SLAM graph, rough start 20 deg / 20 cm"


def slam_trial(seed: int) -> dict[str, Any]:
    """A 300-pose odometry graph with the mirror image of 3 fiducials at every 10th pose, the
    extrinsic started 20 deg / 20 cm off: add_mirror_image fits each mirror from that guess
    (cheirality respected), the project's LM solves the whole graph."""
    from gtsam.symbol_shorthand import B

    from mirror_factors import add_mirror_image

    rng = np.random.default_rng(seed)
    sc = simulate(rng, n_images=30, rotation_deg=25.0)
    cal = sc.camera.calibration()
    guess = perturbed(sc.cam_from_base, rng, 20.0, 0.2)
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    odo_noise = gtsam.noiseModel.Diagonal.Sigmas([0.01] * 3 + [0.02] * 3)
    poses = [gtsam.Pose3(gtsam.Rot3.Yaw(0.02 * k), [0.1 * k, 0.0, 0.0]) for k in range(300)]
    graph.add(gtsam.PriorFactorPose3(B(0), poses[0], gtsam.noiseModel.Isotropic.Sigma(6, 1e-4)))
    values.insert(B(0), poses[0])
    for k in range(1, 300):
        odo = poses[k - 1].between(poses[k])
        graph.add(gtsam.BetweenFactorPose3(B(k - 1), B(k), odo.retract(
            odo_noise.sigmas() * rng.normal(size=6)), odo_noise))
        values.insert(B(k), poses[k])
    values.insert(X(0), guess)
    pts = np.array(list(sc.points_in_base.values()))
    out: dict[str, Any] = {"bound_finite": True}
    try:
        for j, obs in enumerate(sc.observations):
            add_mirror_image(graph, values, np.array(list(obs.values())), pts, cal,
                             gtsam.noiseModel.Isotropic.Sigma(2, 1.0), X(0), M(10 * j))
    except ValueError as e:
        out["refused"] = str(e)
        return out
    res = levenberg_marquardt(graph, values)
    if not res.succeeded:
        out["refused"] = res.message
        return out
    crb = np.diag(cramer_rao(sc))
    e = pose_error(res.values.atPose3(X(0)), sc.cam_from_base)
    out["ratio"] = max(np.linalg.norm(e[:3]) / math.sqrt(crb[:3].sum()),
                       np.linalg.norm(e[3:]) / math.sqrt(crb[3:].sum()))
    from mirror_factors import BatchedGraph
    from mirror_factors.core.geometry import tangent_to_camera_frame

    J = tangent_to_camera_frame(res.values.atPose3(X(0)))
    cov = J @ BatchedGraph(graph).marginals(res.values).marginalCovariance(X(0)) @ J.T
    out["nees"] = float(e @ np.linalg.solve(cov, e))
    out["dropped"] = 0
    out["verdict"] = "good"
    truth = gtsam.Values(values)
    truth.update(X(0), sc.cam_from_base)
    for j, plane in enumerate(sc.mirrors):
        truth.update(M(10 * j), plane)
    best = levenberg_marquardt(graph, truth)
    out["global"] = bool(res.error <= best.error * (1 + 1e-6) + 1e-9)
    return out


def _run(job: tuple[str, int]) -> dict[str, Any]:
    return slam_trial(job[1]) if job[0] == SLAM_CASE else trial(job)


def main() -> None:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--trials", type=int, default=100)
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    p.add_argument("--cases", nargs="+", default=[*CASES, SLAM_CASE], choices=[*CASES, SLAM_CASE],
                   metavar="CASE", help="cases by name (default: all): %(choices)s")
    a = p.parse_args()
    with ProcessPoolExecutor(a.workers) as pool:
        for name in a.cases:
            out = list(pool.map(_run, [(name, s) for s in range(a.trials)]))
            done = [o for o in out if "refused" not in o]
            refused = [o for o in out if "refused" in o and o["bound_finite"]]
            worse = sum(o["ratio"] > 5 for o in done)
            glob = sum(o["global"] for o in done)
            line = (f"{name:32s}: refused {len(refused)} (bound finite), worse than 5x bound "
                    f"{worse}, global minimum {glob}/{len(out)}, suspect "
                    f"{sum(o['verdict'] != 'good' for o in done)}, images dropped "
                    f"{sum(o['dropped'] for o in done)}, mean NEES "
                    f"{np.mean([o['nees'] for o in done]) if done else float('nan'):.2f}")
            diffs = [o["init_rot_diff_deg"] for o in out if "init_rot_diff_deg" in o]
            if diffs:
                line += f", analytical attitude vs metres at the origin: max {max(diffs):.2e} deg"
            print(line, flush=True)
            if refused:
                print("    first refusal: " + json.dumps(refused[0]["refused"])[:160])


if __name__ == "__main__":
    main()
