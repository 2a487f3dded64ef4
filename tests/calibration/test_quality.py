"""The verdict on every fit: good on clean data, suspect where the data do not support it."""

import json

import gtsam
import numpy as np
import pytest

from mirror_factors import calibrate, parse_observations, pose_error
from mirror_factors.apps.cli import main
from mirror_factors.apps.datasets import takahashi2012
from mirror_factors.calibration.quality import axis_name
from mirror_factors.calibration.statistics import chi2_upper, median
from mirror_factors.core.simulation import simulate


def test_chi2_upper_matches_known_quantiles():
    # chi-square 1e-4 upper quantiles (scipy.stats.chi2.isf)
    for dof, q in ((2, 18.4207), (4, 23.5127), (6, 27.8563), (10, 35.5640), (101, 162.5803),
                   (100, 161.3187), (1000, 1174.9335)):
        assert abs(chi2_upper(dof) - q) < 1e-3 * q, dof


def test_median_is_numpys_over_the_finite_values():
    rng = np.random.default_rng(4)
    for n in (1, 2, 3, 10, 11, 1000):
        x = rng.normal(size=n)
        assert median(x) == np.median(x)
        assert median(np.append(x, [np.nan, np.inf])) == np.median(x)
    assert np.isnan(median(np.array([np.nan])))


def test_clean_data_is_good():
    sc = simulate(np.random.default_rng(3), n_images=30)
    res = calibrate(sc.observation_set())
    assert res.quality.verdict == "good", res.quality.reasons


def test_rotated_labels_are_suspect():
    sc = simulate(np.random.default_rng(1), n_images=20)
    data = sc.observation_set().to_dict()
    for img in data["images"]:
        o = img["observations"]
        img["observations"] = {"P1": o["P2"], "P2": o["P3"], "P3": o["P1"]}
    res = calibrate(parse_observations(data))
    assert res.quality.verdict == "suspect"


@pytest.mark.parametrize("stated", [0.1, 0.01])
def test_understated_sigma_is_replaced_and_the_covariance_stays_honest(stated):
    sc = simulate(np.random.default_rng(2), n_images=20)
    data = sc.observation_set().to_dict()
    data["pixel_sigma"] = stated
    res = calibrate(parse_observations(data))
    assert res.quality.verdict == "suspect"
    assert 0.7 < res.sigmas.used < 1.4  # the residuals' estimate of the true 1 px
    assert len(res.data.outliers) <= 2 and all(res.data.used)
    err = pose_error(res.cam_from_base, sc.cam_from_base)
    assert err @ np.linalg.solve(res.covariance, err) < 22.5  # chi-square 6 dof, 99.9 %


def test_auto_sigma_estimates_the_noise():
    sc = simulate(np.random.default_rng(5), n_images=60, pixel_sigma=2.0)
    data = sc.observation_set().to_dict()
    data["pixel_sigma"] = "auto"
    res = calibrate(parse_observations(data))
    assert res.quality.verdict == "good"
    assert 1.6 < res.sigmas.a_posteriori < 2.4 and 1.6 < res.sigmas.used < 2.4


def test_repeated_mirror_poses_count_once():
    sc = simulate(np.random.default_rng(6), n_images=6)
    data = sc.observation_set().to_dict()
    once = calibrate(parse_observations(data))
    data["images"] = [dict(img, name=f"{img['name']}_{k}") for img in data["images"]
                      for k in range(10)]
    many = calibrate(parse_observations(data))
    np.testing.assert_allclose(many.covariance, once.covariance, rtol=1e-6)
    assert sum(many.data.used) == 6 and any("repeat an earlier mirror pose" in w
                                       for w in many.data.warnings)


def test_coplanar_normals_name_the_weak_axis():
    """Every mirror rotated about the camera x axis only: the attitude about x is weak."""
    sc = simulate(np.random.default_rng(7), n_images=50, tilt_axes="x")
    res = calibrate(sc.observation_set())
    text = " ".join(res.quality.weak)
    assert "attitude about the camera x (right) axis" in text, res.quality.weak
    assert "tilted" in text


def test_axis_names():
    assert axis_name(np.array([0.99, 0.1, 0.0])) == "the camera x (right) axis"
    assert axis_name(np.array([0.6, 0.6, 0.5])).startswith("[")


