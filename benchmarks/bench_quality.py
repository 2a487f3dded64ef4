"""The self-check's false alarms on clean data and its detection of bad inputs.

    python benchmarks/bench_quality.py --trials 100

Clean cases (every verdict should be "good"): the standard case (200 images, 1 px), 20
images at 1 px, 10 images at 2 px, the OPENCV strong-distortion camera, 10 unknown body
points, "auto" pixel sigma, and the bundled Takahashi set (3 and 70 points). Faulty cases
(every verdict should be "suspect"), on 20 images at 1 px: point labels rotated in every
image (P1, P2, P3 given as P2, P3, P1), pixel_sigma stated as 0.1, the focal length 10 %
off, 20 % of the images' labels swapped, and 5 mirror poses repeated 12 times (counted once:
the covariance must not shrink; printed as the 3-sigma ratio to the 5 distinct images).
"""

from __future__ import annotations

import argparse
import json
import os
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import numpy as np

from mirror_factors import calibrate, parse_observations
from mirror_factors.apps.datasets import takahashi2012
from mirror_factors.core.simulation import STRONG_DISTORTION_CAMERA, simulate
from mirror_factors.errors import InputError

CLEAN = {
    "standard 200 images 1 px": dict(n_images=200),
    "20 images 1 px": dict(n_images=20),
    "10 images 2 px": dict(n_images=10, pixel_sigma=2.0),
    "OPENCV distortion": dict(n_images=200, camera=STRONG_DISTORTION_CAMERA),
    "10 unknown points": dict(n_images=200, n_unknown=10),
    "auto sigma": dict(n_images=50),
}
FAULTY = ("labels rotated", "sigma stated 0.1", "focal 10 % off", "20 % images mislabelled",
          "5 poses x 12 copies")


def _verdict(data: dict[str, Any], seed: int) -> tuple[str, list[str], Any]:
    try:
        res = calibrate(parse_observations(data), seed=seed)
    except InputError as e:  # a refusal is not a confident wrong answer
        return "refused", [str(e)], None
    return res.quality.verdict, [r.text for r in res.quality.reasons], res


def clean(job: tuple[str, int]) -> tuple[str, list[str]]:
    name, seed = job
    sc = simulate(np.random.default_rng(seed), **CLEAN[name])
    data = sc.observation_set().to_dict()
    if name == "auto sigma":
        data["pixel_sigma"] = "auto"
    v, reasons, _ = _verdict(data, seed)
    return v, reasons


def faulty(job: tuple[str, int]) -> tuple[str, list[str], float]:
    name, seed = job
    rng = np.random.default_rng(seed)
    sc = simulate(rng, n_images=20 if name != "5 poses x 12 copies" else 5)
    data = sc.observation_set().to_dict()
    ratio = float("nan")
    if name == "labels rotated":
        for img in data["images"]:
            o = img["observations"]
            img["observations"] = {"P1": o["P2"], "P2": o["P3"], "P3": o["P1"]}
    elif name == "sigma stated 0.1":
        data["pixel_sigma"] = 0.1
    elif name == "focal 10 % off":
        p = data["camera"]["params"]
        data["camera"]["params"] = [1.1 * p[0], 1.1 * p[1], *p[2:]]
    elif name == "20 % images mislabelled":
        for img in data["images"][::5]:
            o = img["observations"]
            img["observations"] = {"P1": o["P2"], "P2": o["P1"], "P3": o["P3"]}
    else:
        single = json.loads(json.dumps(data))
        data["images"] = [dict(img, name=f"{img['name']}_{k}") for img in data["images"]
                          for k in range(12)]
        base = calibrate(parse_observations(single), seed=seed)
        v, reasons, res = _verdict(data, seed)
        if res is not None:
            ratio = float(np.sqrt(np.trace(res.covariance) / np.trace(base.covariance)))
        return v, reasons, ratio
    v, reasons, _ = _verdict(data, seed)
    return v, reasons, ratio


def main() -> None:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--trials", type=int, default=100)
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    a = p.parse_args()
    with ProcessPoolExecutor(a.workers) as pool:
        print("clean data (false alarms: 'suspect' verdicts)")
        for name in CLEAN:
            out = list(pool.map(clean, [(name, s) for s in range(a.trials)]))
            bad = [r for v, r in out if v != "good"]
            print(f"  {name:28s}: {len(bad)} of {a.trials} not good"
                  + (f" (first: {bad[0][0][:120]})" if bad else ""), flush=True)
        for n in (3, 70):
            v, reasons, _ = _verdict(takahashi2012(n), 0)
            print(f"  Takahashi {n:2d} points          : {v}" + (f" ({reasons})" if reasons
                                                                 else ""))
        print("faulty data (detections: 'suspect' or refused)")
        for name in FAULTY:
            out = list(pool.map(faulty, [(name, s) for s in range(a.trials)]))
            hit = sum(v != "good" for v, _, _ in out)
            extra = ""
            if name == "5 poses x 12 copies":
                ratios = [r for _, _, r in out if np.isfinite(r)]
                extra = (f"; 3-sigma of 60 frames / of the 5 distinct: "
                         f"{np.median(ratios):.3f} (median)")
            print(f"  {name:28s}: {hit} of {a.trials} flagged{extra}", flush=True)


if __name__ == "__main__":
    main()
