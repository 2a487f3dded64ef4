"""KLT tracking of fiducials."""


import cv2
import numpy as np

from mirror_factors.frontend.tracking import track_points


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
