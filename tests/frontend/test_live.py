"""``live`` on a replayed rendered video: it accepts steady new poses, stops when done, and
its result is what ``detect`` + ``calibrate`` give on the frames it accepted."""

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from scenes import CAM, board_scene, chessboard_texture, render_plane

from mirror_factors.apps.cli import main
from mirror_factors.core.cameras import Camera

COLS, ROWS, SQUARE, PX = 7, 6, 0.04, 24
# the detection tests' camera at 640x480, the same field of view: a quicker full detection
SMALL = Camera("PINHOLE", 640, 480, tuple(0.625 * v for v in CAM.params))


def write_video(path, frames, fps=30.0):
    h, w = frames[0].shape
    out = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), fps, (w, h), False)
    assert out.isOpened()
    for f in frames:
        out.write(f)
    out.release()


def capture_frames(n_poses, hold=3, seed=4):
    """Each mirror pose held for ``hold`` frames, a grey frame (no board: motion) between."""
    _, sc = board_scene(COLS, ROWS, SQUARE, n_poses, seed)
    tex = chessboard_texture(COLS, ROWS, PX)
    grey = np.full((SMALL.height, SMALL.width), 128, np.uint8)
    frames = []
    for j in range(n_poses):
        img = render_plane(tex, PX / SQUARE, np.array([SQUARE, SQUARE]), sc, j, SMALL)
        frames += [grey] + [img] * hold
    return frames + [grey] * 3


@pytest.fixture(scope="module")
def replay(tmp_path_factory):
    root = tmp_path_factory.mktemp("live")
    write_video(root / "capture.avi", capture_frames(6))
    write_video(root / "short.avi", capture_frames(3))
    (root / "cam.json").write_text(json.dumps(SMALL.to_dict()))
    fx, fy, cx, cy = SMALL.params  # the same camera as a bare matrix K: no image size
    (root / "K.txt").write_text(f"{fx} 0 {cx}\n0 {fy} {cy}\n0 0 1\n")
    return root


def live_args(root, out, *extra):
    return ["live", str(root / "capture.avi"), "--camera", str(root / "cam.json"),
            "--chessboard", f"{COLS}x{ROWS}", "--square", str(SQUARE), "--units", "m",
            "--pixel-sigma", "0.5", "--no-report", "-o", str(out), *extra]


def test_live_result_equals_detect_and_calibrate_of_its_frames(replay, capsys, monkeypatch):
    import mirror_factors

    out = replay / "done"
    args = live_args(replay, out, "--target-deg", "3", "--target-mm", "50")
    args.remove("--no-report")
    again = []  # calibrate in this process: the worker's "done" result is written instead
    monkeypatch.setattr(mirror_factors, "calibrate", lambda *a, **k: again.append(a))
    assert main(args) == 0
    assert again == []
    monkeypatch.undo()
    text = capsys.readouterr().out
    assert "done:" in text and "next:" in text
    assert "frames/, observations.json, result.json, report/ written" in text
    assert (out / "report" / "report.md").exists()
    obs = json.loads((out / "observations.json").read_text())
    frames = sorted((out / "frames").glob("*.png"))
    # one frame per held pose, the first steady one of each, no repeat
    assert 4 <= len(obs["images"]) == len(frames) <= 6
    assert [f.stem for f in frames] == sorted(i["name"] for i in obs["images"])
    assert all(int(f.stem.split("_")[-1]) % 4 == 3 for f in frames)
    assert main(["detect", *map(str, frames), "--camera", str(replay / "cam.json"),
                 "--chessboard", f"{COLS}x{ROWS}", "--square", str(SQUARE), "--units", "m",
                 "--pixel-sigma", "0.5", "-o", str(replay / "obs.json")]) == 0
    again = json.loads((replay / "obs.json").read_text())
    assert {i["name"]: i["observations"] for i in again["images"]} == \
        {i["name"]: i["observations"] for i in obs["images"]}
    assert main(["calibrate", str(replay / "obs.json"), "-o", str(replay / "res.json")]) == 0
    mine = json.loads((out / "result.json").read_text())
    theirs = json.loads((replay / "res.json").read_text())
    assert mine["cam_from_base"] == theirs["cam_from_base"]
    assert mine["quality"] == theirs["quality"] == "good"
    # the targets are met by the result written
    sd = np.sqrt(np.diag(np.array(mine["covariance"])))
    assert np.degrees(sd[:3]).max() <= 3.0 and sd[3:].max() <= 0.050
    # no clobber: a second run refuses before capturing
    assert main(live_args(replay, out, "--target-deg", "2")) == 2
    assert "exists" in capsys.readouterr().err


