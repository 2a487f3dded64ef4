"""``mirror-calib``: calibrate, simulate, demo, detect, pick, live, report, study.

A thin layer over the library: it parses the arguments, checks the outputs can be written,
calls one library function per command and prints what it returns.

Every bad input ends with one line ``error: ...`` on stderr and exit status 2, and no output
file is written (results go to a temporary name and are renamed at the end). Existing files
are never replaced without ``--force``.
"""

from __future__ import annotations

import argparse
import gc
import os
import signal
import sys
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from mirror_factors import __version__
from mirror_factors.errors import InputError, OutputExistsError, escape_control, first_line
from mirror_factors.io.output import (
    check_output,
    check_output_folder,
    write_json_atomic,
    write_text_atomic,
)

EXIT_SUSPECT = 3  # the result is written, but the self-check calls it suspect
MAX_SIMULATED_IMAGES = 200_000


def printable(text: str, lines: bool = True) -> str:
    """``text`` with control characters (terminal escapes) shown as ``\\xNN``; newlines
    too unless ``lines``."""
    return escape_control(text, lines=lines)


def _say(*parts: object, file: Any = None) -> None:
    text = " ".join(str(p) for p in parts)
    one_line = text.startswith("error: ")
    print(printable(text, lines=not one_line), file=file or sys.stdout, flush=True)


def _imports_done() -> None:
    """Leave what the imports made (modules, classes, functions: alive until exit) out of
    every later garbage collection. A collection of the oldest generation walks every
    tracked object; with gtsam, numpy, cv2 and pycolmap loaded one took 12 ms of a 0.5 s
    calibration of 200 images. :func:`main` undoes it on return."""
    gc.freeze()


def _cmd_calibrate(args: argparse.Namespace) -> int:
    from mirror_factors.calibration.observations import load_observations
    from mirror_factors.calibration.pipeline import calibrate, initial_solution
    from mirror_factors.calibration.results import result_dict, summary

    _imports_done()

    out = check_output(args.output, args.force)
    if any(Path(o).resolve() == out.resolve() for o in args.observations):
        raise InputError("the result would overwrite an observation file")
    groups = None if args.refine_intrinsics is None else [
        g.strip() for g in args.refine_intrinsics.split(",") if g.strip()]
    if len(args.observations) > 1:
        if args.init_only:
            raise InputError("--init-only takes one observation file (a rig's relative "
                             "transforms need the covariances)")
        return _calibrate_rig(args, out, groups)
    obs = load_observations(args.observations[0])
    status = _status_line()
    try:
        result = (initial_solution(obs, seed=args.seed) if args.init_only else
                  calibrate(obs, robust=args.robust, seed=args.seed, refine_intrinsics=groups,
                            progress=status, lens_model=args.lens_model))
    finally:
        if status is not None:
            status.close()
    write_json_atomic(out, result_dict(result), force=args.force)
    _say(summary(result))
    _say(f"result written to {out}")
    return EXIT_SUSPECT if result.quality is not None and result.quality.verdict != "good" \
        else 0


def _camera_names(paths: list[Path]) -> list[str]:
    """Each camera of a rig named by its observation file's stem; where stems repeat
    (``left/obs.json``, ``right/obs.json``), by folder and stem; else by position."""
    stems = [p.stem for p in paths]
    if len(set(stems)) == len(stems):
        return stems
    names = [f"{p.parent.name}_{p.stem}" for p in paths]
    return names if len(set(names)) == len(names) else [f"cam{k}_{n}" for k, n in
                                                        enumerate(stems)]


