"""Chessboard and ChArUco correspondences through a mirror on rendered images."""

import cv2
import numpy as np
import pytest
from scenes import CAM, board_scene, chessboard_texture, facing_scene, render_plane

from mirror_factors.core.cameras import Camera
from mirror_factors.frontend.rendering import Board, render_capture
from mirror_factors.frontend.targets import (
    CharucoTarget,
    board_view,
    find_charuco_mirrored,
    find_chessboard,
    saddle_grid,
    settle_orderings,
)


@pytest.mark.parametrize("cols, rows", [(7, 6), (6, 6), (7, 5)])
def test_chessboard_correspondences_through_a_mirror(cols, rows):
    square, px = 0.03, 40
    target, sc = board_scene(cols, rows, square, 4, seed=cols * 10 + rows)
    tex = chessboard_texture(cols, rows, px)
    # texture pixel of inner corner (0, 0): px (padding) + px (first square)
    origin = np.array([2 * px, 2 * px]) / (px / square)
    # the square between inner corners (0,0),(1,0),(0,1),(1,1) has index (1,1) -> black
    views = []
    for j in range(4):
        img = render_plane(tex, px / square, origin, sc, j)
        v = board_view(f"v{j}", "", img, target, CAM)
        assert v is not None
        views.append(v)
    warnings = []
    kept = settle_orderings(views, target, warnings)
    assert [v for v, _ in kept] == views
    orders = [o for _, o in kept]
    truth_px = [np.array([sc.observations[j][pid] for pid in target.ids]) for j in range(4)]
    # A wrong ordering is off by a square (tens of px); the right one has sub-pixel corners.
    diffs = [v.corners[o] - t for v, o, t in zip(views, orders, truth_px, strict=True)]
    errors = [np.abs(d).max() for d in diffs]
    rms = [np.sqrt(np.mean(d**2)) for d in diffs]
    if target.colour_breaks_symmetry:
        assert max(errors) < 1.0 and max(rms) < 0.3 and not warnings
    else:  # each image right up to one of the board's turns, which the file lists
        ids = target.ids
        turns = [dict(zip(ids, ids, strict=True)), *target.symmetries()]
        assert len(turns) == (4 if cols == rows else 2)
        for v, o, t in zip(views, orders, truth_px, strict=True):
            # the turn relabels detected corner k (written as P(k+1)) as turn[P(k+1)]
            best = min(np.abs(v.corners[o] - t[[ids.index(turn[p]) for p in ids]]).max()
                       for turn in turns)
            assert best < 1.0
        assert any("symmetric" in w for w in warnings)


def test_charuco_through_a_mirror():
    target = CharucoTarget(7, 5, 0.04, 0.03)
    board = target.board()
    px = 60
    tex = board.generateImage((7 * px, 5 * px), marginSize=0)
    pts = target.points()
    sc = facing_scene(pts, 2, seed=3, rotation_deg=15.0)
    img = render_plane(tex, px / target.square, np.zeros(2), sc, 0)
    found = find_charuco_mirrored(img, target)
    assert found is not None
    ids, uv = found
    assert len(ids) >= 0.8 * len(pts)
    truth = np.array([sc.observations[0][f"P{i + 1}"] for i in ids])
    # a wrong id is a square (~25 px here) off; the right ones are sub-pixel
    assert np.abs(uv - truth).max() < 1.5
    assert np.sqrt(np.mean((uv - truth) ** 2)) < 0.4
    # the same image unflipped does not decode: a mirror view
    detector = cv2.aruco.CharucoDetector(board)
    _, direct_ids, _, _ = detector.detectBoard(img)
    assert direct_ids is None or len(direct_ids) < 4


def test_corners_refined_unbiased_at_a_small_frame_size():
    """A 640x480 webcam's frames (14 px squares, blur, noise, JPEG) kept the detector's own
    corners unrefined: worst 0.56 px, biased 0.06 px per frame; refined: under 0.25 px and
    0.02 px."""
    cam = Camera("OPENCV", 640, 480, (560.0, 560.0, 322.0, 238.0, -0.08, 0.06, 0.0004,
                                      -0.0002))
    cap = render_capture(cam, Board(10, 7, 0.025), 3, seed=2)
    for view in cap.views:
        corners = find_chessboard(view.image, cap.board.target)
        nearest = np.linalg.norm(corners[:, None] - view.corners_px[None], axis=2).argmin(1)
        err = corners - view.corners_px[nearest]
        assert np.linalg.norm(err, axis=1).max() < 0.25
        assert np.abs(err.mean(axis=0)).max() < 0.02


