"""Camera files: COLMAP text and folders, OpenCV YAML."""

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from mirror_factors.errors import InputError
from mirror_factors.io.camera_files import read_camera, read_colmap_cameras, read_opencv_yaml


def test_colmap_cameras_txt(tmp_path):
    f = tmp_path / "cameras.txt"
    f.write_text("# Camera list\n1 OPENCV 1024 768 600 590 512 384 -0.2 0.05 0.001 0.002\n"
                 "2 PINHOLE 640 480 500 500 320 240\n")
    assert read_colmap_cameras(f, 2).model == "PINHOLE"
    assert read_colmap_cameras(f, 1).params[4] == -0.2
    with pytest.raises(InputError, match="choose one"):
        read_colmap_cameras(f)
    with pytest.raises(InputError, match="no camera with id 7"):
        read_colmap_cameras(f, 7)
    f.write_text("1 PINHOLE 640 480 500 500\n")
    with pytest.raises(InputError, match=r"cameras.txt:1: .*takes 4 params"):
        read_colmap_cameras(f)


def test_colmap_reconstruction_folder(tmp_path):
    import pycolmap

    rec = pycolmap.Reconstruction()
    cam = pycolmap.Camera(model="SIMPLE_RADIAL", width=800, height=600,
                          params=[500.0, 400.0, 300.0, 0.01], camera_id=3)
    rec.add_camera(cam)
    rec.write_text(str(tmp_path))
    got = read_colmap_cameras(tmp_path)
    assert got.model == "SIMPLE_RADIAL" and got.params == (500.0, 400.0, 300.0, 0.01)


def test_opencv_yaml(tmp_path):
    f = tmp_path / "cam.yaml"
    fs = cv2.FileStorage(str(f), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 1024)
    fs.write("image_height", 768)
    fs.write("camera_matrix", np.array([[600.0, 0, 512], [0, 590, 384], [0, 0, 1]]))
    fs.write("distortion_coefficients", np.array([[-0.2, 0.05, 0.001, 0.002, 0.0]]))
    fs.release()
    cam = read_opencv_yaml(f)
    assert cam.model == "OPENCV" and cam.width == 1024


KALIBR = """cam0:
  camera_model: pinhole
  intrinsics: [461.6, 460.3, 366.2, 249.0]
  distortion_model: radtan
  distortion_coeffs: [-0.2917, 0.08228, 5.333e-05, -0.0001578]
  resolution: [752, 480]
  rostopic: /cam0/image_raw
cam1:
  T_cn_cnm1:
  - [0.99, 0.0, 0.0, -0.11]
  - [0.0, 1.0, 0.0, 0.0]
  - [0.0, 0.0, 1.0, 0.0]
  - [0.0, 0.0, 0.0, 1.0]
  camera_model: pinhole
  intrinsics: [190.9, 190.9, 254.9, 256.8]
  distortion_model: equidistant
  distortion_coeffs: [0.0034, 0.0007, -0.0021, 0.0002]
  resolution: [512, 512]
cam2:
  camera_model: eucm
  intrinsics: [0.6, 1.1, 400.0, 410.0, 320.0, 240.0]
  distortion_model: none
  distortion_coeffs: []
  resolution: [640, 480]
"""

ROS = """image_width: 1920
image_height: 1080
camera_name: front
camera_matrix:
  rows: 3
  cols: 3
  data: [1400.0, 0.0, 960.0, 0.0, 1401.0, 540.0, 0.0, 0.0, 1.0]
distortion_model: {model}
distortion_coefficients:
  rows: 1
  cols: {n}
  data: {coeffs}
rectification_matrix:
  rows: 3
  cols: 3
  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]
"""


def test_kalibr_camchain(tmp_path):
    from mirror_factors.io.camera_files import read_camera

    f = tmp_path / "camchain.yaml"
    f.write_text(KALIBR)
    with pytest.raises(InputError, match="choose one"):
        read_camera(f)
    cam0 = read_camera(f"{f}#cam0")
    assert cam0.model == "OPENCV" and cam0.width == 752
    assert cam0.params == (461.6, 460.3, 366.2, 249.0, -0.2917, 0.08228, 5.333e-05, -0.0001578)
    assert read_camera(f"{f}#cam1").model == "OPENCV_FISHEYE"
    eucm = read_camera(f"{f}#cam2")
    assert eucm.model == "EUCM" and eucm.params == (400.0, 410.0, 320.0, 240.0, 0.6, 1.1)
    with pytest.raises(InputError, match="no camera 'cam7'"):
        read_camera(f"{f}#cam7")
    f.write_text(KALIBR.replace("camera_model: eucm", "camera_model: ds"))
    with pytest.raises(InputError, match="no COLMAP equivalent"):
        read_camera(f"{f}#cam2")