def _calibrate_rig(args: argparse.Namespace, out: Path, groups: list[str] | None) -> int:
    from mirror_factors.calibration.observations import load_observations
    from mirror_factors.calibration.rig import calibrate_rig, rig_dict, rig_summary

    resolved = [Path(o).resolve() for o in args.observations]
    twice = next((o for k, o in enumerate(args.observations) if resolved[k] in resolved[:k]),
                 None)
    if twice is not None:
        raise InputError(f"{twice} is given twice: one observation file per camera")
    names = _camera_names(resolved)
    side = {"kalibr": out.with_name(f"{out.stem}_camchain.yaml"),
            "colmap": out.with_name(f"{out.stem}_colmap_rig.json")}
    for path in side.values():
        check_output(path, args.force)
    sets = [load_observations(o) for o in args.observations]
    rig = calibrate_rig(names, sets, robust=args.robust, seed=args.seed,
                        refine_intrinsics=groups, lens_model=args.lens_model)
    data = rig_dict(rig)
    write_json_atomic(out, data, force=args.force)
    if "kalibr_camchain_yaml" in data:
        write_text_atomic(side["kalibr"], data["kalibr_camchain_yaml"], force=args.force)
        write_json_atomic(side["colmap"], data["colmap_rig_config"], force=args.force)
    _say(rig_summary(rig, data))
    _say(f"result written to {out}" + (f" (and {side['kalibr']}, {side['colmap']})"
                                       if "kalibr_camchain_yaml" in data else ""))
    return EXIT_SUSPECT if data["quality"] != "good" else 0


def _cmd_simulate(args: argparse.Namespace) -> int:
    from mirror_factors.calibration.observations import write_observations
    from mirror_factors.core.simulation import (
        DEFAULT_CAMERA,
        STRONG_DISTORTION_CAMERA,
        simulate,
        triangle_and_ball,
    )

    if not 3 <= args.images <= MAX_SIMULATED_IMAGES:
        raise InputError(f"--images must be between 3 and {MAX_SIMULATED_IMAGES}, got "
                         f"{args.images}")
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
    if not (0 <= args.extra_points <= 1000):
        raise InputError(f"--extra-points must be between 0 and 1000, got {args.extra_points}")
    if Path(args.output).resolve() == Path(args.truth).resolve():
        raise InputError("-o and --truth name the same file")
    for path in (args.output, args.truth):
        check_output(path, args.force)
    camera = STRONG_DISTORTION_CAMERA if args.distortion else DEFAULT_CAMERA
    points = (triangle_and_ball(args.extra_points, np.random.default_rng([args.seed, 1]))
              if args.extra_points else None)
    try:
        scenario = simulate(np.random.default_rng(args.seed), n_images=args.images,
                            points_in_base=points,
                            pixel_sigma=args.sigma, mirror_distance=args.mirror_distance,
                            rotation_deg=args.rotation_deg, camera=camera,
                            outlier_fraction=args.outliers, n_unknown=args.unknown)
    except RuntimeError as e:
        raise InputError(str(e)) from None
    write_json_atomic(args.truth, scenario.truth_dict(), force=args.force)
    write_observations(args.output, scenario.observation_set(), force=args.force)
    _say(f"{args.images} images of {len(scenario.points_in_base)} points written to "
          f"{args.output}; ground truth in {args.truth}")
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from mirror_factors.apps.demo import run_demo

    _imports_done()
    root = Path(args.output)
    _say(run_demo(root, robust=args.robust, seed=args.seed, force=args.force))
    _say(f"\nresults written to {root}/ (the demo exits 0 whatever the verdicts)")
    return 0


