"""Rendered mirror captures of known truth through ``detect`` and ``calibrate``, as a user runs
them, scored against the truth.

    python benchmarks/bench_captures.py                # every scenario, 1 trial (~3 min)
    python benchmarks/bench_captures.py --trials 5 --only fisheye,video

Each scenario renders a capture set (``mirror_factors.frontend.rendering``: a chessboard, a
ChArUco board or a plate of ArUco fiducials in the base frame seen through a planar mirror,
exact inverse mapping through the lens, blur, shot and read noise, vignetting, JPEG), writes
its frames (PNG of the decoded JPEG, or an MJPG video) and the camera file, and runs
``mirror-calib detect ... --camera CAM`` (``--chessboard``, ``--charuco`` or ``--fiducials``
with the plate's file; or without a camera file) then ``mirror-calib calibrate`` on what detect
wrote, in-process through the CLI's ``main``. Per scenario it prints: refusals (with the
message), frames detected, corner errors against the rendered truth (mean, 99th percentile and
worst, px; their RMS per axis, the sigma an honest estimate would find, beside the one
calibrate used), corners flagged as outliers (%), the pose error (deg, mm) against its stated
3-sigma (the largest of the six ratios), NEES (6 degrees of freedom: 6 expected, 22.5 the 99.9
% quantile), and the verdicts with their reasons. Views labelled onto the wrong corners (any
corner over 5 px from its truth) are counted apart, not as corner errors; a ChArUco board's or
a plate's corner errors are over the points found. A symmetric (display) board's base frame is
defined up to its 180 deg turn and each image's labels up to that turn, settled by calibrate
(the result's ``initializer.labels``): the truth is turned to the labelling most of the images
calibrate kept have after its relabelling, and the images kept whose settled labels disagree
with it are the mislabelled ones.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import tempfile
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import gtsam
import numpy as np

from mirror_factors.apps.cli import main as cli
from mirror_factors.core.cameras import Camera
from mirror_factors.core.geometry import pose_error
from mirror_factors.frontend.rendering import (
    AnyBoard,
    Board,
    Defects,
    RenderedCapture,
    Scene,
    aruco_plate,
    charuco_board,
    render_capture,
)

PRINTED = Board(10, 7, 0.025)  # 11 x 8 squares: the colours break the 180 deg symmetry
DISPLAY = Board(5, 3, 0.05, kind="display", margin=0.5)  # 6 x 4 squares: symmetric
CHARUCO = charuco_board(7, 5, 0.04, 0.028)  # 7 x 5 squares, 5x5-bit markers: 24 corners
PLATE = aruco_plate((3, 7, 11, 19, 24, 30), np.array([[0.05, 0.05], [0.2, 0.06], [0.35, 0.05],
                                                     [0.06, 0.25], [0.2, 0.24], [0.34, 0.25]]),
                    0.06, (0.4, 0.3))  # 6 ArUco fiducials (4x4 bits) on a plate
WEBCAM = Camera("OPENCV", 640, 480, (560.0, 560.0, 322.0, 238.0, -0.08, 0.06, 0.0004,
                                     -0.0002))
PIN_VGA = Camera("PINHOLE", 640, 480, (540.0, 540.0, 319.5, 239.5))
HD = Camera("OPENCV", 1280, 720, (1000.0, 1000.0, 645.0, 356.0, -0.2, 0.05, 0.0005,
                                  -0.0003))
FULL = Camera("FULL_OPENCV", 1920, 1080, (1500.0, 1500.0, 962.0, 538.0, -0.3, 0.1, 0.0008,
                                          -0.0006, 0.3, 0.05, 0.01, 0.2))
FISHEYE = Camera("OPENCV_FISHEYE", 1280, 720, (620.0, 620.0, 641.0, 359.0, 0.05, -0.01,
                                               0.002, 0.0))
CHI2_6_999 = 22.458  # the 99.9 % quantile of chi-square with 6 degrees of freedom


@dataclass(frozen=True)
class Case:
    camera: Camera
    board: AnyBoard = PRINTED
    views: int = 8
    defects: Defects = Defects()
    scene: Scene = Scene()
    give_camera: bool = True


SCENARIOS: dict[str, Case] = {
    "640x480 pinhole printed": Case(PIN_VGA),
    "640x480 OPENCV webcam blur+noise+JPEG70": Case(
        WEBCAM, defects=Defects(blur_px=0.9, defocus_px=1.0, full_well=1500, read_noise=6,
                                jpeg=70)),
    "1280x720 OPENCV printed": Case(HD),
    "1280x720 OPENCV display (symmetric)": Case(HD, board=DISPLAY),
    "1280x720 OPENCV defocus 2.5 px": Case(HD, defects=Defects(defocus_px=2.5)),
    "1280x720 OPENCV board near the edge": Case(HD, scene=Scene(placement="edge",
                                                               tilt_deg=28.0)),
    "1280x720 OPENCV mirror edge cuts 3 of 10": Case(HD, views=10, scene=Scene(cut=0.3)),
    "1280x720 OPENCV_FISHEYE": Case(FISHEYE, scene=Scene(board_fraction=0.3)),
    "1920x1080 FULL_OPENCV": Case(FULL, views=6),
    "640x480 OPENCV 3 poses": Case(WEBCAM, views=3),
    "640x480 OPENCV 30 poses": Case(WEBCAM, views=30),
    "640x480 OPENCV video 40 frames": Case(
        WEBCAM, views=40, defects=Defects(jpeg=0), scene=Scene(video=True, tilt_deg=15.0)),
    "1280x720 OPENCV no camera file": Case(HD, views=10, give_camera=False),
    "1280x720 OPENCV ChArUco 7x5": Case(HD, board=CHARUCO),
    "1280x720 OPENCV ArUco fiducials (6 markers)": Case(HD, board=PLATE, views=10,
                                                        scene=Scene(board_fraction=0.5)),
}


@dataclass
class Trial:
    refused: str | None = None
    frames: int = 0
    detected: int = 0
    partial: int = 0  # views whose mirror edge cut the board (not all corners seen)
    partial_detected: int = 0
    corner_errors: list[float] = field(default_factory=list)
    corner_xy: list[list[float]] = field(default_factory=list)  # signed (du, dv), px
    sigma_used: float = float("nan")
    mislabelled: int = 0  # a symmetric board's: images kept with labels calibrate turned wrong
    relabelled: int = 0  # a symmetric board's images whose labels calibrate turned
    observations: int = 0
    flagged: int = 0
    rot_deg: float = float("nan")
    trans_mm: float = float("nan")
    ratio3: float = float("nan")
    nees: float = float("nan")
    verdict: str = ""
    reasons: list[str] = field(default_factory=list)
    seconds: float = 0.0


def write_capture(cap: RenderedCapture, folder: Path, video: bool) -> list[str]:
    """The frames as files (or one MJPG video); the name detect gives each view."""
    if video:
        path = folder / "run.avi"
        writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 15,
                                 (cap.camera.width, cap.camera.height), False)
        for v in cap.views:
            writer.write(v.image)
        writer.release()
        return [f"run_{k:06d}" for k in range(len(cap.views))]
    names = []
    for k, v in enumerate(cap.views):
        cv2.imwrite(str(folder / f"view{k:02d}.png"), v.image)
        names.append(f"view{k:02d}")
    return names


def symmetric(board: AnyBoard) -> bool:
    """Whether the board's labels are known only up to a 180 deg turn (a chessboard whose
    colours do not break it; markers do)."""
    return isinstance(board, Board) and not board.target.colour_breaks_symmetry


def detect_argv(board: AnyBoard, folder: Path) -> list[str]:
    """What ``detect`` is told of the target (a fiducials file written into ``folder``)."""
    if isinstance(board, Board):
        return ["--chessboard", f"{board.cols}x{board.rows}", "--square", str(board.square)]
    if board.fiducials is not None:
        (folder / "fiducials.json").write_text(json.dumps(board.fiducials))
        return ["--fiducials", str(folder / "fiducials.json")]
    return list(board.detect_args)


def turned(board: Board) -> tuple[np.ndarray, gtsam.Pose3]:
    """The labelling of a board turned 180 deg (P_k -> P_(N+1-k)) and the base change
    ``old_from_new`` it implies."""
    t = board.target
    order = np.arange(t.cols * t.rows)[::-1]
    W = np.array([(t.cols - 1) * t.square, (t.rows - 1) * t.square, 0.0])
    return order, gtsam.Pose3(gtsam.Rot3.Rz(np.pi), W)


def run_cli(argv: list[str]) -> tuple[int, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = cli(argv)
    lines = [ln for ln in err.getvalue().splitlines() if ln.startswith("error:")]
    return rc, lines[-1] if lines else err.getvalue().strip()[-300:]


def trial(case: Case, seed: int, keep: Path | None) -> Trial:
    t0 = time.perf_counter()
    cap = render_capture(case.camera, case.board, case.views, seed, case.defects, case.scene)
    res = Trial(frames=len(cap.views))
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) if keep is None else keep / f"seed{seed}"
        folder.mkdir(parents=True, exist_ok=True)
        names = write_capture(cap, folder, case.scene.video)
        argv = ["detect", str(folder / ("run.avi" if case.scene.video else "")),
                *detect_argv(case.board, folder), "--units", "m", "-o",
                str(folder / "obs.json"), "--force"]
        if case.give_camera:
            (folder / "camera.json").write_text(json.dumps({"camera": cap.camera.to_dict()}))
            argv += ["--camera", str(folder / "camera.json")]
        rc, msg = run_cli(argv)
        if rc != 0:
            res.refused = f"detect: {msg}"
            res.seconds = time.perf_counter() - t0
            return res
        obs = json.loads((folder / "obs.json").read_text())
        by_name = {n: v for n, v in zip(names, cap.views, strict=True)}
        res.partial = sum(not v.seen.all() for v in cap.views)
        cam_from_base = gtsam.Pose3(cap.cam_from_base)
        ids = case.board.ids
        flip = np.arange(len(ids))
        if symmetric(case.board):
            flip, old_from_new = turned(case.board)
        turned_as_written = {}  # image name -> whether detect wrote its labels turned
        for img in obs["images"]:
            view = by_name[img["name"]]
            # a ChArUco board's or a plate's images hold the points found (NaN: not found)
            got = np.array([img["observations"].get(p, [np.nan, np.nan]) for p in ids])
            truth = view.corners_px
            err = np.linalg.norm(got - truth, axis=1)
            err_turned = np.linalg.norm(got - truth[flip], axis=1)
            turn = symmetric(case.board) and np.nanmean(err_turned) < np.nanmean(err)
            turned_as_written[img["name"]] = bool(turn)
            e = err_turned if turn else err
            if not view.seen.all():
                res.partial_detected += 1
            if np.nanmax(e) > 5.0:  # labelled onto the wrong corners: not a corner error
                res.mislabelled += 1
                continue
            res.corner_errors += e[np.isfinite(e)].tolist()
            d = got - (truth[flip] if turn else truth)
            res.corner_xy += d[np.isfinite(d).all(axis=1)].tolist()
        res.detected = len(obs["images"])
        rc, msg = run_cli(["calibrate", str(folder / "obs.json"), "-o",
                           str(folder / "result.json"), "--force"])
        if rc not in (0, 3):  # 3: written, called suspect
            res.refused = f"calibrate: {msg}"
            res.seconds = time.perf_counter() - t0
            return res
        out = json.loads((folder / "result.json").read_text())
    if symmetric(case.board):
        # a symmetric board's labels as calibrate settled them (turned where it relabelled
        # an image); the base frame is the turn most of the images it kept agree on
        relabelled = out["initializer"]["labels"]
        kept = [n for n in turned_as_written if n not in out["initializer"]["rejected"]]
        settled = {n: turned_as_written[n] != (relabelled.get(n, 0) != 0) for n in kept}
        res.relabelled = len(relabelled)
        base_turned = 2 * sum(settled.values()) > len(settled)
        res.mislabelled += sum(t != base_turned for t in settled.values())
        if base_turned:
            cam_from_base = cam_from_base.compose(old_from_new)
    res.observations = sum(len(img["observations"]) for img in obs["images"])
    res.flagged = len(out["outliers"])
    R = np.array(out["cam_from_base"]["rotation"])
    est = gtsam.Pose3(gtsam.Rot3(R), np.array(out["cam_from_base"]["translation"]))
    e = pose_error(est, cam_from_base)
    res.rot_deg = float(np.degrees(np.linalg.norm(e[:3])))
    res.trans_mm = float(1000 * np.linalg.norm(e[3:]))
    if out["covariance"] is not None:
        cov = np.array(out["covariance"])
        res.nees = float(e @ np.linalg.solve(cov, e))
        res.ratio3 = float(np.max(np.abs(e) / (3 * np.sqrt(np.diag(cov)))))
    res.sigma_used = float(out["pixel_sigma_used"])
    res.verdict = out["quality"]
    res.reasons = list(out["quality_reasons"])
    res.seconds = time.perf_counter() - t0
    return res


def summarise(name: str, trials: list[Trial]) -> dict[str, Any]:
    errs = np.concatenate([t.corner_errors for t in trials]) if trials else np.zeros(0)
    xy = np.array([d for t in trials for d in t.corner_xy]).ravel()
    done = [t for t in trials if t.refused is None]
    obs = sum(t.observations for t in done)
    nees = [t.nees for t in done if np.isfinite(t.nees)]
    row = {
        "scenario": name,
        "trials": len(trials),
        "refused": sum(t.refused is not None for t in trials),
        "frames detected": f"{sum(t.detected for t in trials)}/{sum(t.frames for t in trials)}",
        "partial views detected": f"{sum(t.partial_detected for t in trials)}/"
                                  f"{sum(t.partial for t in trials)}",
        "mislabelled views": sum(t.mislabelled for t in trials),
        "relabelled views": sum(t.relabelled for t in trials),
        "corner mean px": float(errs.mean()) if errs.size else float("nan"),
        "corner p99 px": float(np.percentile(errs, 99)) if errs.size else float("nan"),
        "corner max px": float(errs.max()) if errs.size else float("nan"),
        "corner sigma px": float(np.sqrt(np.mean(np.square(xy)))) if xy.size else float("nan"),
        "sigma used px": float(np.nanmean([t.sigma_used for t in done])) if done
        else float("nan"),
        "flagged %": 100.0 * sum(t.flagged for t in done) / obs if obs else float("nan"),
        "rot deg": float(np.nanmean([t.rot_deg for t in done])) if done else float("nan"),
        "trans mm": float(np.nanmean([t.trans_mm for t in done])) if done else float("nan"),
        "max err/3sigma": float(np.nanmax([t.ratio3 for t in done])) if done else float("nan"),
        "NEES mean": float(np.mean(nees)) if nees else float("nan"),
        "good with mislabelled views": sum(t.verdict == "good" and t.mislabelled > 0
                                           for t in done),
        "good beyond 99.9 %": sum(t.verdict == "good" and t.nees > CHI2_6_999 for t in done),
        "verdicts": dict(Counter(t.verdict for t in done)),
        "reasons": sorted({r for t in done for r in t.reasons}),
        "refusals": sorted({t.refused for t in trials if t.refused}),
        "seconds": sum(t.seconds for t in trials),
    }
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog="scenarios:\n  " + "\n  ".join(SCENARIOS))
    ap.add_argument("--trials", type=int, default=1, help="capture sets per scenario (1)")
    ap.add_argument("--seed", type=int, default=0, help="first seed (0); trial k uses seed+k")
    ap.add_argument("--only", default="", help="comma-separated substrings of scenario names")
    ap.add_argument("--keep", type=Path, default=None,
                    help="keep the rendered frames and the files written in this folder")
    ap.add_argument("--json", type=Path, default=None, help="also write the rows as JSON here")
    args = ap.parse_args()
    picked = {k: v for k, v in SCENARIOS.items()
              if not args.only or any(s.strip() in k for s in args.only.split(","))}
    rows = []
    for name, case in picked.items():
        trials = []
        for k in range(args.trials):
            keep = None if args.keep is None else args.keep / name.replace(" ", "_")
            trials.append(trial(case, args.seed + k, keep))
        row = summarise(name, trials)
        rows.append(row)
        print(f"{name}: refused {row['refused']}/{row['trials']}, frames {row['frames detected']}"
              f" (partial views detected {row['partial views detected']}, mislabelled "
              f"{row['mislabelled views']}, good with them "
              f"{row['good with mislabelled views']}, relabelled by calibrate "
              f"{row['relabelled views']}), "
              f"corners mean {row['corner mean px']:.3f} p99 "
              f"{row['corner p99 px']:.3f} max {row['corner max px']:.3f} px (sigma per axis "
              f"{row['corner sigma px']:.3f}, calibrate's {row['sigma used px']:.3f}), flagged "
              f"{row['flagged %']:.1f} %, error {row['rot deg']:.3f} deg {row['trans mm']:.2f} "
              f"mm, max err/3sigma {row['max err/3sigma']:.2f}, NEES {row['NEES mean']:.1f}, "
              f"verdicts {row['verdicts']}, {row['seconds']:.0f} s", flush=True)
        for r in row["reasons"]:
            print(f"    reason: {r}")
        for r in row["refusals"]:
            print(f"    refused: {r}")
    print()
    print("| scenario | refused | frames | corner mean / p99 / max px | corner σ / calibrate's σ "
          "px | flagged % | error deg / mm | max err/3σ | NEES | verdicts |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        v = ", ".join(f"{k} {n}" for k, n in r["verdicts"].items())
        print(f"| {r['scenario']} | {r['refused']}/{r['trials']} | {r['frames detected']} | "
              f"{r['corner mean px']:.3f} / {r['corner p99 px']:.3f} / {r['corner max px']:.3f} "
              f"| {r['corner sigma px']:.3f} / {r['sigma used px']:.3f} | {r['flagged %']:.1f} "
              f"| {r['rot deg']:.3f} / {r['trans mm']:.2f} | "
              f"{r['max err/3sigma']:.2f} | {r['NEES mean']:.1f} | {v} |")
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
