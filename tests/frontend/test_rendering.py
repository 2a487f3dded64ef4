"""The capture renderer: its true corners are where the rendered board's corners are."""

import numpy as np

from mirror_factors.core.cameras import Camera
from mirror_factors.frontend.rendering import Board, Defects, Scene, render_capture

CAM = Camera("OPENCV", 640, 480, (560.0, 560.0, 322.0, 238.0, -0.08, 0.06, 0.0004, -0.0002))


def test_rendered_squares_lie_between_the_true_corners():
    board = Board(7, 5, 0.03)
    cap = render_capture(CAM, board, 2, seed=3, defects=Defects(full_well=0, jpeg=0),
                         scene=Scene(board_fraction=0.5))
    again = render_capture(CAM, board, 2, seed=3, defects=Defects(full_well=0, jpeg=0),
                           scene=Scene(board_fraction=0.5))
    assert all(np.array_equal(a.image, b.image) for a, b in zip(cap.views, again.views,
                                                                strict=True))
    for view in cap.views:
        g = view.corners_px.reshape(5, 7, 2)
        # square centres between four true corners: black where (i + j) is even (the first
        # interior square, between P1, P2, P8, P9, is black), white where odd
        centres = (g[:-1, :-1] + g[:-1, 1:] + g[1:, :-1] + g[1:, 1:]) / 4.0
        value = view.image[np.round(centres[..., 1]).astype(int),
                           np.round(centres[..., 0]).astype(int)].astype(float)
        j, i = np.mgrid[0:4, 0:6]
        dark, light = value[(i + j) % 2 == 0], value[(i + j) % 2 == 1]
        assert dark.max() < 80 and light.min() > 150


def test_a_cut_view_sees_only_part_of_the_board():
    cap = render_capture(CAM, Board(7, 5, 0.03), 2, seed=5, scene=Scene(cut=0.5))
    whole, cut = cap.views
    assert whole.seen.all() and np.isfinite(whole.corners_px).all()
    assert 0.2 <= cut.seen.mean() <= 0.8
    assert np.isnan(cut.corners_px[~cut.seen]).all() and np.isfinite(cut.corners_px[cut.seen]).all()