def _seed(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if not 0 <= value < 2**63:
        raise argparse.ArgumentTypeError(f"must be between 0 and 2^63 - 1, got {value}")
    return value


def _sigma(text: str) -> float | str:
    if text.strip().lower() == "auto":
        return "auto"
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected 'auto' or pixels, got {text!r}") from None
    if not 1e-6 <= value <= 1e4:
        raise argparse.ArgumentTypeError(f"must be 'auto' or in [1e-6, 1e4] px, got {text}")
    return value


class _Parser(argparse.ArgumentParser):
    """argparse that reports a usage error in the project's one-line form."""

    def error(self, message: str):  # type: ignore[override]
        self.exit(2, f"error: {self.prog}: {message} (see --help)\n")


def _parse_grid(text: str, flag: str) -> tuple[int, int]:
    try:
        cols, rows = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise InputError(f"{flag} takes COLSxROWS, e.g. 10x7; got {text!r}") from None
    return cols, rows


def _cmd_detect(args: argparse.Namespace) -> int:
    from mirror_factors.calibration.observations import write_observations
    from mirror_factors.frontend import detect, frames
    from mirror_factors.frontend.fiducials import read_fiducials
    from mirror_factors.frontend.targets import CharucoTarget, ChessboardTarget
    from mirror_factors.io.camera_files import read_camera

    out = check_output(args.output, args.force)
    targets = [args.chessboard is not None, args.charuco is not None,
               args.fiducials is not None]
    if sum(targets) != 1:
        raise InputError("give exactly one target: --chessboard, --charuco or --fiducials")
    if not (args.square > 0 and np.isfinite(args.square)):
        raise InputError(f"--square must be a positive length, got {args.square}")
    notes: list[str] = []
    source = frames.open_source(args.inputs, notes, bag=args.bag, topic=args.topic,
                                camera_info_topic=args.camera_info_topic, every=args.every,
                                max_rate=args.max_rate, want_camera=args.camera is None)

    def first_image_size() -> tuple[int, int]:  # for a bare 3x3 camera matrix file
        # a look at the first frame, its notes not kept: the detection's pass writes them
        first = next(iter(frames.open_source(args.inputs, [], bag=args.bag, topic=args.topic,
                                             every=args.every, max_rate=args.max_rate,
                                             want_camera=False)), None)
        if first is None:
            raise InputError(f"{args.camera}: a bare camera matrix needs the image size, and "
                             "no input frame is readable to take it from")
        return first[2].shape[1], first[2].shape[0]

    camera = (source.camera if args.camera is None
              else read_camera(args.camera, first_image_size))
    if camera is None and args.fiducials is not None:
        raise InputError("--fiducials needs --camera (a few points cannot calibrate the "
                         "intrinsics)")
    bar = _progress(source.expected, "frames")
    if args.chessboard is not None:
        cols, rows = _parse_grid(args.chessboard, "--chessboard")
        target = ChessboardTarget(cols, rows, args.square, args.first_square)
        found = detect.detect_chessboard(source, target, camera, bar.update)
    elif args.charuco is not None:
        cols, rows = _parse_grid(args.charuco, "--charuco")
        if args.marker is None:
            raise InputError("--charuco needs --marker (the marker side length)")
        target = CharucoTarget(cols, rows, args.square, args.marker, args.dictionary)
        found = detect.detect_charuco(source, target, bar.update,
                                      estimate_camera=camera is None, camera=camera)
    else:
        fiducials = read_fiducials(args.fiducials)
        found = detect.detect_fiducials(source, fiducials, bar.update,
                                        camera=camera)
    bar.close()
    total = source.count
    found.warnings[:0] = notes
    if not found.frames:
        more = f"; and {len(notes) - 1} more note(s)" if len(notes) > 1 else ""
        raise InputError(f"no usable detection in any of the {total} frame(s)"
                         + (f" ({notes[0]}{more})" if notes else ""))
    folder = out.parent if str(out.parent) else Path(".")
    obs, notes = detect.observation_set(found, camera, args.pixel_sigma, folder, args.units,
                                        square=None if args.fiducials else args.square)
    found.warnings += notes
    write_observations(out, obs, force=args.force)
    for w in found.warnings:
        _say(f"warning: {w}", file=sys.stderr)
    if source.camera_from:
        _say(f"intrinsics from {source.camera_from}")
    _say(f"{len(obs.images)} of {total} frame(s) detected ({found.method}); written to "
          f"{out}")
    return 0


def _cmd_live(args: argparse.Namespace) -> int:
    from mirror_factors.apps.live import command

    return command(args)


def _cmd_pick(args: argparse.Namespace) -> int:
    from mirror_factors.frontend import frames
    from mirror_factors.frontend.fiducials import read_fiducial_points
    from mirror_factors.frontend.picking import click_points, interactive_pyplot

    out = check_output(args.output, args.force)
    data = read_fiducial_points(args.fiducials)
    plt = interactive_pyplot()
    # the first frame of the input: the one detect --fiducials starts tracking from
    notes: list[str] = []
    first_frame = next(iter(frames.frames(frames.expand_inputs(args.inputs), notes)), None)
    if first_frame is None:
        raise InputError("no frame to click in" + (f" ({notes[0]})" if notes else ""))
    name, _, gray = first_frame

    def show(title: str) -> None:
        plt.imshow(gray, cmap="gray")
        plt.title(f"{name}: {title}", fontsize=9)

    first = click_points(gray, list(data["points"]), lambda n: plt.ginput(n, timeout=0), show)
    plt.close("all")
    data = {**data, "first_frame": first}
    data.pop("aruco", None)
    write_json_atomic(out, data, force=args.force)
    _say(f"{len(first)} point(s) clicked in {name}; written to {out} (track them with "
          f"detect ... --fiducials {out}, same inputs)")
    return 0


def _cmd_report(args: argparse.Namespace) -> int:
    from mirror_factors.calibration.observations import load_observations

    try:
        from mirror_factors.apps.report import make_report
    except ImportError:  # pragma: no cover - matplotlib is a dependency; a broken install
        raise InputError("report needs matplotlib: pip install matplotlib") from None
    from mirror_factors.apps.report import existing_outputs

    out = Path(args.output)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out} exists and is not a directory (-o takes a folder)")
    clash = existing_outputs(out)
    if clash and not args.force:
        raise OutputExistsError(f"{clash[0]} exists")
    sets = [load_observations(o) for o in args.observations]
    if len(sets) > 1:
        from mirror_factors.apps.report import make_rig_report

        written = make_rig_report(Path(args.result), sets, [Path(o) for o in args.observations],
                                  out, max_images=args.max_images)
    else:
        written = make_report(Path(args.result), sets[0], Path(args.observations[0]), out,
                              max_images=args.max_images)
    _say(f"report written to {out / 'report.html'} (and {len(written) - 1} more files)")
    return 0


