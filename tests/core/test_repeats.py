"""The repeat test: the still frames of a video count once, distinct mirror poses never."""

import numpy as np

from mirror_factors.calibration.observations import parse_observations
from mirror_factors.core.repeats import repeated_images
from mirror_factors.core.simulation import simulate


def still_video(jitter_px, poses=5, frames=10, seed=0):
    """``poses`` mirror poses of a 70-point board, each held still for ``frames`` frames
    whose corners jitter by ``jitter_px`` (sensor noise on a still image)."""
    rng = np.random.default_rng(seed)
    grid = np.array([[x, y, 0.0] for y in range(7) for x in range(10)]) * 0.02
    sc = simulate(rng, n_images=poses, pixel_sigma=0.3, points_in_base=grid - grid.mean(0))
    data = sc.observation_set().to_dict()
    data["images"] = [
        {"name": f"{img['name']}_{k}", "observations": {
            pid: (np.asarray(uv) + rng.normal(scale=jitter_px, size=2)).tolist()
            for pid, uv in img["observations"].items()}}
        for img in data["images"] for k in range(frames)]
    return parse_observations(data)


def test_still_frames_with_jitter_are_all_repeats():
    obs = still_video(0.05)  # every pixel within 0.25 px of the first frame missed ~5 %
    repeats = repeated_images(obs, 0.5)
    assert len(repeats) == 45
    assert all(repeats[j] == 10 * (j // 10) for j in repeats)  # each of its own pose


def test_distinct_poses_are_never_repeats():
    obs = still_video(0.0, poses=200, frames=1, seed=1)
    assert repeated_images(obs, 0.5) == {}
    assert repeated_images(obs, 2.0) == {}