def test_cli_exit_3_for_a_suspect_fit_with_the_result_written(tmp_path):
    sc = simulate(np.random.default_rng(1), n_images=20)
    data = sc.observation_set().to_dict()
    for img in data["images"]:
        o = img["observations"]
        img["observations"] = {"P1": o["P2"], "P2": o["P3"], "P3": o["P1"]}
    obs = tmp_path / "obs.json"
    obs.write_text(json.dumps(data))
    assert main(["calibrate", str(obs), "-o", str(tmp_path / "r.json")]) == 3
    r = json.loads((tmp_path / "r.json").read_text())
    assert r["quality"] == "suspect" and r["quality_reasons"]


@pytest.mark.parametrize("units, scale, fits", [("cm", 1.0, "mm"), ("mm", 0.1, "cm")])
def test_a_unit_ten_times_off_is_suspect_and_the_fitting_one_named(units, scale, fits):
    """The bundled 3-point data (mm, GOOD) stated in cm (mirrors 8 m away), or scaled as
    a 2.75 board square stated in mm where cm was meant (mirrors 8 cm away): suspect."""
    import dataclasses

    obs = parse_observations(takahashi2012(3))
    assert calibrate(obs).quality.verdict == "good"
    wrong = dataclasses.replace(obs, units=units, points_in_base={
        k: scale * p for k, p in obs.points_in_base.items()})
    q = calibrate(wrong).quality
    assert q.verdict == "suspect" and q.codes == ["implausible_units"], q.reasons
    assert f"in {fits} they would be 0.8" in q.reasons[0].text


def test_a_weak_position_is_said_in_the_points_unit():
    """The weak-direction line of a position names the points' unit (or says it is theirs)."""
    import gtsam

    from mirror_factors.calibration.quality import weak_directions

    cov = np.diag([1e-8, 1e-8, 1e-8, 1e-4, 1e-4, 1e-2])  # position along z 10x worse
    pose = gtsam.Pose3(gtsam.Rot3(), np.array([0.0, 0.0, 0.5]))
    normals = np.array([[0.0, 0.0, 1.0], [0.2, 0.0, 0.98], [0.0, 0.2, 0.98]])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    points = np.array([[0.0, 0.0, 0.0], [0.2, 0.0, 0.0], [0.0, 0.2, 0.0]])
    for units, said in (("m", "known to 0.1 m (1 sigma)"),
                        (None, "known to 0.1 (the points' unit) (1 sigma)")):
        lines = weak_directions(cov, pose, normals, np.full(3, 0.5), points, units)
        assert any(said in line for line in lines), lines


_J, _I = np.mgrid[0:6, 0:9]
BOARD = np.column_stack([0.03 * _I.ravel(), 0.03 * _J.ravel(), np.zeros(54)])


def test_three_poses_of_a_board_are_good():
    # a 9x6 board in 3 mirror poses is nearly linear over its covariance's region (the
    # profile check's rises are within a few % of the linearisation's): good, and consistent
    sc = simulate(np.random.default_rng(0), n_images=3, points_in_base=BOARD,
                  rotation_deg=28, pixel_sigma=0.3)
    res = calibrate(sc.observation_set())
    assert res.quality.verdict == "good", res.quality.reasons
    err = pose_error(res.cam_from_base, sc.cam_from_base)
    assert err @ np.linalg.solve(res.covariance, err) < 22.5


def test_three_poses_of_a_board_whose_pose_bends_away_from_its_covariance_are_suspect():
    # a weak draw (3-sigma turns of 18 deg): the fit's Gaussian holds in GTSAM's tangent (its
    # profile rises as predicted) but not in the camera frame the covariance is stated in:
    # the truth is 62 chi-square out under it; this was a good verdict
    sc = simulate(np.random.default_rng(16), n_images=3, points_in_base=BOARD,
                  rotation_deg=28, pixel_sigma=0.3)
    res = calibrate(sc.observation_set(), seed=16)
    err = pose_error(res.cam_from_base, sc.cam_from_base)
    assert err @ np.linalg.solve(res.covariance, err) > 22.5
    assert res.quality.codes == ["nonlinear"], res.quality.reasons
    assert "translation bends" in str(res.quality.reasons[0])


