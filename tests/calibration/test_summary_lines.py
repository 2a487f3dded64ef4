"""The printed summary: units on every length, no 'nan', repeats told from failures."""

import numpy as np

from mirror_factors.calibration.observations import parse_observations
from mirror_factors.calibration.pipeline import calibrate, initial_solution
from mirror_factors.calibration.results import summary
from mirror_factors.core.simulation import simulate


def test_a_still_video_says_its_frames_are_repeats_not_failures():
    rng = np.random.default_rng(0)
    sc = simulate(rng, n_images=5)
    data = sc.observation_set().to_dict()
    data["units"] = "m"
    data["images"] = [  # each pose held still for 6 frames, corners jittering 0.05 px
        {"name": f"{img['name']}_{k}", "observations": {
            pid: (np.asarray(uv) + rng.normal(scale=0.05, size=2)).tolist()
            for pid, uv in img["observations"].items()}}
        for img in data["images"] for k in range(6)]
    obs = parse_observations(data)
    text = summary(calibrate(obs))
    assert "images used 5/30 (25 repeat an earlier mirror pose)," in text
    line = next(ln for ln in text.splitlines() if "3-sigma transl." in ln)
    assert line.endswith("] m")


def test_the_analytical_solution_alone_prints_no_nan_sigma():
    sc = simulate(np.random.default_rng(1), n_images=12)
    obs = parse_observations(sc.observation_set().to_dict())
    text = summary(initial_solution(obs))
    assert "nan" not in text and "images used 12/12," in text
