"""Cost of one linearisation: per-point MirrorProjectionFactor vs per-image MirrorImageFactor,
and the per-image factors evaluated in bulk by BatchedGraph (what the pipeline's LM does).

    python benchmarks/bench_factors.py --images 1000 --points 3

Prints the time of linearize and error for the three forms of the same problem.
"""

from __future__ import annotations

import argparse
import time

import gtsam
import numpy as np
from gtsam.symbol_shorthand import M, X

from mirror_factors import BatchedGraph, MirrorImageFactor, MirrorProjectionFactor
from mirror_factors.core.simulation import DEFAULT_CAMERA, STRONG_DISTORTION_CAMERA, simulate


def best_of(f, repeat: int = 5) -> float:
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        f()
        times.append(time.perf_counter() - t)
    return min(times)


def main() -> None:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--images", type=int, default=1000)
    p.add_argument("--points", type=int, default=3)
    a = p.parse_args()
    rng = np.random.default_rng(0)
    pts = None if a.points == 3 else rng.uniform(-0.1, 0.1, (a.points, 3))
    for cam in (DEFAULT_CAMERA, STRONG_DISTORTION_CAMERA):
        sc = simulate(np.random.default_rng(1), n_images=a.images, camera=cam,
                      points_in_base=pts, rotation_deg=20.0)
        cal = cam.calibration()
        per_point, per_image = gtsam.NonlinearFactorGraph(), gtsam.NonlinearFactorGraph()
        values = gtsam.Values()
        values.insert(X(0), sc.cam_from_base)
        unit2 = gtsam.noiseModel.Isotropic.Sigma(2, 1.0)
        for j, obs in enumerate(sc.observations):
            P = np.array([sc.points_in_base[k] for k in obs])
            Z = np.array(list(obs.values()))
            for z, q in zip(Z, P, strict=True):
                per_point.add(MirrorProjectionFactor(z, unit2, X(0), M(j), q, cal))
            per_image.add(MirrorImageFactor(Z, gtsam.noiseModel.Isotropic.Sigma(2 * len(Z), 1.0),
                                            X(0), M(j), P, cal))
            values.insert(M(j), sc.mirrors[j])
        batched = BatchedGraph(per_image)
        for name, g in (("per-point", per_point), ("per-image", per_image),
                        ("batched", batched)):
            lin = best_of(lambda g=g, v=values: g.linearize(v))
            err = best_of(lambda g=g, v=values: g.error(v))
            size = per_image.size() if g is batched else g.size()
            print(f"{cam.model:8s} {name:9s}: {size:6d} factors, linearize {1e3 * lin:7.1f} ms,"
                  f" error {1e3 * err:6.1f} ms  ({a.images} images x {a.points} points)")


if __name__ == "__main__":
    main()
