"""The robust stage: no false alarms on clean data, no gross outlier left in the estimate."""

import json

import gtsam
import numpy as np
import pytest

from mirror_factors.calibration.observations import parse_observations
from mirror_factors.calibration.pipeline import calibrate
from mirror_factors.core.geometry import pose_error
from mirror_factors.core.simulation import simulate
from mirror_factors.errors import InputError


@pytest.mark.parametrize("seed", [0, 2, 5])
def test_clean_data_flags_nothing(seed):
    # At the Cauchy estimate these seeds each had 1-2 inliers failing the chi-square test
    # (the kernel puts an image's noise on one point); the least-squares re-check gives
    # them back.
    sc = simulate(np.random.default_rng(seed), n_images=200)
    res = calibrate(sc.observation_set(), seed=seed)
    assert res.data.outliers == [] and all(res.data.used)


@pytest.mark.parametrize("seed", [0, 1])
def test_no_gross_outlier_stays_in_the_estimate(seed):
    sc = simulate(np.random.default_rng(seed), n_images=200, outlier_fraction=0.02)
    res = calibrate(sc.observation_set(), seed=seed)
    names = [f"sim_{j:04d}" for j in range(200)]
    kept = {(names[j], k) for j, k in sc.outliers if res.data.used[j]}
    assert kept <= set(res.data.outliers)  # flagged, or its whole image dropped
    dropped = [n for n, u in zip(names, res.data.used, strict=True) if not u]
    planted_images = {names[j] for j, _ in sc.outliers}
    assert set(dropped) <= planted_images  # only images that held an outlier
    assert len(dropped) < len(planted_images)  # and not all of them: most are identified
    e = pose_error(res.cam_from_base, sc.cam_from_base)
    assert e @ np.linalg.solve(res.covariance, e) < 22.5  # chi-square 6 dof, 99.9 %


def test_refine_intrinsics_from_a_wrong_focal_length():
    """A 9x6 board in 12 mirror poses, the focal length given 10 % too long: the joint
    estimate lands within its 3-sigma of the truth, and the extrinsic uncertainty grows."""
    import pytest

    from mirror_factors.core.simulation import STRONG_DISTORTION_CAMERA
    from mirror_factors.errors import InputError

    j, i = np.mgrid[0:6, 0:9]
    board = np.column_stack([0.03 * i.ravel() - 0.12, 0.03 * j.ravel() - 0.075, np.zeros(54)])
    cam = STRONG_DISTORTION_CAMERA
    sc = simulate(np.random.default_rng(4), n_images=12, pixel_sigma=0.5, camera=cam,
                  points_in_base=board)
    data = sc.observation_set().to_dict()
    fixed = calibrate(parse_observations(data), robust="none")
    data["camera"]["params"] = [1.1 * cam.params[0], 1.1 * cam.params[1], *cam.params[2:]]
    res = calibrate(parse_observations(data), refine_intrinsics=["focal", "principal",
                                                                  "distortion"])
    sd = np.sqrt(np.diag(res.uncertainty.camera))
    assert np.all(np.abs(np.array(res.estimate.camera.params) - cam.params) <= 3 * sd + 1e-12)
    err = pose_error(res.cam_from_base, sc.cam_from_base)
    assert err @ np.linalg.solve(res.covariance, err) < 22.5  # chi-square 6 dof, 99.9 %
    assert np.trace(res.covariance) > np.trace(fixed.covariance)
    # the distortion given is the true one: holding it does not worsen the fit, and free it
    # left the camera undetermined over the whole image (3-sigma 44 px at the corners)
    assert res.uncertainty.refined_parameters == ["fx", "fy", "cx", "cy"]
    assert res.uncertainty.held_parameters == ["k1", "k2", "p1", "p2"]
    unknown = dict(data, points={**data["points"], "U": None})
    with pytest.raises(InputError, match="unknown in the base frame"):
        calibrate(parse_observations(unknown), refine_intrinsics=["focal"])


def test_units_flow_to_robotics_outputs_in_metres():
    import json

    from mirror_factors.calibration.results import result_dict

    sc = simulate(np.random.default_rng(9), n_images=30)
    data = sc.observation_set().to_dict()
    t_m = sc.cam_from_base.inverse().translation()
    outs = {}
    for units, scale in (("m", 1.0), ("mm", 1000.0), ("cm", 100.0), ("in", 1 / 0.0254),
                         (None, 1000.0), (None, 1.0)):
        d = json.loads(json.dumps(data))
        d["points"] = {k: [scale * x for x in v] for k, v in d["points"].items()}
        d.pop("units")
        if units:
            d["units"] = units
        obs = parse_observations(d)
        out = result_dict(calibrate(obs))
        outs[(units, scale)] = out
        if units is None and scale == 1000.0:  # 1000x a robot's size: not metres
            assert "ros2_static_transform_publisher" not in out["transforms"]
            assert any("not plausibly metres" in w for w in out["warnings"])
            continue
        ros = out["transforms"]["ros2_static_transform_publisher"].split()
        xyz = np.array([float(ros[ros.index(f"--{a}") + 1]) for a in "xyz"])
        np.testing.assert_allclose(xyz, t_m, atol=0.02)  # metres whatever the unit
        assert out["units"] == units
    assert any("take the points as metres" in w for w in outs[(None, 1.0)]["warnings"])


