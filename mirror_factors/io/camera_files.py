"""Intrinsics from the files users have: COLMAP ``cameras.txt`` / reconstructions, OpenCV
YAML/XML, and the observation file's JSON camera block."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mirror_factors.core.cameras import Camera
from mirror_factors.errors import InputError
from mirror_factors.io.jsonio import read_json


def read_colmap_cameras(path: str | Path, camera_id: int | None = None) -> Camera:
    """One camera from a COLMAP ``cameras.txt`` or a reconstruction folder (text or binary).

    ``camera_id`` may be omitted when the source holds a single camera.
    """
    path = Path(path)
    cameras: dict[int, Camera] = {}
    if path.is_dir():
        import pycolmap

        try:
            rec = pycolmap.Reconstruction(str(path))
        except Exception as e:  # pycolmap raises plain RuntimeError / ValueError
            raise InputError(f"{path}: not a COLMAP reconstruction ({e})") from None
        for cid, cam in rec.cameras.items():
            cameras[int(cid)] = Camera(cam.model.name, int(cam.width), int(cam.height),
                                       tuple(float(v) for v in cam.params))
    else:
        try:
            lines = path.read_text().splitlines()
        except OSError as e:
            raise InputError(f"{path}: cannot read ({e.strerror})") from None
        for lineno, line in enumerate(lines, 1):
            fields = line.split()
            if not fields or fields[0].startswith("#"):
                continue
            try:
                cid, model, w, h = int(fields[0]), fields[1], int(fields[2]), int(fields[3])
                params = tuple(float(v) for v in fields[4:])
            except (ValueError, IndexError):
                raise InputError(f"{path}:{lineno}: expected 'CAMERA_ID MODEL WIDTH HEIGHT "
                                 "PARAMS...'") from None
            try:
                cameras[cid] = Camera(model, w, h, params)
            except InputError as e:
                raise InputError(f"{path}:{lineno}: {e}") from None
    if not cameras:
        raise InputError(f"{path}: no camera found")
    if camera_id is None:
        if len(cameras) > 1:
            raise InputError(f"{path}: holds cameras {sorted(cameras)}; choose one by id")
        return next(iter(cameras.values()))
    if camera_id not in cameras:
        raise InputError(f"{path}: no camera with id {camera_id} (has {sorted(cameras)})")
    return cameras[camera_id]


def read_opencv_yaml(path: str | Path) -> Camera:
    """From an OpenCV YAML/XML file with ``camera_matrix`` (or ``K``), ``distortion_coefficients``
    (or ``D``), ``image_width`` and ``image_height``; a ``fisheye`` flag or ``distortion_model:
    equidistant`` selects the fisheye model."""
    import cv2

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    try:
        if not fs.isOpened():
            raise InputError(f"{path}: not an OpenCV YAML/XML file")

        def node(*names: str):
            for name in names:
                n = fs.getNode(name)
                if not n.empty():
                    return n
            return None

        K_node = node("camera_matrix", "K", "cameraMatrix")
        if K_node is None:
            raise InputError(f"{path}: no camera_matrix (or K) entry")
        K = K_node.mat()
        if K is None:  # ROS calibration files store {rows, cols, data}
            K = np.asarray(K_node.getNode("data").mat(), dtype=float).reshape(3, 3)
        D_node = node("distortion_coefficients", "D", "dist_coeffs", "distCoeffs")
        D = None
        if D_node is not None:
            D = D_node.mat()
            if D is None:
                D = D_node.getNode("data").mat()
        w, h = node("image_width", "width"), node("image_height", "height")
        if w is None or h is None:
            raise InputError(f"{path}: needs image_width and image_height")
        model = node("distortion_model")
        fisheye_node = node("fisheye")
        fisheye = (model is not None and model.string() in ("equidistant", "fisheye")) or (
            fisheye_node is not None and bool(fisheye_node.real()))
        return Camera.from_opencv(K, D, int(w.real()), int(h.real()), fisheye=fisheye)
    finally:
        fs.release()


def read_camera(path: str | Path) -> Camera:
    """Intrinsics from a JSON camera block (or an observation file holding one), a COLMAP
    ``cameras.txt`` or reconstruction folder, or an OpenCV YAML/XML calibration file."""

    path = Path(path)
    if path.is_dir():
        return read_colmap_cameras(path)
    suffix = path.suffix.lower()
    if suffix in (".yaml", ".yml", ".xml"):
        return read_opencv_yaml(path)
    if suffix == ".json":
        data = read_json(path)
        block = data.get("camera", data) if isinstance(data, dict) else data
        return Camera.from_dict(block, where=f"{path}: camera")
    return read_colmap_cameras(path)