WIDE = Camera("OPENCV", 1280, 720, (640.0, 640.0, 643.0, 362.0, -0.35, 0.12, 0.0006, -0.0004))


def _radial_errors(cam, corners, truth):
    """Corner errors along the radius from the principal point, and the truth's radii."""
    nearest = np.linalg.norm(corners[:, None] - truth[None], axis=2).argmin(1)
    err, r = corners - truth[nearest], truth[nearest] - np.array(cam.params[2:4])
    radius = np.linalg.norm(r, axis=1)
    return np.sum(err * r, axis=1) / radius, radius


def test_corners_through_a_strong_barrel_lens_unbiased():
    """OPENCV k1 = -0.35, f = 640 px: ``cornerSubPix`` over lens-curved edges put the corners
    beyond 200 px from the centre 0.016 px outwards on average (these 3 views; 0.014 over
    the 16 views of seeds 1 and 5 of the held-out scenario), a bias repeated in every view
    that calibrate's intrinsics check took for intrinsics that do not fit; refined in
    patches straightened through the lens: 0.003 px inwards (0.002 over those 16)."""
    cap = render_capture(WIDE, Board(10, 7, 0.025), 3, seed=3)
    radial, radius = [], []
    for view in cap.views:
        corners = find_chessboard(view.image, cap.board.target, camera=WIDE)
        rad, r = _radial_errors(WIDE, corners, view.corners_px)
        radial.append(rad)
        radius.append(r)
    radial, radius = np.concatenate(radial), np.concatenate(radius)
    assert (radius > 200).sum() > 60
    assert abs(radial[radius > 200].mean()) < 0.008
    assert np.abs(radial).max() < 0.1


def test_corners_through_a_pinhole_camera_refined_as_they_are():
    """A lens that bends no line leaves the patches as they are: the same corners as
    without a camera."""
    pin = Camera("PINHOLE", 1280, 720, (640.0, 640.0, 643.0, 362.0))
    view = render_capture(pin, Board(10, 7, 0.025), 1, seed=1).views[0]
    assert np.array_equal(find_chessboard(view.image, Board(10, 7, 0.025).target, camera=pin),
                          find_chessboard(view.image, Board(10, 7, 0.025).target))


def test_a_grid_whose_last_row_is_the_squares_outer_corners_is_no_board():
    """The X-junction test: the true grid passes; the same grid with its last row moved onto
    the outer corners of the last squares (L-junctions on the white margin) does not."""
    board = Board(7, 5, 0.03)
    view = render_capture(CAM, board, 1, seed=2).views[0]
    size = (board.cols, board.rows)
    g = view.corners_px.reshape(board.rows, board.cols, 2).copy()
    assert saddle_grid(view.image, g.reshape(-1, 2), size)
    g[-1] = g[-1] + (g[-1] - g[-2])  # one spacing further: the squares' outer corners
    assert not saddle_grid(view.image, g.reshape(-1, 2), size)


def test_a_display_board_view_read_a_row_off_is_given_up():
    """A symmetric display board (5x3 corners, a half-square margin, a black bezel) whose
    view ``findChessboardCornersSB`` reads with a row skipped (61 px off): the frame is
    given up rather than written with wrong labels."""
    hd = Camera("OPENCV", 1280, 720, (1000.0, 1000.0, 645.0, 356.0, -0.2, 0.05, 5e-4, -3e-4))
    board = Board(5, 3, 0.05, kind="display", margin=0.5)
    view = render_capture(hd, board, 6, seed=1).views[5]
    ok, raw = cv2.findChessboardCornersSB(view.image, (5, 3))
    off = np.linalg.norm(raw.reshape(-1, 2)[:, None] - view.corners_px[None], axis=2).min(1)
    assert ok and off.max() > 20  # OpenCV's grid is wrong here
    assert find_chessboard(view.image, board.target) is None
