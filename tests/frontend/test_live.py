"""``live`` on a replayed rendered video: it accepts steady new poses, stops when done, and
its result is what ``detect`` + ``calibrate`` give on the frames it accepted."""

import json

import cv2
import numpy as np
import pytest
from test_detection import CAM, board_scene, chessboard_texture, render_plane

from mirror_factors.apps.cli import main

COLS, ROWS, SQUARE, PX = 7, 6, 0.04, 40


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
    grey = np.full((CAM.height, CAM.width), 128, np.uint8)
    frames = []
    for j in range(n_poses):
        img = render_plane(tex, PX / SQUARE, np.array([SQUARE, SQUARE]), sc, j)
        frames += [grey] + [img] * hold
    return frames + [grey] * 3


@pytest.fixture(scope="module")
def replay(tmp_path_factory):
    root = tmp_path_factory.mktemp("live")
    write_video(root / "capture.avi", capture_frames(10))
    (root / "cam.json").write_text(json.dumps(CAM.to_dict()))
    return root


def live_args(root, out, *extra):
    return ["live", str(root / "capture.avi"), "--camera", str(root / "cam.json"),
            "--chessboard", f"{COLS}x{ROWS}", "--square", str(SQUARE), "--units", "m",
            "--pixel-sigma", "0.5", "--no-report", "-o", str(out), *extra]


def test_live_result_equals_detect_and_calibrate_of_its_frames(replay, capsys):
    out = replay / "done"
    assert main(live_args(replay, out, "--target-deg", "2", "--target-mm", "20")) == 0
    text = capsys.readouterr().out
    assert "done:" in text and "next:" in text
    obs = json.loads((out / "observations.json").read_text())
    frames = sorted((out / "frames").glob("*.png"))
    # one frame per held pose, the first steady one of each, no repeat
    assert 4 <= len(obs["images"]) == len(frames) <= 10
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
    assert np.degrees(sd[:3]).max() <= 2.0 and sd[3:].max() <= 0.020
    # no clobber: a second run refuses before capturing
    assert main(live_args(replay, out, "--target-deg", "2")) == 2
    assert "exists" in capsys.readouterr().err


def test_a_video_ending_before_the_targets_is_an_error_and_writes_nothing(replay, capsys):
    out = replay / "short"
    assert main(live_args(replay, out, "--target-deg", "0.001")) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "ended after 43 frame" in err[0]
    assert not out.exists() or not any(out.iterdir())


def test_bad_sources_are_one_line_errors(replay, tmp_path, capsys):
    small = tmp_path / "small.avi"
    write_video(small, [np.full((240, 320), 128, np.uint8)] * 3)
    for source, what in ((str(small), "320x240 px but the camera is 1024x768"),
                         (str(tmp_path / "nothing.avi"), "no such camera device"),
                         ("/dev/video99", "camera /dev/video99: cannot be opened")):
        args = live_args(replay, tmp_path / "out", "--no-report")
        args[1] = source
        assert main(args) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error: ") and what in err[0], err
        assert not (tmp_path / "out").exists()
