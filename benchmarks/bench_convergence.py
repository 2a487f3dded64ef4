"""Does the MLE started from the analytical solution reach the global minimum?

    python benchmarks/bench_convergence.py --trials 100

For each trial, LM is run from the analytical solution (what `calibrate` does, with
--robust none) and from the ground truth; the trial counts as converged to the global
minimum when its cost is no higher than the truth-started one (relative 1e-6): the lowest
minimum known. With few images the cost can have several minima of similar depth, and the
one nearest the truth is then not always the lowest; how often the two runs end at
different poses is printed too. Also prints LM iterations from the analytical start and from
a naive start (the true cam_from_base rotated by 30 deg about a random axis and shifted by
20 cm, every mirror fronto-parallel at 0.5 m), the paper's "about 7 versus 18".
"""

from __future__ import annotations

import argparse
import os
from concurrent.futures import ProcessPoolExecutor

import gtsam
import numpy as np
from gtsam.symbol_shorthand import M, X

from mirror_factors import calibrate, levenberg_marquardt
from mirror_factors.apps.study import naive_start, scenario_graph
from mirror_factors.core.simulation import simulate

SETTINGS = {
    "standard (200 images, 1 px, 0.5 m)": dict(n_images=200, pixel_sigma=1.0),
    "5 images, 2 px, mirror 1 m": dict(n_images=5, pixel_sigma=2.0, mirror_distance=1.0),
    "5 images, 2 px, 0.5 m": dict(n_images=5, pixel_sigma=2.0),
    "20 images, 2 px, mirror 1 m": dict(n_images=20, pixel_sigma=2.0, mirror_distance=1.0),
}


def trial(job):
    seed, kwargs = job
    sc = simulate(np.random.default_rng(seed), **kwargs)
    res = calibrate(sc.observation_set(), robust="none", seed=seed)
    graph, truth = scenario_graph(sc)
    best = levenberg_marquardt(graph, truth).values
    mine = gtsam.Values()
    mine.insert(X(0), res.cam_from_base)
    for j, m in enumerate(res.estimate.mirrors):
        mine.insert(M(j), m if m is not None else sc.mirrors[j])
    e_best, e_mine = graph.error(best), graph.error(mine)
    ok = e_mine <= e_best * (1 + 1e-6) + 1e-12
    same_pose = best.atPose3(X(0)).equals(res.cam_from_base, 1e-6)
    naive = levenberg_marquardt(graph, naive_start(sc, seed, 0.5))
    if naive.succeeded:
        naive_its = naive.iterations
        naive_ok = graph.error(naive.values) <= e_best * (1 + 1e-6) + 1e-12
    else:  # e.g. every point invalid from that start
        naive_its, naive_ok = -1, False
    return ok, res.timing.iterations, naive_its, naive_ok, same_pose


def main() -> None:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--trials", type=int, default=100)
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    a = p.parse_args()
    with ProcessPoolExecutor(a.workers) as pool:
        for name, kwargs in SETTINGS.items():
            out = list(pool.map(trial, [(s, kwargs) for s in range(a.trials)]))
            conv = np.mean([o[0] for o in out])
            its = np.mean([o[1] for o in out])
            naive = [o[2] for o in out if o[2] >= 0]
            naive_ok = np.mean([o[3] for o in out])
            same = np.mean([o[4] for o in out])
            print(f"{name:30s}: global minimum {100 * conv:5.1f}% of {a.trials} (same pose "
                  f"as the truth-started run {100 * same:5.1f}%); LM iterations "
                  f"{its:.1f} from the analytical start, "
                  f"{np.mean(naive) if naive else float('nan'):.1f} from a naive start "
                  f"(which reaches the minimum {100 * naive_ok:.0f}%)")


if __name__ == "__main__":
    main()