def test_a_video_ending_before_the_targets_is_an_error_and_writes_nothing(replay, capsys):
    out = replay / "short"
    args = live_args(replay, out)
    args[1] = str(replay / "short.avi")
    args[3] = str(replay / "K.txt")  # a bare camera matrix: the size from the first frame
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "ended after 15 frame" in err[0]
    assert "3 pose(s) accepted, before the targets were met" in err[0]
    assert not out.exists() or not any(out.iterdir())


def test_bad_sources_are_one_line_errors(replay, tmp_path, capsys):
    small = tmp_path / "small.avi"
    write_video(small, [np.full((240, 320), 128, np.uint8)] * 3)
    for source, what in ((str(small), "320x240 px but the camera is 640x480"),
                         (str(tmp_path / "nothing.avi"), "no such camera device"),
                         ("/dev/video99", "camera /dev/video99: cannot be opened")):
        args = live_args(replay, tmp_path / "out", "--no-report")
        args[1] = source
        assert main(args) == 2
        cap = capsys.readouterr()
        err = cap.err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error: ") and what in err[0], err
        assert not (tmp_path / "out").exists()
        if source.startswith("/dev/"):  # refused at once: no status, no page, no worker
            assert cap.out == ""
    # a board without its square: live's targets and result are lengths
    args = live_args(replay, tmp_path / "out")
    del args[args.index("--square"):args.index("--square") + 2]
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: --chessboard needs --square"), err
    assert not (tmp_path / "out").exists()


def test_a_folder_names_frames_of_one_stem_apart_and_skips_unreadable_files(tmp_path):
    from mirror_factors.apps.live import open_source

    grey = np.full((48, 64), 128, np.uint8)
    cv2.imwrite(str(tmp_path / "a.png"), grey)
    cv2.imwrite(str(tmp_path / "a.jpg"), 255 - grey)
    (tmp_path / "b.png").write_bytes(b"not an image at all")
    source = open_source(str(tmp_path))
    seen, ticks = [], 0
    for name, gray in source:
        if gray is None:
            ticks += 1
            if ticks == 3:  # every file looked at, and looked at again: no retries
                break
        else:
            seen.append((name, int(gray[0, 0])))
    source.close()
    assert seen == [("a", 127), ("a.png", 128)]  # frames/a.png and frames/a.png.png
    assert source.warnings == [f"{tmp_path / 'b.png'}: not a readable image, skipped"]


