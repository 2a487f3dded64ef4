"""Reading observation files: every value checked, the fast path and the careful one agree."""

import json

import numpy as np
import pytest

from mirror_factors.calibration.observations import parse_observations
from mirror_factors.core.simulation import simulate
from mirror_factors.errors import InputError

DOC = simulate(np.random.default_rng(3), n_images=6, pixel_sigma=0.5).observation_set().to_dict()


def test_numpy_scalars_read_as_json_numbers():
    """Values the per-image fast path does not take (numpy floats from a caller's dict)
    are checked one by one and give the same observations."""
    doc = json.loads(json.dumps(DOC))
    for img in doc["images"]:
        img["observations"] = {k: [np.float64(x) for x in uv]
                               for k, uv in img["observations"].items()}
    a, b = parse_observations(DOC), parse_observations(doc)
    for x, y in zip(a.images, b.images, strict=True):
        assert x.point_ids == y.point_ids and np.array_equal(x.pixels, y.pixels)


@pytest.mark.parametrize("bad", [[float("nan"), 1], [1, float("inf")], [True, 1], ["1", 2],
                                 [1, 2, 3], [10**400, 1], None, [None, 1], {"u": 1}])
def test_each_bad_pixel_is_named(bad):
    doc = json.loads(json.dumps(DOC))
    pid = next(iter(doc["images"][2]["observations"]))
    doc["images"][2]["observations"][pid] = bad
    name = doc["images"][2]["name"]
    with pytest.raises(InputError, match=f"image '{name}': observations.{pid}: expected 2 "
                                         "finite numbers"):
        parse_observations(doc, "f.json")


def test_unknown_point_id_is_named():
    doc = json.loads(json.dumps(DOC))
    doc["images"][1]["observations"]["nowhere"] = [1.0, 2.0]
    with pytest.raises(InputError, match="observes unknown point id 'nowhere'"):
        parse_observations(doc, "f.json")
