"""``mirror-calib``: calibrate, simulate, demo.

Every bad input ends with one line ``error: ...`` on stderr and exit status 2, and no output
file is written (results go to a temporary name and are renamed at the end). Existing files
are never replaced without ``--force``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from mirror_factors.errors import InputError


def _version() -> str:
    from mirror_factors import __version__

    return __version__


def _cmd_calibrate(args: argparse.Namespace) -> int:
    from mirror_factors.observations import load_observations
    from mirror_factors.pipeline import calibrate
    from mirror_factors.results import result_dict, summary, write_json_atomic

    out = Path(args.output)
    if out.exists() and not args.force:
        raise InputError(f"{out} exists; pass --force to overwrite it")
    if Path(args.observations).resolve() == out.resolve():
        raise InputError("the result would overwrite the observation file")
    obs = load_observations(args.observations)
    result = calibrate(obs, robust=args.robust, seed=args.seed, init_only=args.init_only)
    write_json_atomic(out, result_dict(result, obs), force=args.force)
    print(summary(result, obs, init_only=args.init_only))
    print(f"result written to {out}")
    return 0


def _cmd_simulate(args: argparse.Namespace) -> int:
    from mirror_factors.results import write_json_atomic
    from mirror_factors.simulation import DEFAULT_CAMERA, STRONG_DISTORTION_CAMERA, simulate

    if args.images < 3:
        raise InputError(f"--images must be at least 3, got {args.images}")
    if not (args.sigma >= 0 and np.isfinite(args.sigma)):
        raise InputError(f"--sigma must be a non-negative number, got {args.sigma}")
    if not (args.mirror_distance > 0 and np.isfinite(args.mirror_distance)):
        raise InputError(f"--mirror-distance must be positive, got {args.mirror_distance}")
    if not (0 < args.rotation_deg < 80):
        raise InputError(f"--rotation-deg must be in (0, 80), got {args.rotation_deg}")
    if not (0 <= args.unknown <= 100):
        raise InputError(f"--unknown must be between 0 and 100, got {args.unknown}")
    if not (0 <= args.outliers < 0.5):
        raise InputError(f"--outliers must be a fraction in [0, 0.5), got {args.outliers}")
    for path in (args.output, args.truth):
        if Path(path).exists() and not args.force:
            raise InputError(f"{path} exists; pass --force to overwrite it")
    camera = STRONG_DISTORTION_CAMERA if args.distortion else DEFAULT_CAMERA
    try:
        scenario = simulate(np.random.default_rng(args.seed), n_images=args.images,
                            pixel_sigma=args.sigma, mirror_distance=args.mirror_distance,
                            rotation_deg=args.rotation_deg, camera=camera,
                            outlier_fraction=args.outliers, n_unknown=args.unknown)
    except RuntimeError as e:
        raise InputError(str(e)) from None
    write_json_atomic(args.truth, scenario.truth_dict(), force=args.force)
    write_json_atomic(args.output, scenario.observation_dict(), force=args.force)
    print(f"{args.images} images of {len(scenario.points_in_base)} points written to "
          f"{args.output}; ground truth in {args.truth}")
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from mirror_factors.datasets import takahashi2012
    from mirror_factors.observations import parse_observations
    from mirror_factors.pipeline import calibrate
    from mirror_factors.results import result_dict, summary, write_json_atomic

    root = Path(args.output)
    names = ("observations_70.json", "result_70.json", "observations_3.json",
             "result_3.json", "summary.txt")
    if root.exists() and not root.is_dir():
        raise InputError(f"{root} exists and is not a directory")
    clash = [n for n in names if (root / n).exists()]
    if clash and not args.force:
        raise InputError(f"{root / clash[0]} exists; pass --force to overwrite it")
    root.mkdir(parents=True, exist_ok=True)
    text = ["Takahashi, Nobuhara, Matsuyama (CVPR 2012): chessboard through a mirror, "
            "5 mirror poses, units mm"]
    for n in (70, 3):
        data = takahashi2012(n)
        obs = parse_observations(data, source=f"takahashi2012 ({n} points)")
        result = calibrate(obs, robust=args.robust, seed=args.seed)
        write_json_atomic(root / f"observations_{n}.json", data, force=True)
        write_json_atomic(root / f"result_{n}.json", result_dict(result, obs), force=True)
        text += ["", f"== {n} points per image ==", summary(result, obs)]
    (root / "summary.txt").write_text("\n".join(text) + "\n")
    print("\n".join(text))
    print(f"\nresults written to {root}/")
    return 0


class _Parser(argparse.ArgumentParser):
    """argparse that reports a usage error in the project's one-line form."""

    def error(self, message: str):  # type: ignore[override]
        self.exit(2, f"error: {self.prog}: {message} (see --help)\n")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="mirror-calib",
        description="Mirror-based extrinsic camera calibration (Hesch, Mourikis, Roumeliotis)"
                    " with GTSAM.")
    p.add_argument("--version", action="version", version=f"mirror-calib {_version()}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    c = sub.add_parser("calibrate", help="calibrate cam_from_base from an observation file")
    c.add_argument("observations", metavar="OBS.json")
    c.add_argument("-o", "--output", required=True, metavar="RESULT.json")
    c.add_argument("--init-only", action="store_true",
                   help="write the analytical solution only, no refinement")
    c.add_argument("--robust", choices=["auto", "huber", "cauchy", "none"], default="auto")
    c.add_argument("--seed", type=int, default=0)
    c.add_argument("--force", action="store_true", help="overwrite an existing result")
    c.set_defaults(func=_cmd_calibrate)

    s = sub.add_parser("simulate", help="simulate the paper's standard case")
    s.add_argument("-o", "--output", required=True, metavar="OBS.json")
    s.add_argument("--truth", required=True, metavar="TRUTH.json")
    s.add_argument("--images", type=int, default=200)
    s.add_argument("--sigma", type=float, default=1.0, help="pixel noise (px)")
    s.add_argument("--mirror-distance", type=float, default=0.5, help="metres")
    s.add_argument("--rotation-deg", type=float, default=30.0)
    s.add_argument("--outliers", type=float, default=0.0, help="fraction of gross outliers")
    s.add_argument("--distortion", action="store_true", help="strongly distorted OPENCV camera")
    s.add_argument("--unknown", type=int, default=0,
                   help="extra body points within 20 cm, written as null (to reconstruct)")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--force", action="store_true")
    s.set_defaults(func=_cmd_simulate)

    d = sub.add_parser("demo", help="calibrate the bundled real data set")
    d.add_argument("-o", "--output", default="mirror-calib-demo", metavar="DIR")
    d.add_argument("--robust", choices=["auto", "huber", "cauchy", "none"], default="auto")
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--force", action="store_true")
    d.set_defaults(func=_cmd_demo)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    try:
        return int(args.func(args))
    except InputError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except json.JSONDecodeError as e:  # pragma: no cover - load_observations wraps these
        print(f"error: invalid JSON: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