@pytest.mark.parametrize("model, coeffs, expected", [
    ("plumb_bob", [-0.3, 0.1, 0.001, -0.0005, 0.77], "FULL_OPENCV"),
    ("plumb_bob", [-0.3, 0.1, 0.001, -0.0005, 0.0], "OPENCV"),
    ("rational_polynomial", [-0.3, 0.1, 0.001, -0.0005, 0.77, 0.05, 0.01, 0.6], "FULL_OPENCV"),
    ("equidistant", [0.05, -0.01, 0.002, 0.0], "OPENCV_FISHEYE"),
])
def test_ros_camera_info(tmp_path, model, coeffs, expected):
    from mirror_factors.io.camera_files import read_camera

    f = tmp_path / "front.yaml"
    f.write_text(ROS.format(model=model, n=len(coeffs), coeffs=coeffs))
    cam = read_camera(f)
    assert cam.model == expected and (cam.width, cam.height) == (1920, 1080)
    K = np.array([[1400.0, 0, 960], [0, 1401, 540], [0, 0, 1]])
    p = np.array([[0.3, -0.2, 1.0], [-0.5, 0.25, 1.2]])
    if model == "equidistant":
        uv, _ = cv2.fisheye.projectPoints(p.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K,
                                          np.array(coeffs))
    else:
        uv, _ = cv2.projectPoints(p, np.zeros(3), np.zeros(3), K, np.array(coeffs))
    np.testing.assert_allclose(cam.pixels_from_points(p), uv.reshape(-1, 2), atol=1e-6)


def test_opencv_files_with_k3_and_rational_terms(tmp_path):
    from mirror_factors.io.camera_files import read_camera

    K = np.array([[600.0, 0, 512], [0, 590, 384], [0, 0, 1]])
    for suffix in (".yaml", ".xml"):
        f = tmp_path / f"cam{suffix}"
        fs = cv2.FileStorage(str(f), cv2.FILE_STORAGE_WRITE)
        fs.write("image_width", 1024)
        fs.write("image_height", 768)
        fs.write("camera_matrix", K)
        fs.write("distortion_coefficients", np.array([[-0.2, 0.05, 0.001, 0.002, 0.3]]))
        fs.release()
        assert read_camera(f).model == "FULL_OPENCV", suffix
    j = tmp_path / "cam.json"
    j.write_text(json.dumps({"K": K.tolist(), "D": [-0.2, 0.05, 0.001, 0.002, 0.3, 0.1, 0, 0],
                             "width": 1024, "height": 768}))
    assert read_camera(j).model == "FULL_OPENCV"


@pytest.mark.parametrize("text, message", [
    ("camera_matrix: [1, 2\n  bad: [", "invalid YAML"),
    ("image_width: 10\nimage_height: 10\ncamera_matrix: {data: [1, 2, 3]}\n", "expected 9"),
    ("foo: 1\n", "not a camera file"),
    ("- 1\n- 2\n", "expected a mapping"),
    ("image_width: 10\ncamera_matrix: [[1, 0, 1], [0, 1, 1], [0, 0, 1]]\n", "image_height"),
])
def test_malformed_yaml_is_one_line_error(tmp_path, text, message):
    from mirror_factors.io.camera_files import read_camera

    f = tmp_path / "cam.yaml"
    f.write_text(text)
    with pytest.raises(InputError, match=message) as e:
        read_camera(f)
    assert "\n" not in str(e.value)


def test_colmap_text_round_trip_of_every_model(tmp_path):
    from mirror_factors.core.simulation import MODEL_EXAMPLES

    lines = [f"{i + 1} {c.model} {c.width} {c.height} " + " ".join(map(repr, c.params))
             for i, c in enumerate(MODEL_EXAMPLES.values())]
    f = tmp_path / "cameras.txt"
    f.write_text("\n".join(lines) + "\n")
    for i, c in enumerate(MODEL_EXAMPLES.values()):
        assert read_colmap_cameras(f, i + 1) == c


