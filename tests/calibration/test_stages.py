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
