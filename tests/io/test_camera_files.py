"""Camera files: COLMAP text and folders, OpenCV YAML."""

import cv2
import numpy as np
import pytest

from mirror_factors.errors import InputError
from mirror_factors.io.camera_files import read_colmap_cameras, read_opencv_yaml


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