_HUGE = "1" + "0" * 400  # JSON and YAML integers have no bound; "@" below stands for it


@pytest.mark.parametrize("name, text", [
    ("c.json", '{"camera_matrix": {"data": [@, 0, 640, 0, 800, 480, 0, 0, 1]}, '
               '"image_width": 1280, "image_height": 960}'),
    ("c.json", '{"camera_matrix": {"data": [800, 0, 640, 0, 800, 480, 0, 0, 1]}, '
               '"image_width": @, "image_height": 960}'),
    ("c.yaml", "image_width: 1280\nimage_height: 960\ncamera_matrix:\n"
               "  data: [@, 0, 640, 0, 800, 480, 0, 0, 1]\ndistortion_model: plumb_bob\n"
               "distortion_coefficients:\n  data: [0, 0, 0, 0, 0]\n"),
    ("c.yaml", "cam0:\n  camera_model: pinhole\n  intrinsics: [@, 800, 640, 480]\n"
               "  resolution: [1280, 960]\n"),
    ("c.yaml", "cam0:\n  camera_model: pinhole\n  intrinsics: [800, 800, 640, 480]\n"
               "  resolution: [@, 960]\n"),
    ("cameras.txt", "1 PINHOLE @ 960 800 800 640 480\n"),
    ("cameras.txt", "1 PINHOLE 1280 960 @ 800 640 480\n"),
    ("c.json", '{"model": "PINHOLE", "width": 1280, "height": 960, '
               '"params": [@, 800, 640, 480]}'),
    ("c.json", '{"model": "PINHOLE", "width": @, "height": 960, '
               '"params": [800, 800, 640, 480]}'),
])
def test_integers_beyond_the_float_range_are_one_line_errors(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(text.replace("@", _HUGE))
    with pytest.raises(InputError) as e:
        read_camera(path)
    assert str(e.value).startswith(str(path)) and "\n" not in str(e.value)
    assert len(str(e.value)) < 200


TAKAHASHI = Path(__file__).resolve().parents[2] / "mirror_factors/data/takahashi2012"


def test_a_bare_camera_matrix_takes_the_image_size_from_the_caller(tmp_path):
    """The bundled camera.txt (3 comma-separated rows of K) is a PINHOLE camera once the
    image size is known; without one the error says what to pass."""
    asked = []

    def size():
        asked.append(True)
        return 1600, 1200

    cam = read_camera(TAKAHASHI / "camera.txt", size)
    assert cam.model == "PINHOLE" and (cam.width, cam.height) == (1600, 1200)
    np.testing.assert_allclose(cam.params, [2445.7248535, 2442.3916016, 819.2930298,
                                            660.1307373])
    with pytest.raises(InputError, match="does not give the image size: pass image_size"):
        read_camera(TAKAHASHI / "camera.txt")
    f = tmp_path / "K.txt"  # numpy.savetxt's layout, with a comment
    f.write_text("# K\n500 0 320\n0 510 240\n0 0 1\n")
    assert read_camera(f, (640, 480)).params == (500.0, 510.0, 320.0, 240.0)
    f.write_text("500 0 320\n0 510 240\n0 0 2\n")
    with pytest.raises(InputError, match="not a camera matrix"):
        read_camera(f, (640, 480))
    f.write_text("1 PINHOLE 640 480 500 500 320 240\n")  # a COLMAP line: size not asked
    asked.clear()
    assert read_camera(f, size).width == 640 and not asked


@pytest.mark.parametrize("name, message", [
    ("input1.jpg", "not a text file"),
    ("model.txt", "expected 3 rows of 3 numbers"),
    ("input1.txt", "expected a COLMAP line"),
])
def test_a_file_in_no_camera_format_lists_the_formats(name, message):
    with pytest.raises(InputError, match=message) as e:
        read_camera(TAKAHASHI / name, (1600, 1200))
    text = str(e.value)
    assert "\n" not in text and "COLMAP cameras.txt" in text and "3x3 camera matrix" in text


def test_a_json_camera_with_a_byte_order_mark_is_read(tmp_path):
    f = tmp_path / "camera.json"
    block = {"model": "PINHOLE", "width": 640, "height": 480, "params": [500, 500, 320, 240]}
    f.write_bytes(b"\xef\xbb\xbf" + json.dumps(block).encode())
    assert read_camera(f).params == (500.0, 500.0, 320.0, 240.0)
