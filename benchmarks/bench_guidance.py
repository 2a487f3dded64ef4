"""Does the guidance of ``mirror-calib live`` shorten a capture? Poses to reach the targets.

    python benchmarks/bench_guidance.py --trials 100

Two simulated operators per trial, on the same scene:

* guided: the first three poses as ``live`` asks before it has an estimate (facing the
  camera, then tilted about two axes), then each suggestion of
  :func:`mirror_factors.calibration.guidance.suggest`, followed with human error (uniform
  +-10 deg added to each tilt angle, the distance off by up to +-20 %); a pose whose
  reflections leave the image is retried (the person sees the target leave the view). The
  suggestion is computed at an estimate of cam_from_base drawn from the current Cramer-Rao
  bound (as a calibration of these poses would be off), capped at 5 deg and 5 cm;
  it stops when the suggestion says "done" (every direction within the targets at the
  estimate with room for the estimate's own error, :func:`guidance.done_ratio`; at least 3
  poses, the fewest that determine a calibration: whether their covariance holds is the
  calibration's verdict, good here); each pose's estimate is a fresh
  draw, so a capture gets a new chance to stop early at every pose (harder on the rule
  than a calibration's estimates, which change little from one pose to the next);
* random: the mirror waved uniformly within the geometry's tilt range about both axes
  (the distance within its range), poses leaving the image redrawn; it stops when the
  Cramer-Rao bound *at the truth* meets the targets in every direction (at least 3 poses):
  an oracle, which needs no room for an estimate's error, so the guided/random ratio is, if
  anything, unfavourable to the guidance.

Both ends are judged by the Cramer-Rao bound at the truth, at the known 1 px (the data are
simulated without outliers: the verdict would be good; live's rule for an estimated pixel
sigma is not exercised here). Geometries: the standard one (the paper's triangle,
or a 9x6 board of 3 cm squares, mirror 0.45-0.55 m, +-30 deg, 1024x768 f=600) and the
robot-like one (3 fiducials 0.25-0.45 m beside the camera, mirror 1.3-1.7 m, +-20 deg,
640x480 f=525), 1 px. Printed per case: the median and mean poses of each operator, their
ratio, trials where an operator hit the pose cap, guided "done" claims the true bound does
not support (any axis over 1.2x its target), final poses with a weak direction
(quality's rule: the largest attitude or position 1-sigma over 3x the smallest and over its
floor: a direction far better known than the others counts too), guided ends with a
direction (any, in target units) worse than the targets where the random operator's end
has it within them, and guided ends with any direction over the targets at the truth
(whatever the random operator reached; the random one never ends so unless at the cap).
``--same-range`` also runs the guided operator held to the random one's tilt range.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from typing import Any

import gtsam
import numpy as np

from mirror_factors.calibration import guidance
from mirror_factors.calibration.quality import WEAK_RATIO
from mirror_factors.core.cameras import Camera
from mirror_factors.core.simulation import TRIANGLE, random_rotation, simulate

j, i = np.mgrid[0:6, 0:9]
BOARD = np.column_stack([0.03 * i.ravel(), 0.03 * j.ravel(), np.zeros(54)])
ROBOT_CAMERA = Camera("PINHOLE", 640, 480, (525.0, 525.0, 320.0, 240.0))
TILT_ERROR_DEG = 10.0
DISTANCE_ERROR = 0.2


@dataclass(frozen=True)
class Case:
    geometry: str  # "standard" or "robot"
    board: bool
    target_deg: float
    target_mm: float


CASES = {
    "standard-3points": Case("standard", False, 0.3, 5.0),
    "standard-board": Case("standard", True, 0.1, 1.0),
    "robot-3fiducials": Case("robot", False, 1.0, 20.0),
}


@dataclass
class Scene:
    camera: Camera
    cam_from_base: gtsam.Pose3
    points: np.ndarray  # (P, 3) base frame, metres
    distance: tuple[float, float]  # mirror distance range
    tilt_deg: float  # the random operator's range


def scene(case: Case, rng: np.random.Generator) -> Scene:
    if case.geometry == "standard":
        pts = BOARD if case.board else TRIANGLE
        sc = simulate(rng, n_images=1, points_in_base=pts)
        return Scene(sc.camera, sc.cam_from_base, pts, (0.45, 0.55), 30.0)
    # fiducials beside the camera: 0.25-0.45 m off its axis, up to 10 cm behind it
    p_cam = []
    for _ in range(3):
        phi, r = rng.uniform(0, 2 * math.pi), rng.uniform(0.25, 0.45)
        p_cam.append([r * math.cos(phi), r * math.sin(phi), rng.uniform(-0.1, 0.0)])
    base_from_cam = gtsam.Pose3(random_rotation(rng), rng.normal(size=3))
    pts = np.array([base_from_cam.transformFrom(np.array(p)) for p in p_cam])
    return Scene(ROBOT_CAMERA, base_from_cam.inverse(), pts, (1.3, 1.7), 20.0)


class Bound:
    """The Cramer-Rao bound of the poses taken so far, their information summed as they come."""

    def __init__(self, sc: Scene) -> None:
        self.sc, self.info, self.n = sc, np.zeros((6, 6)), 0

    def add(self, normal: np.ndarray, distance: float) -> np.ndarray:
        sc = self.sc
        self.info += guidance.mirror_information(sc.cam_from_base, normal[None],
                                                 np.array([distance]), sc.points, sc.camera,
                                                 1.0)[0]
        self.n += 1
        return guidance.covariance_of(self.info) if self.n >= 3 else np.full((6, 6), np.inf)


def weak(cov: np.ndarray, sc: Scene) -> bool:
    scale = float(np.linalg.norm(sc.cam_from_base.inverse().translation()))
    for block, floor in ((cov[:3, :3], math.radians(0.1)), (cov[3:, 3:], 0.01 * scale)):
        sd = np.sqrt(np.maximum(np.linalg.eigvalsh(block), 0.0))
        if sd[-1] > floor and sd[-1] > WEAK_RATIO * max(sd[0], 1e-300):
            return True
    return False


def missed(cov: np.ndarray, other: np.ndarray, targets: guidance.Targets) -> bool:
    """A direction (any, not only the axes) known worse than the targets by ``cov`` but
    within them by ``other``: among the eigenvectors of ``cov`` and the generalised ones of
    (``cov``, ``other``), in target units."""
    D = targets.vector()
    A, B = cov / np.outer(D, D), other / np.outer(D, D)
    if not (np.all(np.isfinite(A)) and np.all(np.isfinite(B))):
        return bool(np.all(np.isfinite(B)))
    _, V = np.linalg.eigh(0.5 * (A + A.T))
    vals, W = np.linalg.eig(np.linalg.solve(0.5 * (B + B.T), 0.5 * (A + A.T)))
    dirs = np.column_stack([V, np.real(W)])
    dirs /= np.linalg.norm(dirs, axis=0)
    g = np.einsum("ik,ij,jk->k", dirs, A, dirs)
    r = np.einsum("ik,ij,jk->k", dirs, B, dirs)
    return bool(np.any((g > 1.0) & (r <= 1.0)))


def random_operator(sc: Scene, targets: guidance.Targets, rng: np.random.Generator,
                    cap: int) -> tuple[int, np.ndarray]:
    normals: list = []
    distances: list = []
    t = math.radians(sc.tilt_deg)
    crb = Bound(sc)
    while len(normals) < cap:
        for _ in range(500):
            n = guidance.normal_from_angles(rng.uniform(-t, t), rng.uniform(-t, t))
            d = rng.uniform(*sc.distance)
            if guidance.visible(sc.cam_from_base, n[None], np.array([d]), sc.points,
                                sc.camera)[0]:
                break
        else:
            raise RuntimeError("no visible random mirror pose")
        normals.append(n)
        distances.append(d)
        cov = crb.add(n, d)
        if len(normals) >= guidance.MIN_POSES and guidance.targets_met(cov, targets):
            break
    return len(normals), cov


def _estimate(sc: Scene, cov: np.ndarray, rng: np.random.Generator) -> gtsam.Pose3:
    """cam_from_base off by a draw from the bound (capped at 5 deg, 5 cm)."""
    e = rng.multivariate_normal(np.zeros(6), 0.5 * (cov + cov.T), method="eigh")
    rot, pos = np.linalg.norm(e[:3]), np.linalg.norm(e[3:])
    e[:3] *= min(1.0, math.radians(5.0) / max(rot, 1e-300))
    e[3:] *= min(1.0, 0.05 / max(pos, 1e-300))
    R = gtsam.Rot3.Expmap(e[:3]) * sc.cam_from_base.rotation()
    return gtsam.Pose3(R, sc.cam_from_base.translation() + e[3:])


def guided_operator(sc: Scene, targets: guidance.Targets, rng: np.random.Generator,
                    cap: int, reach_deg: float) -> tuple[int, np.ndarray, bool]:
    """Poses taken, the true bound at the end, and whether it ended by "done"."""
    err = math.radians(TILT_ERROR_DEG)
    d0 = 0.5 * sum(sc.distance)
    top, side, dist = 0.0, 0.0, d0
    normals: list = []
    distances: list = []
    cov = np.full((6, 6), np.inf)
    crb = Bound(sc)
    while len(normals) < cap:
        k = len(normals)
        if k < len(guidance.OPENING_DEG):
            goal_top, goal_side = (math.radians(a) for a in guidance.OPENING_DEG[k])
            factor = 1.0
        else:
            estimate = _estimate(sc, cov, rng)
            s = guidance.suggest(estimate, np.array(normals), np.array(distances), sc.points,
                                 sc.camera, 1.0, targets, reach_deg=reach_deg)
            if s.done:
                return len(normals), cov, True
            if s.normal is None:  # nothing reachable in view: the person faces the camera
                goal_top, goal_side, factor = 0.0, 0.0, d0 / dist
            else:
                goal_top = top + math.radians(s.top_deg)
                goal_side = side + math.radians(s.side_deg)
                factor = s.distance_factor
        for _ in range(200):  # the person's attempt, redone while the target leaves the view
            a = goal_top + rng.uniform(-err, err)
            b = goal_side + rng.uniform(-err, err)
            d = dist * factor * rng.uniform(1 - DISTANCE_ERROR, 1 + DISTANCE_ERROR)
            n = guidance.normal_from_angles(a, b)
            if guidance.visible(sc.cam_from_base, n[None], np.array([d]), sc.points,
                                sc.camera)[0]:
                break
        else:  # cannot follow: back to facing the camera at the start distance
            a, b, d = 0.0, 0.0, d0
            n = guidance.normal_from_angles(a, b)
        top, side, dist = a, b, d
        normals.append(n)
        distances.append(d)
        cov = crb.add(n, d)
    return len(normals), cov, False


def trial(job: tuple[str, int, int, bool]) -> dict[str, Any]:
    name, seed, cap, same_range = job
    case = CASES[name]
    targets = guidance.Targets(math.radians(case.target_deg), case.target_mm / 1000.0)
    sc = scene(case, np.random.default_rng(seed))
    out: dict[str, Any] = {}
    n, cov = random_operator(sc, targets, np.random.default_rng([seed, 1]), cap)
    random_cov = cov
    out["random"] = n
    out["random_met"] = guidance.targets_met(cov, targets)
    out["random_weak"] = weak(cov, sc)
    runs = [("guided", guidance.MAX_FROM_MEAN_DEG)]
    if same_range:
        runs.append(("guided_same_range", sc.tilt_deg))
    for key, reach in runs:
        start = time.perf_counter()
        n, cov, done = guided_operator(sc, targets, np.random.default_rng([seed, 2]), cap,
                                       reach)
        sigma = guidance.per_axis_sigma(cov)
        out[key] = n
        out[f"{key}_done"] = done
        out[f"{key}_unsupported"] = bool(done and not np.all(sigma <= 1.2 * targets.vector()))
        out[f"{key}_weak"] = weak(cov, sc)
        out[f"{key}_missed"] = missed(cov, random_cov, targets)
        out[f"{key}_worst"] = guidance.worst_ratio(cov, targets)
        out[f"{key}_seconds_per_pose"] = (time.perf_counter() - start) / n
    return out


def summary(name: str, rows: list[dict[str, Any]], cap: int, keys: list[str]) -> list[str]:
    c = CASES[name]
    lines = [f"{name} (targets {c.target_deg:g} deg, {c.target_mm:g} mm in every direction "
             f"at 1 px; {len(rows)} trials, cap {cap} poses):"]
    rnd = [r["random"] for r in rows]
    lines.append(f"  random : median {statistics.median(rnd):.0f}, mean {statistics.mean(rnd):.1f}"
                 f" poses; {sum(not r['random_met'] for r in rows)} at the cap without the "
                 f"targets; ends with a weak direction: {sum(r['random_weak'] for r in rows)}")
    for key in keys:
        g = [r[key] for r in rows]
        ratio = [r[key] / r["random"] for r in rows]
        worse = sum(r["random_met"] and not r[f"{key}_done"] for r in rows)
        lines.append(
            f"  {key:7s}: median {statistics.median(g):.0f}, mean {statistics.mean(g):.1f} poses;"
            f" guided/random: median {statistics.median(ratio):.2f}, mean of totals "
            f"{sum(g) / sum(rnd):.2f}; not done by the cap where random met the targets: "
            f"{worse}; 'done' the true bound does not support (>1.2x target): "
            f"{sum(r[f'{key}_unsupported'] for r in rows)}; ends with a weak direction: "
            f"{sum(r[f'{key}_weak'] for r in rows)}; ends with a direction worse than the "
            f"targets that random's end has within them: {sum(r[f'{key}_missed'] for r in rows)}"
            f"; ends over the targets (any direction, the true bound): "
            f"{sum(r[f'{key}_worst'] > 1.0 for r in rows)} (the worst direction at the end, "
            "true bound over target: median "
            f"{statistics.median(r[f'{key}_worst'] for r in rows):.2f}, max "
            f"{max(r[f'{key}_worst'] for r in rows):.2f}); "
            f"{1000 * statistics.mean(r[f'{key}_seconds_per_pose'] for r in rows):.1f} ms "
            "per guided pose")
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog="Full run: python benchmarks/bench_guidance.py "
                                        "--trials 100")
    ap.add_argument("--trials", type=int, default=10, help="trials per case (default 10)")
    ap.add_argument("--cases", default=",".join(CASES),
                    help="comma list of: " + ", ".join(CASES))
    ap.add_argument("--cap", type=int, default=600, help="most poses an operator takes")
    ap.add_argument("--seed", type=int, default=0, help="first trial's seed")
    ap.add_argument("--same-range", action="store_true",
                    help="also the guided operator held to the random one's tilt range")
    ap.add_argument("--workers", type=int, default=0, help="processes (0: one per core)")
    args = ap.parse_args()
    names = [c.strip() for c in args.cases.split(",") if c.strip()]
    for name in names:
        if name not in CASES:
            ap.error(f"unknown case {name!r}")
    workers = args.workers or os.cpu_count() or 1
    keys = ["guided"] + (["guided_same_range"] if args.same_range else [])
    for name in names:
        jobs = [(name, args.seed + k, args.cap, args.same_range) for k in range(args.trials)]
        if workers == 1:
            rows = [trial(j) for j in jobs]
        else:
            with ProcessPoolExecutor(workers) as pool:
                rows = list(pool.map(trial, jobs))
        print("\n".join(summary(name, rows, args.cap, keys)), flush=True)


if __name__ == "__main__":
    main()
