"""KLT tracking of fiducials."""


import cv2
import numpy as np

from mirror_factors.core.cameras import Camera
from mirror_factors.frontend.rendering import Scene, aruco_plate, render_capture
from mirror_factors.frontend.targets import aruco_detector, find_aruco_centres_mirrored
from mirror_factors.frontend.tracking import track_aruco, track_points


def test_klt_tracking_drops_lost_points(tmp_path):
    rng = np.random.default_rng(0)
    starts = np.array([[200.0, 200], [400, 250], [300, 400], [600, 300]])
    frames = []
    for k in range(15):
        img = np.full((480, 720), 30, np.uint8)
        pos = starts + k * np.array([3.1, 1.7])
        pos[3, 0] += 9.0 * k if k > 8 else 0.0  # point 4 jumps away: lost
        for q in pos:
            cv2.circle(img, tuple(int(round(v * 16)) for v in q), 6 * 16, 230, -1,
                       cv2.LINE_AA, shift=4)
        frames.append((f"f{k}", "", cv2.GaussianBlur(img, (5, 5), 1.5)))
    tracks = track_points(frames, starts + rng.normal(scale=0.0, size=starts.shape))
    name, _, alive, px = tracks[8]
    assert alive.all() and np.abs(px - (starts + 8 * np.array([3.1, 1.7]))).max() < 0.3
    assert not tracks[-1][2][3] and tracks[-1][2][:3].all()


def test_aruco_markers_are_detected_in_every_frame_not_only_where_a_track_is_lost():
    """A frame whose markers KLT follows still gets their detected centres: the second
    frame is the first turned and scaled by 3 % (a pinhole render, so the true centres
    follow the same affine map): KLT follows the markers 0.03-0.15 px off, detected they
    are 0.05 px off at most."""
    camera = Camera("PINHOLE", 640, 480, (560.0, 560.0, 319.5, 239.5))
    plate = aruco_plate((3, 7, 11, 19), np.array([[0.05, 0.05], [0.25, 0.05], [0.05, 0.2],
                                                  [0.25, 0.2]]), 0.06, (0.3, 0.25))
    view = render_capture(camera, plate, 1, seed=7, scene=Scene(board_fraction=0.5),
                          supersample=4).views[0]
    warp = np.array([[1.03, 0.02, -8.0], [-0.02, 1.03, -5.0]])
    moved = cv2.warpAffine(view.image, warp, (640, 480), flags=cv2.INTER_LINEAR)
    markers = plate.fiducials["aruco"]["markers"]
    tracks = track_aruco([("a", "", view.image), ("b", "", moved)], "DICT_4X4_50", markers,
                         camera=camera)
    truth = view.corners_px @ warp[:, :2].T + warp[:, 2]
    seen = tracks[1][2]
    assert sorted(seen) == ["F1", "F2", "F3", "F4"]
    detected = find_aruco_centres_mirrored(moved, aruco_detector("DICT_4X4_50"), markers,
                                           camera)
    for pid, uv in seen.items():
        np.testing.assert_array_equal(uv, detected[pid])
        assert np.linalg.norm(uv - truth[plate.ids.index(pid)]) < 0.08
