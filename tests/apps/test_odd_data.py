"""Whole observation files that are valid JSON but wrong in a way users get them wrong:
pixels in another unit or order, points scaled, sigma far off, copies, too few images.

Each ends in a result (exit 0 or 3) or a one-line refusal (exit 2), never an internal error;
where the data cannot support a result the refusal or the suspect verdict is asserted.
"""

import copy
import json

import numpy as np
import pytest

from mirror_factors.apps.cli import main
from mirror_factors.core.simulation import simulate

BASE = simulate(np.random.default_rng(21), n_images=12, pixel_sigma=0.5).observation_set().to_dict()


def _pixels(f):
    def change(doc):
        for img in doc["images"]:
            img["observations"] = {k: f(uv) for k, uv in img["observations"].items()}
    return change


def _points(f):
    def change(doc):
        doc["points"] = {k: f(p) for k, p in doc["points"].items()}
    return change


def _set(key, value):
    def change(doc):
        doc[key] = value
    return change


def _copies(doc):
    doc["images"] = [dict(copy.deepcopy(doc["images"][0]), name=f"copy{j}")
                     for j in range(12)]


def _first(n):
    def change(doc):
        doc["images"] = doc["images"][:n]
    return change


def _camera_size(width, height):
    def change(doc):
        doc["camera"] = dict(doc["camera"], width=width, height=height)
    return change


CASES = {  # name: (change, the exit codes allowed)
    "pixels x1e6": (_pixels(lambda uv: [1e6 * uv[0], 1e6 * uv[1]]), {2}),
    "pixels x1e-6": (_pixels(lambda uv: [1e-6 * uv[0], 1e-6 * uv[1]]), {2}),
    "pixels +1e7": (_pixels(lambda uv: [uv[0] + 1e7, uv[1] + 1e7]), {2, 3}),
    "pixels all equal": (_pixels(lambda uv: [500.0, 400.0]), {2}),
    "pixels negated": (_pixels(lambda uv: [-uv[0], -uv[1]]), {2, 3}),
    "pixels (v, u)": (_pixels(lambda uv: [uv[1], uv[0]]), {0, 2, 3}),
    "points x1e6": (_points(lambda p: [1e6 * x for x in p]), {0, 3}),
    "points x1e-6": (_points(lambda p: [1e-6 * x for x in p]), {0, 3}),
    "points collinear": (_points(lambda p: [p[0], 0.0, 0.0]), {2}),
    "sigma 1e-6": (_set("pixel_sigma", 1e-6), {3}),
    "sigma 1e4": (_set("pixel_sigma", 1e4), {2}),
    "one image 12 times": (_copies, {2}),
    "2 images": (_first(2), {2}),
    # the fewest that determine it; this fit is near enough linear for its covariance to hold
    # (the verdict's profile check; its error is at NEES 7.7): good
    "3 images": (_first(3), {0}),
    "camera file for a smaller image": (_camera_size(320, 240), {3}),
}


@pytest.mark.parametrize("refine", [False, True])
@pytest.mark.parametrize("name", list(CASES))
def test_odd_observation_files(tmp_path, capsys, name, refine):
    change, allowed = CASES[name]
    doc = copy.deepcopy(BASE)
    change(doc)
    obs, res = tmp_path / "obs.json", tmp_path / "res.json"
    obs.write_text(json.dumps(doc))
    code = main(["calibrate", str(obs), "-o", str(res)]
                + (["--refine-intrinsics"] if refine else []))
    err = capsys.readouterr().err
    assert code in (0, 2, 3) and "internal error" not in err, err
    if code == 2:
        assert err.startswith("error: ") and err.count("\n") == 1 and not res.exists()
    if not refine:  # refining the intrinsics changes what the data can support
        assert code in allowed, (code, err)
