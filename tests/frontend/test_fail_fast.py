"""A frame without a board is given up after the first search and a quick glance at a reduced
copy (``targets.glance``), without the slower fallback searches; frames with a board, seen
through a mirror or directly, pass the glance."""

import cv2
import numpy as np
import pytest

from mirror_factors.apps.cli import main
from mirror_factors.apps.datasets import takahashi2012, takahashi2012_dir
from mirror_factors.core.cameras import Camera
from mirror_factors.frontend.rendering import Board, Defects, Scene, render_capture
from mirror_factors.frontend.targets import ChessboardTarget, find_chessboard, glance

BUNDLED = ChessboardTarget(10, 7, 27.5)


def _bundled(k, blank=False):
    """Bundled frame k (1600x1200) reduced to 800x600; ``blank``: its display's screen filled
    dark (the convex hull of the corners, grown 1.6x about their centre: a desk scene with
    cables, an optical table's holes and a label, and no board)."""
    gray = cv2.imread(str(takahashi2012_dir() / f"input{k}.jpg"), cv2.IMREAD_GRAYSCALE)
    if blank:
        px = np.array(list(takahashi2012(70)["images"][k - 1]["observations"].values()))
        hull = cv2.convexHull(px.astype(np.float32)).reshape(-1, 2)
        centre = px.mean(axis=0)
        cv2.fillConvexPoly(gray, np.round(centre + 1.6 * (hull - centre)).astype(np.int32), 14)
    return cv2.resize(gray, (800, 600), interpolation=cv2.INTER_AREA)


@pytest.fixture
def fallbacks(monkeypatch):
    """Counts the slower searches: the exhaustive SB search and the classic detector."""
    calls = {"exhaustive": 0, "classic": 0}
    sb, classic = cv2.findChessboardCornersSB, cv2.findChessboardCorners

    def counted_sb(img, size, flags=0):
        calls["exhaustive"] += bool(flags & cv2.CALIB_CB_EXHAUSTIVE)
        return sb(img, size, flags=flags)

    def counted_classic(*args, **kwargs):
        calls["classic"] += 1
        return classic(*args, **kwargs)

    monkeypatch.setattr(cv2, "findChessboardCornersSB", counted_sb)
    monkeypatch.setattr(cv2, "findChessboardCorners", counted_classic)
    return calls


def test_a_frame_without_a_board_is_given_up_without_the_slow_searches(fallbacks):
    for k in (1, 4):
        empty = _bundled(k, blank=True)
        assert not glance(empty, BUNDLED)
        assert find_chessboard(empty, BUNDLED) is None
    assert fallbacks == {"exhaustive": 0, "classic": 0}
    # the same frames without the glance: every fallback runs (what the glance saves)
    assert find_chessboard(_bundled(1, blank=True), BUNDLED, fail_fast=False) is None
    assert fallbacks["exhaustive"] == 1 and fallbacks["classic"] == 1


def test_frames_with_a_board_pass_the_glance():
    """Mirror views (handedness flipped) rendered blurred, motion-blurred, near the edge, in a
    fisheye and on a display; the bundled frames, flipped (the board seen directly) and dark."""
    frames = []
    for camera, board, defects, scene in (
            (Camera("OPENCV", 640, 480, (560.0, 560.0, 322.0, 238.0, -0.08, 0.06, 0, 0)),
             Board(7, 5, 0.03), Defects(motion_px=6.0, motion_deg=30.0, defocus_px=1.0),
             Scene(placement="edge", tilt_deg=28.0)),
            (Camera("OPENCV_FISHEYE", 640, 360, (310.0, 310.0, 320.0, 180.0, 0.05, -0.01, 0, 0)),
             Board(5, 3, 0.05, kind="display", margin=0.5), Defects(), Scene(board_fraction=0.3))):
        cap = render_capture(camera, board, 2, seed=3, defects=defects, scene=scene)
        frames += [(v.image, board.target) for v in cap.views]
    frames += [(_bundled(2), BUNDLED), (cv2.flip(_bundled(3), 1), BUNDLED)]
    # dark: the first search fails and only a fallback finds it; without its contrast
    # equalised, the glance gave it up
    frames.append(((_bundled(5) * 0.3).astype(np.uint8), BUNDLED))
    for gray, target in frames:
        assert glance(gray, target)
        assert find_chessboard(gray, target) is not None


def test_detect_on_a_video_without_a_board_says_so(tmp_path, capsys, fallbacks):
    video = tmp_path / "no_board.avi"
    out = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (800, 600), False)
    for k in (1, 2, 3, 5):
        out.write(_bundled(k, blank=True))
    out.release()
    obs = tmp_path / "obs.json"
    assert main(["detect", str(video), "--chessboard", "10x7", "--square", "27.5", "-o",
                 str(obs)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == "error: no usable detection in any of the 4 frame(s)"
    assert not obs.exists()
    assert fallbacks == {"exhaustive": 0, "classic": 0}
