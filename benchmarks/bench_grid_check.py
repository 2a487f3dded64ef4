"""What the X-junction check on detected chessboard grids (``targets.saddle_grid``) costs
and catches: every grid ``find_chessboard`` returns with the check off is judged against the
rendered truth (right: every corner within 2 px of a true one) and by the check.

    python benchmarks/bench_grid_check.py                  # seeds 0-2 (~8 min idle)
    python benchmarks/bench_grid_check.py --seeds 0 1      # seed 0 only

Frames: the chessboard scenarios of ``bench_captures.py`` and the harder ones of
``bench_detect_failures.py`` (rendered, seen through a mirror), and the bundled real frames
altered as ``bench_detect_failures.py --validate`` alters them (no truth there: a rejected
one is listed). Printed: each wrong grid (how far off, whether the check passes it), each
right grid the check would give up (none may be), and the totals.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_detect_failures as failures  # noqa: E402

from mirror_factors.frontend import targets  # noqa: E402
from mirror_factors.frontend.rendering import render_capture  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, nargs=2, default=(0, 3), metavar=("FIRST", "END"),
                        help="seeds FIRST..END-1 of every rendered scenario (default 0 3)")
    args = parser.parse_args()
    found = right_lost = wrong = wrong_passed = 0
    for name, case in failures.chessboard_cases().items():
        tgt = case.board.target
        for seed in range(*args.seeds):
            cap = render_capture(case.camera, case.board, case.views, seed, case.defects,
                                 case.scene)
            for k, v in enumerate(cap.views):
                c = targets.find_chessboard(v.image, tgt, check_grid=False)
                if c is None:
                    continue
                truth = v.corners_px[np.isfinite(v.corners_px).all(axis=1)]
                off = (np.linalg.norm(c[:, None] - truth[None], axis=2).min(axis=1).max()
                       if len(truth) else np.inf)
                ok = targets.saddle_grid(v.image, c, (tgt.cols, tgt.rows))
                found += 1
                if off > 2:
                    wrong += 1
                    wrong_passed += ok
                    print(f"wrong grid: {name} seed {seed} view {k}, {off:.1f} px off, "
                          f"check {'passes it' if ok else 'gives it up'}")
                elif not ok:
                    right_lost += 1
                    print(f"RIGHT GRID GIVEN UP: {name} seed {seed} view {k}")
    rng = np.random.default_rng(0)
    bundled = bundled_lost = 0
    b = failures.BUNDLED
    for g in failures.bundled_frames():
        for key, img in failures.augmented(g, rng).items():
            c = targets.find_chessboard(img, b, check_grid=False)
            if c is None:
                continue
            bundled += 1
            if not targets.saddle_grid(img, c, (b.cols, b.rows)):
                bundled_lost += 1
                print(f"bundled frame given up: {key}")
    print(f"rendered grids {found}: wrong {wrong} (given up {wrong - wrong_passed}, passed "
          f"{wrong_passed}), right ones given up {right_lost}; bundled grids {bundled}, given "
          f"up {bundled_lost}")


if __name__ == "__main__":
    main()
