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
    # three poses (the fewest that determine the calibration) say done when their verdict is
    # good: whether so few poses' covariance holds is the verdict's profile check
    wide = guidance.Targets(1.0, 1.0)
    assert guidance.suggest(sc.cam_from_base, N[:3], D[:3], _points(sc), sc.camera, 1.0,
                            wide).done
    assert not guidance.suggest(sc.cam_from_base, N[:3], D[:3], _points(sc), sc.camera, 1.0,
                                wide, verdict="suspect").done


def _robot_like(seed=2, images=40):
    """3 fiducials beside a 640x480 camera, mirrors 1.3-1.7 m away: where the bound at an
    estimate of cam_from_base is furthest from the truth's."""
    import gtsam

    from mirror_factors.core.cameras import Camera

    cam = Camera("PINHOLE", 640, 480, (525.0, 525.0, 320.0, 240.0))
    rng = np.random.default_rng(seed)
    truth = gtsam.Pose3(gtsam.Rot3.Expmap(rng.normal(size=3)), rng.normal(size=3))
    pts = np.array([truth.transformTo(p) for p in
                    ([0.3, 0.1, -0.05], [-0.2, 0.3, -0.02], [0.1, -0.35, -0.08])])
    N, D = [], []
    while len(N) < images:
        n, d = guidance.normal_from_angles(*rng.uniform(-0.35, 0.35, 2)), rng.uniform(1.3, 1.7)
        if guidance.visible(truth, n[None], np.array([d]), pts, cam)[0]:
            N.append(n)
            D.append(d)
    return cam, truth, pts, np.array(N), np.array(D)


def test_done_is_judged_on_a_bound_that_allows_for_the_estimates_error():
    import gtsam

    cam, truth, pts, N, D = _robot_like()
    targets = guidance.Targets(math.radians(1.0), 0.02)

    def bound(pose):
        info = guidance.mirror_information(pose, N, D, pts, cam, 1.0)
        return guidance.covariance_of(np.nansum(info, axis=0))

    true_ratio = guidance.worst_ratio(bound(truth), targets)
    plain, upper = [], []
    for k in range(20):  # estimates off by a draw from the bound, as a calibration's are
        e = np.random.default_rng(k).multivariate_normal(np.zeros(6), bound(truth))
        est = gtsam.Pose3(gtsam.Rot3.Expmap(e[:3]) * truth.rotation(), truth.translation() + e[3:])
        plain.append(guidance.worst_ratio(bound(est), targets))
        upper.append(guidance.done_ratio(bound(est), targets, est, N, D, pts, cam, 1.0))
    assert sum(p < true_ratio for p in plain) >= 5  # the bound at the estimate: often under
    assert all(u >= true_ratio for u in upper)  # allowing for its error: never here
    assert max(u / p for u, p in zip(upper, plain, strict=True)) < 1.3  # by a margin only
    # an estimated pixel sigma (few degrees of freedom) widens it further
    cov = bound(truth)
    given = guidance.done_ratio(cov, targets, truth, N, D, pts, cam, 1.0)
    estimated = guidance.done_ratio(cov, targets, truth, N, D, pts, cam, 1.0, sigma_dof=50)
    assert estimated > given  # its relative 1-sigma 1 / sqrt(100), in quadrature
    assert estimated >= true_ratio * (1 + guidance.DONE_CONFIDENCE / math.sqrt(100))
    # met at the estimate, but not with its error allowed for: not done, and said so
    at = guidance.Targets(targets.rotation * true_ratio * 1.01, targets.position * true_ratio
                          * 1.01)
    assert guidance.targets_met(cov, at)
    s = guidance.suggest(truth, N, D, pts, cam, 1.0, at)
    assert not s.done and any("allowing for the estimate's own error" in n for n in s.notes)
    assert s.normal is not None  # and the next pose is still suggested


def test_the_information_is_the_schur_complement_of_the_triplet_jacobians():
    from initializers.triplets import triplet_jacobians
    from mirror_factors.core.cameras import Camera

    cam = Camera("PINHOLE", 800, 600, (610.0, 590.0, 400.0, 300.0))  # fx != fy
    sc = simulate(np.random.default_rng(4), n_images=6, camera=cam)
    N, D = _mirrors(sc)
    P = _points(sc)
    C = len(N)
    R = np.repeat(sc.cam_from_base.rotation().matrix()[None], C, axis=0)
    t = np.repeat(sc.cam_from_base.translation()[None], C, axis=0)
    _, Hp, Hm, _ = triplet_jacobians(R, t, N[:, None], D.reshape(C, 1),
                                     np.broadcast_to(P, (C, 1) + P.shape).copy())
    w = np.tile([610.0, 590.0], len(P)) / 0.8
    Hp, Hm = Hp[:, 0] * w[None, :, None], Hm[:, 0] * w[None, :, None]
    A, B, M = (np.swapaxes(X, 1, 2) @ Y for X, Y in ((Hp, Hp), (Hp, Hm), (Hm, Hm)))
    expected = A - B @ np.linalg.inv(M) @ np.swapaxes(B, 1, 2)
    got = guidance.mirror_information(sc.cam_from_base, N, D, P, cam, 0.8)
    np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-9 * np.abs(expected).max())