def _sigint_default() -> None:
    import signal

    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _start_on_folder(replay, folder, out, *extra):
    import subprocess
    import sys
    import threading

    args = live_args(replay, out, "--target-deg", "0.001", *extra)
    args[1] = str(folder)
    # Ctrl-C (SIGINT) as a terminal sends it: a suite run as a background job (`cmd &` in a
    # script, nohup) has SIGINT ignored, inherited, and Python then never raises
    # KeyboardInterrupt: the command ran on until the watchdog
    proc = subprocess.Popen([sys.executable, "-m", "mirror_factors.apps.cli", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=_sigint_default)
    watchdog = threading.Timer(240, proc.kill)  # a hang fails the test, not the suite
    watchdog.daemon = True
    watchdog.start()
    return proc


def _feed(folder, frames):
    for k, f in enumerate(frames):  # each file appears whole, as a camera tool writes them
        cv2.imwrite(str(folder / f"part_{k:04d}.tmp.png"), f)
        (folder / f"part_{k:04d}.tmp.png").rename(folder / f"frame_{k:04d}.png")


def _wait_for_poses(proc, n):
    """Read the status lines until one shows guidance from at least ``n`` poses."""
    import re

    while True:
        line = proc.stdout.readline()
        assert line, proc.stderr.read()
        m = re.search(r"poses accepted (\d+) \| 1-sigma", line)
        if m and int(m.group(1)) >= n:
            return int(m.group(1))


def test_a_folder_being_filled_then_ctrl_c_writes_what_it_has(replay, tmp_path):
    import signal

    folder, out = tmp_path / "incoming", tmp_path / "out"
    folder.mkdir()
    proc = _start_on_folder(replay, folder, out)
    _feed(folder, capture_frames(5))
    seen = _wait_for_poses(proc, 4)
    proc.send_signal(signal.SIGINT)
    rest, err = proc.communicate(timeout=120)
    assert proc.returncode in (0, 3), err
    assert "interrupted: what it has so far" in rest
    obs = json.loads((out / "observations.json").read_text())
    assert seen <= len(obs["images"]) == len(list((out / "frames").glob("*.png"))) <= 5
    assert json.loads((out / "result.json").read_text())["cam_from_base"]


def test_a_folder_removed_is_an_error_and_writes_nothing(replay, tmp_path):
    import shutil

    folder, out = tmp_path / "incoming", tmp_path / "out"
    folder.mkdir()
    proc = _start_on_folder(replay, folder, out)
    _feed(folder, capture_frames(4))
    _wait_for_poses(proc, 3)
    shutil.rmtree(folder)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 2
    assert err.strip().splitlines() == [f"error: {folder}: the folder was removed"]
    assert not out.exists()


def test_the_status_block_is_redrawn_in_place_on_a_terminal(tmp_path):
    import io

    from mirror_factors.apps.live import Capture, LiveOptions, _show
    from mirror_factors.frontend.targets import ChessboardTarget

    cap = Capture(LiveOptions(SMALL, ChessboardTarget(COLS, ROWS, SQUARE), tmp_path, units="m"))
    term, pipe = io.StringIO(), io.StringIO()
    for stream, tty in ((term, True), (pipe, False)):
        _show(cap, stream, tty)
        cap.latest = {"sigma": [0.01, 0.02, 0.003, 0.004, 0.005, 0.006], "verdict": "good",
                      "verdict_poses": 5, "used": 5, "poses": 5, "reasons": [],
                      "done": False, "instruction": "Move the mirror closer: it fixes x",
                      "notes": []}
        _show(cap, stream, tty)
        cap.latest = None
    first = term.getvalue().split("\x1b[")[0]
    assert first.count("\n") == 2  # the opening block: status and instruction
    assert "\x1b[2F\x1b[J" in term.getvalue()  # back over it, cleared, redrawn
    assert "0.573/1.15/0.172 deg (target 0.3)" in term.getvalue()
    lines = pipe.getvalue().splitlines()  # off a terminal: one line each, no escapes
    assert len(lines) == 2 and "\x1b" not in pipe.getvalue()
    assert "next: Move the mirror closer" in lines[1]


def test_warnings_show_in_the_block_on_a_terminal_and_once_on_stderr_off_one(tmp_path,
                                                                            capsys):
    import io

    from mirror_factors.apps.live import Capture, LiveOptions, _show
    from mirror_factors.frontend.targets import ChessboardTarget

    for tty in (True, False):
        cap = Capture(LiveOptions(SMALL, ChessboardTarget(COLS, ROWS, SQUARE), tmp_path),
                      warnings=["in/b.png: not a readable image, skipped"])
        stream = io.StringIO()
        _show(cap, stream, tty)
        _show(cap, stream, tty)
        err = capsys.readouterr().err
        if tty:
            assert stream.getvalue().count("warning: in/b.png: not a readable") == 2 and not err
        else:
            assert err == "warning: in/b.png: not a readable image, skipped\n"
            assert "warning" not in stream.getvalue()


def test_the_warm_start_agrees_with_calibrate_and_odd_poses_are_named():
    import math

    from mirror_factors import calibrate, parse_observations
    from mirror_factors.apps import live
    from mirror_factors.core.simulation import simulate

    sc = simulate(np.random.default_rng(11), n_images=9, pixel_sigma=0.5)
    data = sc.observation_set().to_dict()
    targets = (math.radians(0.01), 1e-5)
    live._STATE.clear()
    assert live.solve(dict(data, images=data["images"][:8]), targets, 0)["full"]
    warm = live.solve(data, targets, 0)  # one more pose: warm-started from the last estimate
    assert not warm["full"] and warm["poses"] == 9 and warm["instruction"]
    result = calibrate(parse_observations(data))
    np.testing.assert_allclose(warm["sigma"], np.sqrt(np.diag(result.covariance)), rtol=1e-3)
    # a pose with a gross error: the full calibration names it
    data["images"][2]["observations"]["P1"][0] += 60.0
    live._STATE.clear()
    odd = live.solve(data, targets, 0)
    assert odd["full"] and odd["odd"] == ["sim_0002"]
    assert "poses set aside or with outliers (kept): sim_0002" in "\n".join(
        live._status(live.Capture(live.LiveOptions(SMALL, None, Path("."), units="m"),
                                  latest=odd)))
    live._STATE.clear()
