"""Unknown body points (Appendix 2): accuracy, honesty, and the ill-posed cases."""

import numpy as np

from mirror_factors.calibration.observations import parse_observations
from mirror_factors.calibration.pipeline import calibrate
from mirror_factors.calibration.reconstruction import triangulate
from mirror_factors.core.simulation import simulate


def test_points_within_20cm_at_1px_are_reconstructed_to_1cm():
    sc = simulate(np.random.default_rng(11), n_images=200, pixel_sigma=1.0, n_unknown=4)
    res = calibrate(sc.observation_set())
    err = [np.linalg.norm(p - sc.points_in_base[k]) for k, p in res.estimate.points.items()]
    assert len(err) == 4 and np.sqrt(np.mean(np.square(err))) < 0.01


def test_point_seen_once_or_from_one_virtual_camera_is_not_made_up():
    sc = simulate(np.random.default_rng(12), n_images=20, pixel_sigma=0.5, n_unknown=2)
    data = sc.observation_set().to_dict()
    for j, img in enumerate(data["images"]):
        if j > 0:
            img["observations"].pop("U1")  # U1 in one image only
        if j not in (3, 4):
            img["observations"].pop("U2")
    # images 3 and 4 become the same mirror view: one virtual camera centre for U2
    data["images"][4]["observations"] = dict(data["images"][3]["observations"])
    res = calibrate(parse_observations(data))
    assert "U1" not in res.estimate.points and "U2" not in res.estimate.points
    text = " ".join(res.data.warnings)
    assert "'U1' not reconstructed: seen in 1 usable image(s)" in text
    # the copied image repeats a mirror pose: counted once, so U2 has a single view
    assert "'U2' not reconstructed: seen in 1 usable image(s)" in text
    assert "1 image(s) repeat an earlier mirror pose" in text


def test_triangulate_two_rays():
    origins = np.array([[0.0, 0, 0], [1.0, 0, 0]])
    target = np.array([0.5, 0.2, 3.0])
    dirs = target - origins
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    p, reason = triangulate(origins, dirs, min_baseline=1e-6)
    assert reason == "" and np.allclose(p, target)
    p, reason = triangulate(origins[:1], dirs[:1], min_baseline=1e-6)
    assert p is None and "needs 2" in reason
