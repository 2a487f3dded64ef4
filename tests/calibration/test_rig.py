"""Camera rigs: several cameras to one base, pairwise transforms and the rig file formats."""

import json

import gtsam
import numpy as np
import pytest
import yaml

from mirror_factors import parse_observations, pose_error
from mirror_factors.apps.cli import main
from mirror_factors.calibration.rig import calibrate_rig, relatives
from mirror_factors.core.simulation import STRONG_DISTORTION_CAMERA, simulate
from mirror_factors.errors import InputError


def rig_scenes(seed, n=3, images=40):
    rng = np.random.default_rng(seed)
    cams = [None, STRONG_DISTORTION_CAMERA, None]
    return [simulate(rng, n_images=images, **({"camera": cams[k]} if cams[k] else {}))
            for k in range(n)]


def test_relative_transforms_are_inside_their_uncertainty():
    nees = []
    for seed in range(8):
        scenes = rig_scenes(seed)
        rig = calibrate_rig([f"c{k}" for k in range(3)],
                            [s.observation_set() for s in scenes])
        for r in relatives(rig):
            i, j = int(r["from"][1]), int(r["to"][1])
            truth = scenes[j].cam_from_base * scenes[i].cam_from_base.inverse()
            est = gtsam.Pose3(gtsam.Rot3(np.array(r["rotation"])), np.array(r["translation"]))
            e = pose_error(est, truth)
            nees.append(e @ np.linalg.solve(np.array(r["covariance"]), e))
    assert 3.0 < np.mean(nees) < 10.0  # 6 expected; 24 pairs


def test_rig_command_writes_every_format(tmp_path):
    import pycolmap

    from mirror_factors.io.camera_files import camera_from_mapping

    scenes = rig_scenes(1, n=2)
    files = []
    for k, sc in enumerate(scenes):
        f = tmp_path / f"cam{k}.json"
        f.write_text(json.dumps(sc.observation_set().to_dict()))
        files.append(str(f))
    out = tmp_path / "rig.json"
    assert main(["calibrate", *files, "-o", str(out)]) in (0, 3)
    data = json.loads(out.read_text())
    assert [c["name"] for c in data["cameras"]] == ["cam0", "cam1"]
    assert data["relative"][0]["from"] == "cam0" and data["relative"][0]["to"] == "cam1"
    chain = yaml.safe_load((tmp_path / "rig_camchain.yaml").read_text())
    assert camera_from_mapping(chain, "chain", "cam1").model == "OPENCV"
    T = np.array(chain["cam1"]["T_cn_cnm1"])
    rel = scenes[1].cam_from_base * scenes[0].cam_from_base.inverse()
    np.testing.assert_allclose(T[:3, 3], rel.translation(), atol=0.02)  # metres
    config = pycolmap.read_rig_config(str(tmp_path / "rig_colmap_rig.json"))
    cam_from_rig = config[0].cameras[1].cam_from_rig
    np.testing.assert_allclose(cam_from_rig.translation, rel.translation(), atol=0.02)
    assert all("--frame-id base" in c for c in data["ros2_static_transforms"])
    # the report shows the rig: one sub-report per camera and the pairwise table
    assert main(["report", str(out), *files, "-o", str(tmp_path / "rep")]) == 0
    text = (tmp_path / "rep" / "report.md").read_text()
    assert "cam1_from_cam0" in text and (tmp_path / "rep" / "cam1" / "report.md").exists()
    assert main(["report", str(out), files[0], "-o", str(tmp_path / "rep2")]) == 2


def test_rig_refuses_inconsistent_points():
    a, b = rig_scenes(2, n=2, images=10)
    da, db = a.observation_set().to_dict(), b.observation_set().to_dict()
    db["points"]["P1"] = [9.0, 9.0, 9.0]
    with pytest.raises(InputError, match="one base frame, one position"):
        calibrate_rig(["a", "b"], [parse_observations(da), parse_observations(db)])


def test_rig_command_on_the_two_camera_example(tmp_path):
    """The examples/two_cameras.py case (cameras back to back, 30 views each) through the
    command: its cam2_from_cam1 is the example's cam1_from_cam2 inverted, within 3-sigma."""
    from mirror_factors.core.simulation import TRIANGLE

    fiducials = TRIANGLE + np.array([0.0, 0.0, 0.05])
    poses = (gtsam.Pose3(gtsam.Rot3.Ypr(0.1, 0.05, -0.02), [-0.10, -0.05, -0.08]),
             gtsam.Pose3(gtsam.Rot3.Ypr(np.pi - 0.1, -0.05, 0.03), [0.12, -0.06, -0.09]))
    files = []
    for c, pose in enumerate(poses):
        sc = simulate(np.random.default_rng(100 * 4 + 10 * 30 + c), n_images=30,
                      pixel_sigma=0.5, points_in_base=fiducials, cam_from_base=pose)
        f = tmp_path / f"cam{c + 1}.json"
        f.write_text(json.dumps(sc.observation_set().to_dict()))
        files.append(str(f))
    assert main(["calibrate", *files, "-o", str(tmp_path / "rig.json")]) in (0, 3)
    r = json.loads((tmp_path / "rig.json").read_text())["relative"][0]
    est = gtsam.Pose3(gtsam.Rot3(np.array(r["rotation"])), np.array(r["translation"]))
    e = pose_error(est, poses[1] * poses[0].inverse())
    assert e @ np.linalg.solve(np.array(r["covariance"]), e) < 22.5  # chi-square 6, 99.9 %


def test_rig_files_named_alike_and_one_file_twice(tmp_path, capsys):
    scenes = rig_scenes(2, n=2, images=20)
    files = []
    for side, sc in zip(("left", "right"), scenes, strict=True):
        (tmp_path / side).mkdir()
        f = tmp_path / side / "obs.json"
        f.write_text(json.dumps(sc.observation_set().to_dict()))
        files.append(str(f))
    out = tmp_path / "rig.json"
    assert main(["calibrate", *files, "-o", str(out)]) in (0, 3)
    assert [c["name"] for c in json.loads(out.read_text())["cameras"]] == ["left_obs",
                                                                          "right_obs"]
    capsys.readouterr()
    assert main(["calibrate", files[0], files[0], "-o", str(tmp_path / "twice.json")]) == 2
    assert "given twice" in capsys.readouterr().err
    assert not (tmp_path / "twice.json").exists()


def test_rig_refuses_a_target_whose_turns_each_camera_would_settle_alone():
    """With a symmetric target each camera settles its own turn of the base frame, so the
    relative transforms could be off by that turn: refused, naming the camera and the way out."""
    from dataclasses import replace

    scenes = rig_scenes(0, n=2, images=8)
    sets = [s.observation_set() for s in scenes]
    sets[1] = replace(sets[1], symmetries=({"P2": "P3", "P3": "P2"},))
    with pytest.raises(InputError, match="camera c1: the target looks the same.*COLS"):
        calibrate_rig(["c0", "c1"], sets)