def test_result_versions_match_the_installed_distributions():
    from importlib.metadata import version

    import gtsam

    import mirror_factors
    from mirror_factors.calibration.results import installed_version, versions

    assert versions() == {"mirror_calib": mirror_factors.__version__,
                          "gtsam": version("gtsam")}
    assert installed_version(np, "numpy") == version("numpy")
    assert installed_version(gtsam, "gtsam") == version("gtsam")
    assert mirror_factors.__version__ == version("mirror-calib")
    assert installed_version(np, "no-such-distribution") == "unknown"


def _scaled_pixels(factor: float):
    sc = simulate(np.random.default_rng(12), n_images=12, pixel_sigma=0.5)
    doc = sc.observation_set().to_dict()
    for img in doc["images"]:
        img["observations"] = {k: [factor * u, factor * v]
                               for k, (u, v) in img["observations"].items()}
    return parse_observations(doc)


def test_no_image_left_after_the_outlier_test_is_degenerate_not_a_crash():
    """Pixels in the wrong unit (x1e6): this was an IndexError from GTSAM's marginals on an
    empty graph. Every observation fails the outlier test, or (numpy 2.4, opencv 5.1) the
    robust stage cannot step at all; either way the refusal names the misfit, not the
    geometry."""
    from mirror_factors.errors import DegenerateGeometryError

    with pytest.raises(DegenerateGeometryError,
                       match="left after the outlier test|the model does not fit these data"):
        calibrate(_scaled_pixels(1e6))


def test_a_stalled_robust_stage_blames_the_model_where_the_residuals_are_gross():
    from gtsam.symbol_shorthand import M as Mk
    from gtsam.symbol_shorthand import X as Xk

    from mirror_factors.calibration.problem import Problem
    from mirror_factors.calibration.stages import _robust_stage_failed

    sc = simulate(np.random.default_rng(12), n_images=12, pixel_sigma=0.5)
    values = gtsam.Values()
    values.insert(Xk(0), sc.cam_from_base)
    for j, plane in enumerate(sc.mirrors):
        values.insert(Mk(j), plane)
    near = Problem.of(sc.observation_set())
    assert "not determined by the data (stalled)" in str(
        _robust_stage_failed(near, values, "stalled"))
    far = Problem.of(_scaled_pixels(1e3))  # pixels 1000x: residuals of 10^5 px
    text = str(_robust_stage_failed(far, values, "stalled"))
    assert text.startswith("the model does not fit these data") and "median residual" in text


def test_too_few_images_says_how_many_were_repeats():
    """Pixels x1e-6: every image lies within sigma / 2 of the first, so all but one are set
    aside as repeats; the refusal says so (it read 'have 1:' with nothing after)."""
    from mirror_factors.errors import DegenerateGeometryError

    with pytest.raises(DegenerateGeometryError, match="11 of 12 images were set aside as "
                                                      "repeats"):
        calibrate(_scaled_pixels(1e-6))


def test_pinhole_distortion_is_refused_or_modelled_and_a_pinhole_refit_is_suspect(tmp_path):
    """The bundled PINHOLE data: asking for its (absent) distortion group is refused with
    the way out; the focal length refined without distortion moves as far as the held
    test rejects and is suspect (it was GOOD with t_z 449.8 mm); in OPENCV, extended with
    zeros, the fit agrees with every distortion-modelling estimate (t_z 342-346 mm)."""
    from mirror_factors.apps.cli import main
    from mirror_factors.apps.datasets import takahashi2012

    obs = parse_observations(takahashi2012(70))
    with pytest.raises(InputError, match="no distortion parameters.*--lens-model OPENCV"):
        calibrate(obs, refine_intrinsics=("focal", "principal", "distortion"))
    pinhole = calibrate(obs, refine_intrinsics=("focal", "principal"))
    assert pinhole.quality.verdict == "suspect" and "intrinsics_misfit" in pinhole.quality.codes
    opencv = calibrate(obs, refine_intrinsics=("focal", "principal", "distortion"),
                       lens_model="OPENCV")
    assert opencv.estimate.camera.model == "OPENCV"
    # from 5 poses the higher terms are held at zero (the data do not want them) and k1 is
    # refined; the camera is still undetermined at the image's corners: not called good
    unc = opencv.uncertainty
    assert "k1" in unc.refined_parameters and set(unc.held_parameters) <= {"k2", "p1", "p2"}
    assert set(unc.refined_parameters[4:] + unc.held_parameters) == {"k1", "k2", "p1", "p2"}
    assert "intrinsics_undetermined" in opencv.quality.codes
    assert 340 < opencv.cam_from_base.translation()[2] < 350
    assert any("calibrated as OPENCV" in w for w in opencv.data.warnings)
    path = tmp_path / "obs.json"
    path.write_text(json.dumps(takahashi2012(70)))
    assert main(["calibrate", str(path), "-o", str(tmp_path / "r.json"),
                 "--refine-intrinsics", "--lens-model", "OPENCV"]) in (0, 3)
    assert json.loads((tmp_path / "r.json").read_text())["camera"]["model"] == "OPENCV"