def test_chart_distortion_grows_with_an_uncertain_translation_under_an_uncertain_turn():
    from mirror_factors.calibration.quality import CHART_MAX, chart_distortion
    from mirror_factors.core.geometry import camera_frame_covariance

    pose = gtsam.Pose3(gtsam.Rot3.Rodrigues(0.3, -0.2, 1.0), np.array([0.1, -0.05, 0.4]))

    def worst(turn: float, shift: float) -> float:
        # tangent [w; v]: a turn about z correlated (0.9) with a shift along x, the rest
        # 1 mrad / 1 mm: the bend w x v / 2 lies along y, where the covariance is thin
        sd = np.array([1e-3, 1e-3, turn, shift, 1e-3, 1e-3])
        corr = np.eye(6)
        corr[2, 3] = corr[3, 2] = 0.9
        tangent = corr * np.outer(sd, sd)
        ratios, turns = chart_distortion(pose, camera_frame_covariance(pose, tangent))
        # no 3-sigma point of the Gaussian turns further than 3 sigma of its largest turn
        widest = 3 * np.sqrt(np.linalg.eigvalsh(tangent[:3, :3]).max())
        assert 0.5 * widest < turns.max() <= widest * (1 + 1e-9)
        # in millimetres: the same verdict (eigenvectors of the covariance itself, which
        # mixes radians and lengths, turned with the unit: 8.5 in m against 2.2 in mm)
        mm = np.diag([1.0] * 3 + [1000.0] * 3)
        pose_mm = gtsam.Pose3(pose.rotation(), 1000.0 * pose.translation())
        in_mm, _ = chart_distortion(pose_mm, camera_frame_covariance(pose_mm,
                                                                     mm @ tangent @ mm))
        assert np.allclose(in_mm, ratios, rtol=1e-6)
        return float(ratios.max())

    assert abs(worst(1e-4, 1e-4) - 1.0) < 0.01  # linear over a small region
    assert abs(worst(0.1, 1e-3) - 1.0) < 0.05  # a turn alone does not bend the translation
    # 9 deg of 3-sigma turn with 6 cm of shift: bent 1.7x (within the limit); with 12 cm, 3x
    assert 2.0 < worst(0.05, 0.02) < CHART_MAX < worst(0.05, 0.04)


def test_a_principal_point_off_is_rejected_and_named_where_the_focal_length_fits():
    # a distorted lens fixes its principal point: 8 px off in the camera file, the focal
    # length alone still fits (Wald 0.0) and this was good with NEES 13 000
    from mirror_factors import Camera

    cam = Camera("OPENCV", 640, 480, (520.0, 520.0, 322.0, 238.0, -0.3, 0.1, 0.0, 0.0))
    sc = simulate(np.random.default_rng(1), n_images=8, points_in_base=BOARD, rotation_deg=28,
                  pixel_sigma=0.1, camera=cam, mirror_distance=0.4)
    data = sc.observation_set().to_dict()
    data["camera"]["params"][2] += 8.0
    res = calibrate(parse_observations(data))
    assert res.quality.codes == ["intrinsics_misfit"], res.quality.reasons
    text = res.quality.reasons[0].text
    assert "the data want the principal point cx 32" in text and "focal length" not in text
    assert "--refine-intrinsics principal,distortion" in text


def test_intrinsics_errors_the_data_cannot_tell_are_said_with_their_effect():
    # a pinhole camera file with cx 3 px off: the data fix cx to +- 14 px only, no test can
    # reject it, and the pose is 12 sigma off (NEES 146); the result must say how far such
    # an error moves it (it said nothing)
    sc = simulate(np.random.default_rng(1), n_images=8, points_in_base=BOARD, rotation_deg=28,
                  pixel_sigma=0.3)
    data = sc.observation_set().to_dict()
    data["camera"]["params"][2] += 3.0
    res = calibrate(parse_observations(data))
    err = pose_error(res.cam_from_base, sc.cam_from_base)
    assert err @ np.linalg.solve(res.covariance, err) > 100
    note = next(w for w in res.data.warnings if "as exact" in w)
    assert "1 px in the principal point by up to 4" in note, note
    assert "0.5 % in the focal length by" in note, note
    # 20 images of 3 points: 1 px or 0.5 % moves the pose by under 1 sigma: nothing said
    plain = calibrate(simulate(np.random.default_rng(1), n_images=20).observation_set())
    assert not any("as exact" in w for w in plain.data.warnings)