def _cmd_study(args: argparse.Namespace) -> int:
    from mirror_factors.apps.study import SWEEPS, run_study, write_study

    _imports_done()
    sweeps = [s.strip() for s in args.sweeps.split(",") if s.strip()]
    unknown = [s for s in sweeps if s not in SWEEPS]
    if unknown or not sweeps:
        raise InputError(f"--sweeps takes a comma list of {', '.join(SWEEPS)}; got "
                         f"{args.sweeps!r}")
    if args.trials < 1 or args.workers < 0:
        raise InputError("--trials must be >= 1 and --workers >= 0")
    out = check_output_folder(args.output, ["study.json", "study.md"], args.force)
    total = args.trials * sum(len(SWEEPS[s].values) for s in sweeps)
    bar = _progress(total, "trials")
    study = run_study(args.trials, sweeps, workers=args.workers or None, progress=bar.update)
    bar.close()
    written = write_study(study, out)
    _say((out / "study.md").read_text())
    _say("written: " + ", ".join(str(p) for p in written))
    if not any(p.suffix == ".png" for p in written):
        _say("no plots: matplotlib could not be imported")
    return 0


class _StatusLine:
    """One self-overwriting line on a terminal's stderr (stages, LM iterations)."""

    def __init__(self) -> None:
        self.width = 0

    def __call__(self, text: str) -> None:
        line = printable(text, lines=False)[:110]
        sys.stderr.write("\r" + line.ljust(self.width))
        sys.stderr.flush()
        self.width = len(line)

    def close(self) -> None:
        if self.width:
            sys.stderr.write("\r" + " " * self.width + "\r")
            sys.stderr.flush()


