"""In-memory observations: from_arrays validates, to_dict and the writer round-trip."""

import numpy as np
import pytest

from mirror_factors.calibration.observations import (
    load_observations,
    parse_observations,
    write_observations,
)
from mirror_factors.core.observations import ObservationSet
from mirror_factors.core.simulation import DEFAULT_CAMERA, simulate
from mirror_factors.errors import InputError

POINTS = {"P1": [0.0, 0, 0], "P2": [0.2, 0, 0], "U1": None}


def _same(a: ObservationSet, b: ObservationSet) -> None:
    assert a.camera.to_dict() == b.camera.to_dict()
    assert a.pixel_sigma == b.pixel_sigma and a.units == b.units
    assert a.refine_intrinsics == b.refine_intrinsics
    assert list(a.points_in_base) == list(b.points_in_base)
    for k, p in a.points_in_base.items():
        q = b.points_in_base[k]
        assert (p is None and q is None) or np.array_equal(p, q)
    for x, y in zip(a.images, b.images, strict=True):
        assert (x.name, x.point_ids, x.path) == (y.name, y.point_ids, y.path)
        assert np.array_equal(x.pixels, y.pixels)


def test_simulated_set_round_trips_through_the_file(tmp_path):
    obs = simulate(np.random.default_rng(1), n_images=5, n_unknown=1).observation_set()
    _same(obs, parse_observations(obs.to_dict()))
    write_observations(tmp_path / "o.json", obs)
    _same(obs, load_observations(tmp_path / "o.json"))
    with pytest.raises(Exception, match="exists"):
        write_observations(tmp_path / "o.json", obs)


@pytest.mark.parametrize("images, message", [
    ([("a", ["P1", "P2"], np.zeros((2, 2)).T[:1])], r"shape \(2, 2\)"),
    ([("a", ["P1", "P2"], np.zeros((2, 3)))], r"shape \(2, 2\)"),
    ([("a", ["P1", "P9"], np.zeros((2, 2)))], "unknown point id 'P9'"),
    ([("a", ["P1", "P1"], np.zeros((2, 2)))], "appears twice"),
    ([("a", ["P1"], [[np.nan, 1.0]])], "finite"),
    ([("a", ["P1"], [[1.0, 1.0]]), ("a", ["P2"], [[1.0, 1.0]])], "duplicate image name"),
    ([], "empty"),
])
def test_from_arrays_names_what_is_wrong(images, message):
    with pytest.raises(InputError, match=message):
        ObservationSet.from_arrays(DEFAULT_CAMERA, POINTS, images)


def test_from_arrays_checks_points_sigma_groups_units():
    img = [("a", ["P1"], [[1.0, 2.0]])]
    for kwargs, message in [(dict(points_in_base={"P1": [0, 0]}), "3 finite"),
                            (dict(pixel_sigma=0.0), "pixel_sigma"),
                            (dict(refine_intrinsics=("focus",)), "unknown group 'focus'"),
                            (dict(units="km"), "units")]:
        args = dict(camera=DEFAULT_CAMERA, points_in_base=POINTS, images=img) | kwargs
        with pytest.raises(InputError, match=message):
            ObservationSet.from_arrays(**args)
    obs = ObservationSet.from_arrays(DEFAULT_CAMERA, POINTS, img, pixel_sigma=None,
                                     units="mm")
    assert obs.pixel_sigma is None and obs.unknown_ids == ["U1"]
    assert obs.to_dict()["pixel_sigma"] == "auto"