def test_three_images_of_three_points_too_nonlinear_are_suspect():
    # 3 images of 3 points leave 3 residual dof: in this draw the cost rises by a third of
    # the linearisation's prediction 3 sigma out, and the error is far beyond the covariance
    sc = simulate(np.random.default_rng(3), n_images=3)
    res = calibrate(sc.observation_set(), seed=3)
    err = pose_error(res.cam_from_base, sc.cam_from_base)
    assert err @ np.linalg.solve(res.covariance, err) > 22.5  # the covariance does not hold
    assert res.quality.codes == ["nonlinear"], res.quality.reasons
    assert "the chi-square rises by 2.9 where the covariance predicts 9" in str(
        res.quality.reasons[0])


def _values(cam_from_base, mirrors):
    """Values of a fit: X(0) and one M(j) per mirror."""
    from gtsam.symbol_shorthand import M, X

    values = gtsam.Values()
    values.insert(X(0), cam_from_base)
    for j, m in enumerate(mirrors):
        values.insert(M(j), m)
    return values


def test_profile_of_a_linear_problem_rises_as_predicted():
    from mirror_factors.calibration.problem import Problem
    from mirror_factors.calibration.quality import profile_curvature

    sc = simulate(np.random.default_rng(1), n_images=30)
    res = calibrate(sc.observation_set())
    values = _values(res.cam_from_base, res.estimate.mirrors)
    q = profile_curvature(Problem.of(sc.observation_set()), values, reach_check=False)
    assert q is not None and q.shape == (12,)
    assert np.all(np.abs(q - 1.0) < 0.05), q


def test_the_profile_is_not_computed_within_the_linear_reach(monkeypatch):
    # 200 images: every 3-sigma step under 2 deg (and 3.5 % of the mirror distance), where the
    # measured rises are within 4 % of the prediction: no refit is made, the rises are 1
    import mirror_factors.calibration.quality as quality
    from mirror_factors.calibration.problem import Problem

    sc = simulate(np.random.default_rng(1), n_images=200)
    res = calibrate(sc.observation_set())
    values = _values(res.cam_from_base, res.estimate.mirrors)
    monkeypatch.setattr(quality, "_profile_rise", None)  # would raise if called
    q = quality.profile_curvature(Problem.of(sc.observation_set()), values)
    assert q is not None and np.array_equal(q, np.ones(12))


def test_an_auto_sigma_from_few_residual_dof_is_suspect():
    # 5 images of 3 points: 9 residual dof; the covariance scaled by a sigma estimated from
    # them gives NEES 6 F(6, 9) (mean 7.7, 3.8 % beyond the chi-square's 99.9 %)
    sc = simulate(np.random.default_rng(2), n_images=5)
    data = sc.observation_set().to_dict()
    data["pixel_sigma"] = "auto"
    res = calibrate(parse_observations(data))
    assert res.sigmas.dof == 9 and "few_dof" in res.quality.codes, res.quality.reasons


def test_a_fit_off_its_minimum_is_said_to_be_so_not_nonlinear():
    # cam_from_base moved 4 sigma off the fit, the mirrors left: the profile refits them and
    # finds the cost far below the estimate's; the reason says the fit is no minimum (not
    # "the data allow cam_from_base 1e+06x further")
    from mirror_factors.calibration.problem import Problem
    from mirror_factors.calibration.quality import linearity_reasons

    sc = simulate(np.random.default_rng(0), n_images=3, points_in_base=BOARD,
                  rotation_deg=28, pixel_sigma=0.3)
    res = calibrate(sc.observation_set())
    step = np.zeros(6)
    step[3] = 4.0 * np.sqrt(res.covariance[3, 3])
    values = _values(res.cam_from_base.retract(step), res.estimate.mirrors)
    reasons = linearity_reasons(Problem.of(sc.observation_set()), values, res.sigmas)
    assert [r.code for r in reasons] == ["nonlinear"]
    assert "not at the cost's minimum" in reasons[0].text
    assert "the chi-square falls by" in reasons[0].text and "further" not in reasons[0].text


def test_the_profile_of_a_fit_with_a_nan_mirror_is_not_made():
    # a NaN in the linearisation gives no covariance to profile: None (the image-count
    # floor then applies), not eigh's "Eigenvalues did not converge"
    from mirror_factors.calibration.problem import Problem
    from mirror_factors.calibration.quality import profile_curvature

    sc = simulate(np.random.default_rng(0), n_images=4)
    res = calibrate(sc.observation_set())
    mirrors = [gtsam.OrientedPlane3(np.nan, 0.0, 1.0, 0.5), *res.estimate.mirrors[1:]]
    values = _values(res.cam_from_base, mirrors)
    assert profile_curvature(Problem.of(sc.observation_set()), values) is None
