"""Each stage of the calibration on its own: what its record holds, and that it leaves the
records it is given unchanged."""

import dataclasses

import numpy as np
import pytest
from gtsam.symbol_shorthand import L, M, X

from mirror_factors.apps.datasets import takahashi2012
from mirror_factors.calibration import _robust, stages
from mirror_factors.calibration.observations import parse_observations
from mirror_factors.calibration.pipeline import calibrate, initial_solution
from mirror_factors.calibration.quality import REASON_CODES
from mirror_factors.core.simulation import simulate, triangle_and_ball


def _start(n_images=12, **kwargs):
    sc = simulate(np.random.default_rng(8), n_images=n_images, **kwargs)
    return sc, stages.start(sc.observation_set(), seed=0)


def test_start_sets_repeats_aside_with_their_reason():
    sc = simulate(np.random.default_rng(8), n_images=8)
    obs = sc.observation_set()
    obs = dataclasses.replace(obs, images=[*obs.images, dataclasses.replace(
        obs.images[2], name="copy")])
    s = stages.start(obs, seed=0)
    assert dict(s.repeats) == {8: 2} and s.problem.excluded == {8}
    assert "repeats the mirror pose of image 'sim_0002'" in s.problem.not_used[8]
    assert s.values.exists(X(0)) and s.values.exists(M(0)) and not s.values.exists(M(8))
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.problem.pixel_sigma = 2.0


def test_choose_start_keeps_many_image_starts_and_places_points():
    _, s = _start(n_images=20, n_unknown=2)
    assert stages.choose_start(s, "auto") is s  # 20 images and unknown points: one start
    placed = stages.place_points(s)
    assert not s.values.exists(L(0)) and placed.values.exists(L(0))
    assert set(placed.problem.unknown_index) == {"U1", "U2"}


def test_robust_fit_replaces_an_understated_sigma_without_touching_its_input():
    sc = simulate(np.random.default_rng(8), n_images=12,
                  points_in_base=triangle_and_ball(7, np.random.default_rng(9)))
    s = stages.start(dataclasses.replace(sc.observation_set(), pixel_sigma=0.1), seed=0)
    assert s.problem.pixel_sigma == 0.1
    before = s.values.atPose3(X(0))
    fit = stages.robust_fit(s, _robust.robust_kernel("auto"))
    assert fit.replaced and 0.7 < fit.problem.pixel_sigma < 1.4 and fit.iterations > 0
    assert s.problem.pixel_sigma == 0.1 and s.values.atPose3(X(0)).equals(before, 0.0)


def test_inliers_flags_gross_errors_in_new_masks():
    sc, s = _start(n_images=15, outlier_fraction=0.05)
    fit = stages.robust_fit(s, _robust.robust_kernel("auto"))
    masks = [a.copy() for a in fit.problem.active]
    inl = stages.inliers(fit, s.repeats, tested=True)
    truth = {(f"sim_{j:04d}", k) for j, k in sc.outliers}
    assert set(inl.outliers) == truth
    assert all(np.array_equal(a, b) for a, b in zip(masks, fit.problem.active, strict=True))
    assert sum(int((~a).sum()) for a in inl.problem.active) == len(truth)
    assert stages.inliers(fit, s.repeats, tested=False).outliers == ()


def test_final_fit_and_uncertainty_at_the_sigma_used():
    _, s = _start()
    fit = stages.robust_fit(s, None)
    inl = stages.inliers(fit, s.repeats, tested=False)
    final = stages.final_fit(inl)
    assert final.result.succeeded and final.graph is not None
    unc = stages.uncertainty(final, inl)
    assert unc.sigmas.used == 1.0 and unc.sigmas.dof == 2 * 3 * 12 - 6 - 3 * 12
    assert np.all(np.linalg.eigvalsh(unc.covariance) > 0) and unc.camera is None


def test_initial_solution_has_no_covariance_nor_verdict():
    sc = simulate(np.random.default_rng(8), n_images=12)
    res = initial_solution(sc.observation_set())
    assert res.quality is None and res.covariance is None and res.timing.iterations == 0
    assert res.estimate.initial.equals(res.cam_from_base, 0.0)


def test_reasons_carry_codes():
    """The bundled real data at the given (distortion-free) intrinsics: the focal-length
    test rejects them, and a program can tell so without matching text."""
    res = calibrate(parse_observations(takahashi2012(70)))
    assert res.quality.verdict == "suspect" and "intrinsics_misfit" in res.quality.codes
    assert set(res.quality.codes) <= set(REASON_CODES)
    assert all(r.text and str(r) == r.text for r in res.quality.reasons)