def _status_line() -> _StatusLine | None:
    """A status line on a terminal; nothing off one (pipes, files, CI)."""
    return _StatusLine() if sys.stderr.isatty() else None


def _progress(total: int, unit: str):
    """A tqdm bar on a terminal, silent otherwise."""
    from tqdm import tqdm

    return tqdm(total=total, unit=unit, disable=not sys.stderr.isatty(), leave=False)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="mirror-calib",
        description="Mirror-based extrinsic camera calibration (Hesch, Mourikis, Roumeliotis)"
                    " with GTSAM.")
    p.add_argument("--version", action="version", version=f"mirror-calib {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    c = sub.add_parser("calibrate", help="calibrate cam_from_base from an observation file "
                                         "(several files: a rig of cameras)")
    c.add_argument("observations", metavar="OBS.json", nargs="+",
                   help="one file per camera; the base points are shared by id")
    c.add_argument("-o", "--output", required=True, metavar="RESULT.json")
    c.add_argument("--init-only", action="store_true",
                   help="write the analytical solution only, no refinement")
    c.add_argument("--robust", choices=["auto", "huber", "cauchy", "none"], default="auto")
    c.add_argument("--seed", type=_seed, default=0)
    c.add_argument("--refine-intrinsics", metavar="GROUPS", nargs="?",
                   const="focal,principal,distortion", default=None,
                   help="estimate these camera parameters jointly: a comma list of focal, "
                        "principal, distortion (all three without a value; a file name "
                        "after the flag is an observation file, not its value)")
    c.add_argument("--lens-model", metavar="MODEL",
                   help="calibrate in this COLMAP camera model, the file's camera extended "
                        "with zero terms (OPENCV: a pinhole camera with distortion to refine)")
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
    s.add_argument("--extra-points", type=int, default=0,
                   help="known body points added within 20 cm of the triangle")
    s.add_argument("--unknown", type=int, default=0,
                   help="extra body points within 20 cm, written as null (to reconstruct)")
    s.add_argument("--seed", type=_seed, default=0)
    s.add_argument("--force", action="store_true")
    s.set_defaults(func=_cmd_simulate)

    de = sub.add_parser("detect", help="images, videos or a ROS bag -> observation file")
    de.add_argument("inputs", nargs="*", metavar="IMAGE", help="images, folders, globs, videos")
    de.add_argument("--bag", metavar="BAG", help="read --topic of this ROS 1 .bag or ROS 2 bag "
                    "folder (.db3, .mcap) instead; frames named by their stamps (ns)")
    de.add_argument("--topic", metavar="TOPIC",
                    help="the bag's image topic (sensor_msgs/Image or CompressedImage)")
    de.add_argument("--camera-info-topic", metavar="TOPIC",
                    help="the bag's camera_info giving the intrinsics when --camera is not "
                         "given (default: the camera_info beside --topic)")
    de.add_argument("--every", type=int, default=1, metavar="N",
                    help="use every N-th frame only")
    de.add_argument("--max-rate", type=float, metavar="HZ",
                    help="bags: drop frames less than 1/HZ s after the last one used")
    de.add_argument("--camera", metavar="CAMERA",
                    help="intrinsics: camera JSON block, COLMAP cameras.txt or folder, OpenCV "
                         "YAML/XML/JSON, ROS camera_info, Kalibr camchain (PATH#ID picks one), "
                         "or a bare 3x3 matrix K as text (the image size from the images); "
                         "without it a bag's camera_info, or a chessboard or ChArUco board "
                         "calibrates them")
    de.add_argument("--chessboard", metavar="COLSxROWS", help="inner corners, e.g. 10x7")
    de.add_argument("--charuco", metavar="COLSxROWS", help="squares, e.g. 7x5")
    de.add_argument("--fiducials", metavar="FIDUCIALS.json",
                    help="points with their first-frame pixels ('first_frame') or their "
                         "ArUco marker ids ('aruco'), tracked with KLT")
    de.add_argument("--square", type=float, default=1.0, help="square size (point units)")
    de.add_argument("--marker", type=float, help="ChArUco marker size (point units)")
    de.add_argument("--dictionary", default="DICT_5X5_100", help="ArUco dictionary")
    de.add_argument("--first-square", choices=["black", "white"], default="black",
                    help="colour of the chessboard square between P1, P2, P(cols+1)")
    de.add_argument("--units", choices=["m", "cm", "mm", "in"],
                    help="unit of --square / the fiducials' points (recorded in the file)")
    de.add_argument("--pixel-sigma", type=_sigma, default="auto",
                    help="pixel noise written to the file: 'auto' (estimated by calibrate "
                         "from the residuals) or pixels")
    de.add_argument("-o", "--output", required=True, metavar="OBS.json")
    de.add_argument("--force", action="store_true")
    de.set_defaults(func=_cmd_detect)

    pk = sub.add_parser("pick", help="click the fiducials in a frame (needs a display)")
    pk.add_argument("inputs", nargs="+", metavar="IMAGE",
                    help="the inputs detect will get; their first frame is shown")
    pk.add_argument("--fiducials", required=True, metavar="FIDUCIALS.json",
                    help="a file with the fiducials' 'points'")
    pk.add_argument("-o", "--output", required=True, metavar="FIDUCIALS.json")
    pk.add_argument("--force", action="store_true")
    pk.set_defaults(func=_cmd_pick)

    rp = sub.add_parser("report", help="report.html (interactive, opens offline), PNG "
                        "figures and a Markdown summary of a result")
    rp.add_argument("result", metavar="RESULT.json")
    rp.add_argument("observations", metavar="OBS.json", nargs="+",
                    help="the observation file (a rig: one per camera, in the result's order)")
    rp.add_argument("-o", "--output", required=True, metavar="DIR")
    rp.add_argument("--max-images", type=int, default=12,
                    help="PNG image overlays at most (report.html shows every image)")
    rp.add_argument("--force", action="store_true")
    rp.set_defaults(func=_cmd_report)

    st = sub.add_parser("study", help="the paper's simulation study: sweeps, CRB, plots")
    st.add_argument("-o", "--output", default="study", metavar="DIR")
    st.add_argument("--trials", type=int, default=10, help="trials per sweep point")
    st.add_argument("--sweeps", default="noise,images,distance,rotation")
    st.add_argument("--workers", type=int, default=0, help="processes (0: one per core)")
    st.add_argument("--force", action="store_true")
    st.set_defaults(func=_cmd_study)

    lv = sub.add_parser("live", help="guided capture: says which mirror pose to take next and "
                                     "when to stop, then writes the calibration")
    lv.add_argument("source", metavar="SOURCE",
                    help="camera device (0, /dev/video0), video file, or a folder being filled")
    lv.add_argument("--camera", required=True, metavar="CAMERA", help="intrinsics (as detect)")
    lv.add_argument("--chessboard", metavar="COLSxROWS", help="inner corners, e.g. 10x7")
    lv.add_argument("--charuco", metavar="COLSxROWS", help="squares, e.g. 7x5")
    lv.add_argument("--fiducials", metavar="FIDUCIALS.json", help="not supported by live")
    lv.add_argument("--square", type=float,
                    help="square side, required (a length: in --units, else mm when 5 or "
                         "more, m when under 0.5)")
    lv.add_argument("--marker", type=float, help="ChArUco marker size (point units)")
    lv.add_argument("--dictionary", default="DICT_5X5_100", help="ArUco dictionary")
    lv.add_argument("--first-square", choices=["black", "white"], default="black")
    lv.add_argument("--units", choices=["m", "cm", "mm", "in"], help="unit of --square")
    lv.add_argument("--target-deg", type=float, default=0.3,
                    help="1-sigma attitude target per camera axis (deg; default 0.3)")
    lv.add_argument("--target-mm", type=float, default=5.0,
                    help="1-sigma position target per camera axis (mm; default 5)")
    lv.add_argument("--pixel-sigma", type=_sigma, default="auto")
    lv.add_argument("--steady-px", type=float, default=1.5,
                    help="a frame is steady when the board moved less than this since the "
                         "previous one (px)")
    lv.add_argument("--new-px", type=float, default=None,
                    help="a pose is new when its corners lie farther than this from every "
                         "accepted pose's (px; default 2 %% of the image diagonal)")
    lv.add_argument("--realtime", action="store_true",
                    help="play a video at its frame rate (default: as fast as possible)")
    lv.add_argument("--no-report", action="store_true", help="write no report")
    lv.add_argument("--serve", type=int, metavar="PORT",
                    help="also show the capture as a web page on http://127.0.0.1:PORT/ "
                         "(0: any free port, printed)")
    lv.add_argument("--seed", type=_seed, default=0)
    lv.add_argument("-o", "--output", required=True, metavar="DIR")
    lv.add_argument("--force", action="store_true")
    lv.set_defaults(func=_cmd_live)

    d = sub.add_parser("demo", help="calibrate the bundled real data set")
    d.add_argument("-o", "--output", default="mirror-calib-demo", metavar="DIR")
    d.add_argument("--robust", choices=["auto", "huber", "cauchy", "none"], default="auto")
    d.add_argument("--seed", type=_seed, default=0)
    d.add_argument("--force", action="store_true")
    d.set_defaults(func=_cmd_demo)
    return p


