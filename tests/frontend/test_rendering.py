"""The capture renderer: its true corners are where the rendered board's corners are."""

import numpy as np

from mirror_factors.core.cameras import Camera
from mirror_factors.frontend.rendering import (
    Board,
    Defects,
    Scene,
    aruco_plate,
    charuco_board,
    render_capture,
)
from mirror_factors.frontend.targets import (
    CharucoTarget,
    aruco_detector,
    find_aruco_centres_mirrored,
    find_charuco_mirrored,
)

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


def test_a_rendered_charuco_board_is_found_where_its_corners_are():
    board = charuco_board(5, 4, 0.04, 0.028)  # 12 inner corners, markers DICT_5X5_100
    target = CharucoTarget(5, 4, 0.04, 0.028)
    assert np.allclose(board.points(), target.points()) and board.ids == target.ids
    cap = render_capture(CAM, board, 1, seed=4, scene=Scene(board_fraction=0.5))
    found = find_charuco_mirrored(cap.views[0].image, target)
    assert found is not None
    ids, px = found
    assert len(ids) == 12
    # every corner id decoded in the mirror view lies on its rendered truth
    assert np.linalg.norm(px - cap.views[0].corners_px[ids], axis=1).max() < 0.5


def test_charuco_corners_are_refined_clear_of_the_markers():
    """On a noiseless render (7x5 squares of ~57 px, 0.7 markers) OpenCV's ChArUco corners,
    refined by cornerSubPix in a window that takes in the markers' edges, are off by 0.07 px
    mean and 0.19 px worst; refined over the marker-free pixels, 0.024 and 0.045."""
    target = CharucoTarget(7, 5, 0.04, 0.028)
    cap = render_capture(CAM, charuco_board(7, 5, 0.04, 0.028), 1, seed=2,
                         defects=Defects(full_well=0, read_noise=0, jpeg=0),
                         scene=Scene(board_fraction=0.8), supersample=4)
    view = cap.views[0]
    errors = {}
    for refine in (False, True):
        found = find_charuco_mirrored(view.image, target, refine=refine)
        assert found is not None and len(found[0]) == 24
        errors[refine] = np.linalg.norm(found[1] - view.corners_px[found[0]], axis=1)
    assert errors[False].mean() > 0.05  # the markers' bias, as OpenCV refines
    assert errors[True].mean() < 0.03 and errors[True].max() < 0.08


def test_rendered_aruco_fiducials_are_found_at_their_centres():
    plate = aruco_plate((3, 7, 11, 19), np.array([[0.05, 0.05], [0.25, 0.05], [0.05, 0.2],
                                                  [0.25, 0.2]]), 0.06, (0.3, 0.25))
    assert plate.fiducials["aruco"]["markers"] == {"F1": 3, "F2": 7, "F3": 11, "F4": 19}
    cap = render_capture(CAM, plate, 1, seed=6, scene=Scene(board_fraction=0.5))
    view = cap.views[0]
    got = find_aruco_centres_mirrored(view.image, aruco_detector("DICT_4X4_50"),
                                      plate.fiducials["aruco"]["markers"])
    assert sorted(got) == ["F1", "F2", "F3", "F4"]
    for pid, uv in got.items():
        assert np.linalg.norm(uv - view.corners_px[plate.ids.index(pid)]) < 0.5


def test_charuco_corners_through_a_strong_barrel_lens_unbiased():
    """OPENCV k1 = -0.35, f = 640 px, 7x5 squares: refined over lens-curved edges the
    ChArUco corners beyond 200 px from the centre lay 0.028 px outwards on average (these 3
    views; 0.026 over the 16 of seeds 2 and 5 of the held-out scenario); in windows
    straightened through the lens 0.006 px inwards (0.002 over those 16)."""
    wide = Camera("OPENCV", 1280, 720, (640.0, 640.0, 643.0, 362.0, -0.35, 0.12, 0.0006,
                                        -0.0004))
    board = charuco_board(7, 5, 0.04, 0.028)
    target = CharucoTarget(7, 5, 0.04, 0.028)
    cap = render_capture(wide, board, 3, seed=1)
    radial, radius = [], []
    for view in cap.views:
        ids, px = find_charuco_mirrored(view.image, target, camera=wide)
        truth = view.corners_px[ids]
        r = truth - np.array(wide.params[2:4])
        radius.append(np.linalg.norm(r, axis=1))
        radial.append(np.sum((px - truth) * r, axis=1) / radius[-1])
    radial, radius = np.concatenate(radial), np.concatenate(radius)
    assert (radius > 200).sum() > 50
    assert abs(radial[radius > 200].mean()) < 0.012


