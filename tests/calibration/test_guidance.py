"""The guidance engine: its bound is GTSAM's, its instructions point the right way."""

import math

import numpy as np

from mirror_factors.apps.study import cramer_rao
from mirror_factors.calibration import guidance
from mirror_factors.core.geometry import normal_distance_from_plane
from mirror_factors.core.simulation import simulate


def _mirrors(sc):
    nd = [normal_distance_from_plane(m) for m in sc.mirrors]
    return np.array([n for n, _ in nd]), np.array([d for _, d in nd])


def _points(sc):
    return np.array(list(sc.points_in_base.values()))


def test_information_is_the_cramer_rao_bound_of_gtsam_marginals():
    sc = simulate(np.random.default_rng(3), n_images=8, pixel_sigma=0.7)
    N, D = _mirrors(sc)
    info = guidance.mirror_information(sc.cam_from_base, N, D, _points(sc), sc.camera, 0.7)
    cov = guidance.covariance_of(info.sum(axis=0))
    np.testing.assert_allclose(cov, cramer_rao(sc), rtol=1e-6, atol=1e-12)
    # two mirrors do not fix cam_from_base: infinite, not a confident number
    assert np.isinf(guidance.covariance_of(info[:2].sum(axis=0))).all()


def test_angles_mean_what_the_instruction_says():
    top = guidance.normal_from_angles(math.radians(20), 0.0)
    # on the mirror plane n . p = d, the top edge (y = -0.1) is nearer the camera (smaller z)
    z_top = (1.0 - top[1] * -0.1) / top[2]
    z_bottom = (1.0 - top[1] * 0.1) / top[2]
    assert z_top < z_bottom
    side = guidance.normal_from_angles(0.0, math.radians(20))
    assert (1.0 - side[0] * 0.1) / side[2] < (1.0 - side[0] * -0.1) / side[2]  # right nearer
    a, b = guidance.mirror_angles(guidance.normal_from_angles(0.3, -0.2))
    assert np.allclose([a, b], [0.3, -0.2])
    assert guidance.instruction(math.radians(31), 0.0, 1.0).startswith(
        "Tilt the mirror's top towards the camera by about 30 deg")
    text = guidance.instruction(0.0, math.radians(-14), 0.7, 0.35, "m")
    assert "right side (right in the image) away from the camera by about 15 deg" in text
    assert "move the mirror closer (to about 0.35 m)" in text


def test_mirrors_tilted_about_one_axis_get_told_to_tilt_about_the_other():
    # every mirror turned about the camera x axis only: the normals lie in one plane
    sc = simulate(np.random.default_rng(5), n_images=12, tilt_axes="x")
    N, D = _mirrors(sc)
    targets = guidance.Targets(math.radians(0.3), 0.005)
    s = guidance.suggest(sc.cam_from_base, N, D, _points(sc), sc.camera, 1.0, targets,
                         units="m")
    assert not s.done
    assert abs(s.side_deg) >= 15 and "turn its right side" in s.instruction
    worst_now = np.max(s.sigma / targets.vector())
    assert np.max(s.predicted / targets.vector()) < 0.8 * worst_now
    # the suggested mirror keeps every point in view
    assert guidance.visible(sc.cam_from_base, s.normal[None], np.array([s.distance]),
                            _points(sc), sc.camera)[0]


def test_done_only_when_targets_met_and_verdict_good():
    sc = simulate(np.random.default_rng(7), n_images=60)
    N, D = _mirrors(sc)
    loose = guidance.Targets(math.radians(5.0), 0.05)
    s = guidance.suggest(sc.cam_from_base, N, D, _points(sc), sc.camera, 1.0, loose)
    assert s.done and s.instruction.startswith("done")
    assert not guidance.suggest(sc.cam_from_base, N, D, _points(sc), sc.camera, 1.0, loose,
                                verdict="suspect").done
    tight = guidance.Targets(math.radians(0.01), 0.0001)
    assert not guidance.suggest(sc.cam_from_base, N, D, _points(sc), sc.camera, 1.0,
                                tight).done
    # three poses never say done, whatever the targets (a good verdict needs four)
    assert not guidance.suggest(sc.cam_from_base, N[:3], D[:3], _points(sc), sc.camera, 1.0,
                                guidance.Targets(1.0, 1.0)).done
