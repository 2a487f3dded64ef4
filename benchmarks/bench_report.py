"""How big and how slow is ``report`` at many mirrors?

    python benchmarks/bench_report.py --images 1000

Simulates the standard case (the paper's three points, 1 px) with ``--images`` mirror poses
and a few outliers, calibrates it (not timed), then times ``report`` (``report.html``, the
PNGs and ``report.md``) and prints the size of ``report.html`` and of everything written.
The targets are under 10 MB and under 5 s at 1000 mirrors. ``--refine-intrinsics`` refines
the strong-distortion OPENCV camera too (the page then draws its distortion field).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from mirror_factors.apps.cli import main as cli
from mirror_factors.apps.report import make_report
from mirror_factors.calibration.observations import load_observations
from mirror_factors.core.simulation import STRONG_DISTORTION_CAMERA, simulate


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--images", type=int, default=1000, help="mirror poses")
    p.add_argument("--refine-intrinsics", action="store_true",
                   help="the OPENCV camera, intrinsics refined")
    p.add_argument("--repeat", type=int, default=3, help="timed runs (the best is printed)")
    a = p.parse_args()
    rng = np.random.default_rng(7)
    extra = {"camera": STRONG_DISTORTION_CAMERA} if a.refine_intrinsics else {}
    scene = simulate(rng, n_images=a.images, outlier_fraction=0.01, **extra)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        obs_path, res_path = folder / "obs.json", folder / "res.json"
        obs_path.write_text(json.dumps(scene.observation_set().to_dict()))
        args = ["calibrate", str(obs_path), "-o", str(res_path)]
        if a.refine_intrinsics:
            args += ["--refine-intrinsics", "focal,principal,distortion"]
        if cli(args) not in (0, 3):
            raise SystemExit("calibration failed")
        obs = load_observations(obs_path)
        times = []
        for k in range(a.repeat):
            out = folder / f"rep{k}"
            t0 = time.perf_counter()
            written = make_report(res_path, obs, obs_path, out)
            times.append(time.perf_counter() - t0)
        html = (out / "report.html").stat().st_size
        total = sum(f.stat().st_size for f in written)
    print(f"report at {a.images} mirrors{' (intrinsics refined)' if a.refine_intrinsics else ''}"
          f": {min(times):.2f} s (best of {a.repeat}; all {', '.join(f'{t:.2f}' for t in times)}"
          f" s), report.html {html / 1e6:.2f} MB, {len(written)} files {total / 1e6:.2f} MB")


if __name__ == "__main__":
    main()