def test_small_fiducials_centres_unbiased():
    """A 640x480 webcam's plate of markers 17-28 px across (modules of 3-4.5 px, blur,
    gamma 2.2, noise, JPEG): edge profiles integrated in the gamma-encoded grey, where the
    light the blur carries from the white bits into the thin black border is raised by the
    encoding, put a marker's centre 0.13 px off on average over the 4 views (0.053 px RMS
    per axis over all); integrated in light, 0.021 px at worst (0.021 px RMS)."""
    webcam = Camera("OPENCV", 640, 480, (560.0, 560.0, 322.0, 238.0, -0.08, 0.06, 0.0004,
                                         -0.0002))
    plate = aruco_plate((3, 7, 11, 19, 24, 30), np.array(
        [[0.05, 0.05], [0.2, 0.06], [0.35, 0.05], [0.06, 0.25], [0.2, 0.24], [0.34, 0.25]]),
        0.06, (0.4, 0.3))
    cap = render_capture(webcam, plate, 4, seed=2, scene=Scene(board_fraction=0.35))
    markers = plate.fiducials["aruco"]["markers"]
    errors: dict[str, list] = {}
    for view in cap.views:
        got = find_aruco_centres_mirrored(view.image, aruco_detector("DICT_4X4_50"), markers,
                                          webcam)
        for pid, uv in got.items():
            errors.setdefault(pid, []).append(uv - view.corners_px[plate.ids.index(pid)])
    assert len(errors) == 6 and sum(map(len, errors.values())) >= 20
    per_marker = np.array([np.mean(e, axis=0) for e in errors.values()])
    every = np.concatenate([np.array(e) for e in errors.values()])
    assert np.abs(per_marker).max() < 0.05
    assert np.sqrt(np.mean(every ** 2)) < 0.035


def test_a_marker_whose_outline_cannot_be_refined_keeps_the_detectors_centre(monkeypatch):
    """Where the edge fit fails (an edge within a few pixels of the image's border, or too
    faint), the marker keeps the contour corners' centre instead of being dropped."""
    import mirror_factors.frontend.targets as targets

    plate = aruco_plate((3, 7, 11, 19), np.array([[0.05, 0.05], [0.25, 0.05], [0.05, 0.2],
                                                  [0.25, 0.2]]), 0.06, (0.3, 0.25))
    view = render_capture(CAM, plate, 1, seed=6, scene=Scene(board_fraction=0.5)).views[0]
    monkeypatch.setattr(targets, "refine_marker_outline", lambda *a, **k: None)
    got = find_aruco_centres_mirrored(view.image, aruco_detector("DICT_4X4_50"),
                                      plate.fiducials["aruco"]["markers"])
    assert sorted(got) == ["F1", "F2", "F3", "F4"]
    for pid, uv in got.items():
        assert np.linalg.norm(uv - view.corners_px[plate.ids.index(pid)]) < 0.5


def test_fiducial_centres_through_a_distorting_lens_are_found_in_its_image_plane():
    """Through strong barrel distortion (noise-free render) every marker's centre, from
    sub-pixel fits of its outer edges in the lens's normalised plane, is within 0.08 px of
    the truth (the contour-refined corners' diagonals: 0.12-0.43 px worst); fitted in the
    raw pixels, where the edges are curved, the centres are several times further off."""
    lens = Camera("OPENCV", 640, 480, (450.0, 450.0, 320.0, 240.0, -0.35, 0.12, 0.0, 0.0))
    plate = aruco_plate((3, 7, 11, 19), np.array([[0.05, 0.05], [0.25, 0.05], [0.05, 0.2],
                                                  [0.25, 0.2]]), 0.08, (0.3, 0.25))
    cap = render_capture(lens, plate, 1, seed=6, defects=Defects(full_well=0, jpeg=0),
                         scene=Scene(board_fraction=0.7), supersample=4)
    view = cap.views[0]
    markers = plate.fiducials["aruco"]["markers"]
    errors = {}
    for camera in (None, lens):
        got = find_aruco_centres_mirrored(view.image, aruco_detector("DICT_4X4_50"), markers,
                                          camera)
        assert sorted(got) == ["F1", "F2", "F3", "F4"]
        errors[camera is None] = np.array([np.linalg.norm(uv - view.corners_px[
            plate.ids.index(p)]) for p, uv in got.items()])
    assert errors[False].max() < 0.08
    assert errors[False].mean() < 0.25 * errors[True].mean()
