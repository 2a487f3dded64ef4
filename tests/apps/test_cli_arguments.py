"""Command-line spellings a new user tries: a flag's optional value never swallows a file,
a camera file of another kind is one line naming the formats, "Auto" is "auto"."""

import json
from pathlib import Path

from mirror_factors.apps.cli import main

TAKAHASHI = Path(__file__).resolve().parents[2] / "mirror_factors/data/takahashi2012"


def test_refine_intrinsics_before_the_file_leaves_the_file_alone(tmp_path, monkeypatch):
    obs, truth = tmp_path / "obs.json", tmp_path / "truth.json"
    assert main(["simulate", "-o", str(obs), "--truth", str(truth), "--images", "30",
                 "--distortion"]) == 0
    runs = {"bare": ["--refine-intrinsics", str(obs)],  # swallowed the file, then missing
            "value": ["--refine-intrinsics", "focal", str(obs)],
            "equals": [str(obs), "--refine-intrinsics=focal"],
            "no_suffix": ["--refine-intrinsics", "obs"]}  # no '.' or '/', but a file
    (tmp_path / "obs").write_bytes(obs.read_bytes())
    monkeypatch.chdir(tmp_path)
    for name, args in runs.items():
        res = tmp_path / f"{name}.json"
        assert main(["calibrate", *args, "-o", str(res)]) in (0, 3), name
        camera = json.loads(res.read_text())["camera"]
        refined = camera["refined"]
        everything = name in ("bare", "no_suffix")
        # without a value, every group: the file's OPENCV camera has distortion to refine
        # (terms these 3-point images do not determine are held, and named so)
        assert (sorted(refined + camera["held"]) == sorted(
                    ["fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2"]) if everything
                else refined == ["fx", "fy"]), name


def test_detect_with_an_image_as_the_camera_is_a_usage_error(tmp_path, capsys):
    image = str(TAKAHASHI / "input1.jpg")
    code = main(["detect", image, "--camera", image, "--chessboard", "10x7", "-o",
                 str(tmp_path / "obs.json")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.count("\n") == 0 and "not a text file" in err
    assert "3x3 camera matrix" in err and not (tmp_path / "obs.json").exists()


def test_detect_takes_a_bare_camera_matrix_with_the_size_of_the_images(tmp_path):
    out = tmp_path / "obs.json"
    assert main(["detect", str(TAKAHASHI / "input1.jpg"), "--camera",
                 str(TAKAHASHI / "camera.txt"), "--chessboard", "10x7", "--square", "27.5",
                 "--units", "mm", "--pixel-sigma", "Auto", "-o", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["camera"]["model"] == "PINHOLE" and data["camera"]["width"] == 1600
    assert abs(data["camera"]["params"][0] - 2445.7249) < 1e-3
    assert data["pixel_sigma"] == "auto"


def test_an_observation_file_with_a_byte_order_mark_and_auto_in_capitals(tmp_path):
    obs, truth = tmp_path / "obs.json", tmp_path / "truth.json"
    assert main(["simulate", "-o", str(obs), "--truth", str(truth), "--images", "20"]) == 0
    data = json.loads(obs.read_text())
    data["pixel_sigma"] = "Auto"
    obs.write_bytes(b"\xef\xbb\xbf" + json.dumps(data).encode())
    res = tmp_path / "res.json"
    assert main(["calibrate", str(obs), "-o", str(res)]) in (0, 3)
    assert json.loads(res.read_text())["pixel_sigma"] == "auto"