class _Terminated(BaseException):
    """SIGTERM, turned into an exception so that temporary files are removed on the way."""


def _on_sigterm(signum: int, frame: object) -> None:
    raise _Terminated


def _quiet_libraries() -> None:
    """Keep OpenCV, FFmpeg, glog (pycolmap) and numpy from writing to the terminal."""
    os.environ.setdefault("OPENCV_LOG_LEVEL", "ERROR")
    os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")
    os.environ.setdefault("GLOG_minloglevel", "2")
    warnings.simplefilter("ignore")
    np.seterr(all="ignore")


def _refine_flag_keeps_paths(argv: list[str]) -> list[str]:
    """``--refine-intrinsics OBS.json``: a path after the flag (an existing file, or a name
    with '.' or '/', which group names never have) is an observation file, not the flag's
    value; the flag then means all groups."""
    out = list(argv)
    for i, token in enumerate(out[:-1]):
        after = out[i + 1]
        if token == "--refine-intrinsics" and ("." in after or "/" in after
                                               or os.sep in after or os.path.exists(after)):
            out[i] = "--refine-intrinsics=focal,principal,distortion"
    return out


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(_refine_flag_keeps_paths(sys.argv[1:] if argv is None else argv))
    if args.command is None:
        parser.print_help()
        return 2
    _quiet_libraries()
    import pycolmap  # noqa: F401  (glog installs a SIGTERM stack dumper on import: override it)

    previous = signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        return int(args.func(args))
    except OutputExistsError as e:
        _say(f"error: {e}; pass --force to overwrite it", file=sys.stderr)
        return 2
    except InputError as e:
        _say(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        _say("error: interrupted", file=sys.stderr)
        return 130
    except _Terminated:
        _say("error: terminated", file=sys.stderr)
        return 143
    except BrokenPipeError:  # the reader went away (| head): nothing more to say
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 141
    except MemoryError:
        _say("error: out of memory", file=sys.stderr)
        return 1
    except Exception as e:  # a bug: one line, the traceback on request
        if os.environ.get("MIRROR_CALIB_DEBUG"):
            raise
        _say(f"error: internal error ({type(e).__name__}: {first_line(e)[:200]}); rerun with "
             "MIRROR_CALIB_DEBUG=1 for the traceback and please report it", file=sys.stderr)
        return 1
    finally:
        signal.signal(signal.SIGTERM, previous)
        gc.unfreeze()


if __name__ == "__main__":
    sys.exit(main())