def test_focal_reason_says_the_wanted_focal_length_and_the_given_one_in_order():
    """The bundled camera.txt gives fx 2445.7 px; the data want about 2613: the reason must
    say so in that order (it had the two swapped)."""
    res = calibrate(parse_observations(takahashi2012(70)))
    text = next(r.text for r in res.quality.reasons if r.code == "intrinsics_misfit")
    wanted = text.split("the data want the focal length ", 1)[1]
    assert wanted.startswith("fx 26"), text
    assert "where the camera has 2445.7, 2442.4 px" in text, text


def test_a_suspect_start_with_many_images_tries_the_other_hypotheses(monkeypatch):
    """Robot-like geometry (the points beside and behind the camera, the mirror 1.5 m away,
    640x480, 50 images): where the initializer's chosen cluster is the wrong one (1 trial in
    40; here made so, its pose turned 90 deg, the right one left as its alternative), the
    calibration from it ends suspect 118 deg off; the alternatives are then compared at any
    image count and the one of least robust cost kept."""
    import gtsam

    from mirror_factors.core.cameras import Camera
    from mirror_factors.core.geometry import pose_error
    from mirror_factors.core.simulation import TRIANGLE, random_rotation
    from mirror_factors.core.slam import initial_mirror

    rng = np.random.default_rng(1)
    R = random_rotation(rng)
    phi, r = rng.uniform(0, 2 * np.pi), rng.uniform(0.25, 0.45)
    c = np.array([r * np.cos(phi), r * np.sin(phi), rng.uniform(-0.3, 0.0)])
    sc = simulate(rng, n_images=50, mirror_distance=1.5, rotation_deg=20.0,
                  camera=Camera("PINHOLE", 640, 480, (525.0, 525.0, 320.0, 240.0)),
                  cam_from_base=gtsam.Pose3(R, c - R.matrix() @ TRIANGLE.mean(axis=0)))
    obs = sc.observation_set()
    right = stages.analytic_solution(obs, seed=0)
    pose = right.cam_from_base
    wrong = gtsam.Pose3(gtsam.Rot3.Expmap(np.radians([0.0, 90.0, 0.0])) * pose.rotation(),
                        pose.translation())
    mirrors = [initial_mirror(wrong, img.pixels, np.array([obs.points_in_base[p] for p in
                                                          img.point_ids]), obs.camera.calibration())
               for img in obs.images]
    fake = dataclasses.replace(right, cam_from_base=wrong, mirrors=mirrors, alternatives=[pose])
    monkeypatch.setattr(stages, "analytic_solution", lambda o, seed=0: fake)
    res = calibrate(obs)
    e = pose_error(res.cam_from_base, sc.cam_from_base)
    assert res.quality.verdict == "good" and np.degrees(np.linalg.norm(e[:3])) < 5
    assert res.initializer.hypothesis_chosen == 1
    assert any("start ended suspect" in w for w in res.data.warnings)


def test_the_mirror_refit_after_eight_sigma_rounds_is_solved_at_the_newest_sigma(monkeypatch):
    # from a stated sigma far too small (1e-6 px for 1 px noise) the robust stage's 8 rounds
    # end without agreement; a mirror is then refitted, and its solve must use a graph at the
    # sigma the stage settled on, not the one of the round before (0.46 px, where 0.53 is kept)
    sc = simulate(np.random.default_rng(7), n_images=10, pixel_sigma=1.0)
    obs = dataclasses.replace(sc.observation_set(), pixel_sigma=1e-6)
    s = stages.place_points(stages.start(obs, seed=0))
    graphs, solved = {}, []
    build, solve = stages.build_batched, stages.solve

    def spy_build(problem, kernel):
        graph = build(problem, kernel)
        graphs[id(graph)] = (graph, problem.pixel_sigma)
        return graph

    def spy_solve(graph, *args, **kwargs):
        solved.append(graphs[id(graph)][1])
        return solve(graph, *args, **kwargs)

    monkeypatch.setattr(stages, "build_batched", spy_build)
    monkeypatch.setattr(stages, "solve", spy_solve)
    fit = stages.robust_fit(s, _robust.robust_kernel("auto"))
    assert len(solved) == 9  # the 8 rounds and the refit's solve
    assert len(set(solved[:8])) == 8 and solved[-1] == fit.problem.pixel_sigma
