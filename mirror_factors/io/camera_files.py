"""Intrinsics from the files users have: COLMAP ``cameras.txt`` / reconstructions, OpenCV
YAML/XML, ROS ``camera_info``, Kalibr camchains, the observation file's JSON camera block,
and a bare 3x3 camera matrix as text (its image size taken from the images)."""

from __future__ import annotations

import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from mirror_factors.core.cameras import Camera
from mirror_factors.errors import InputError, NotTextError
from mirror_factors.io.jsonio import read_json, read_text

CAMERA_FORMATS = ("a JSON camera block {model, width, height, params}, a COLMAP cameras.txt "
                  "or model folder, an OpenCV / ROS camera_info / Kalibr YAML file, an OpenCV "
                  "XML file, or a 3x3 camera matrix K as text (3 rows of 3 numbers)")
ImageSize = tuple[int, int] | Callable[[], tuple[int, int]]


def _not_a_camera(where: str, what: str) -> InputError:
    return InputError(f"{where}: {what}; a camera file is {CAMERA_FORMATS}")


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
        lines = read_text(path).splitlines()
        for lineno, line in enumerate(lines, 1):
            fields = line.split()
            if not fields or fields[0].startswith("#"):
                continue
            try:
                cid, model, w, h = int(fields[0]), fields[1], int(fields[2]), int(fields[3])
                params = tuple(float(v) for v in fields[4:])
            except (ValueError, IndexError):
                if not cameras:  # the first line already: perhaps not a COLMAP file at all
                    raise _not_a_camera(f"{path}:{lineno}", "expected a COLMAP line "
                                        "'CAMERA_ID MODEL WIDTH HEIGHT PARAMS...'") from None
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


def _matrix(value: Any, shape: tuple[int, ...] | None, where: str) -> np.ndarray:
    """A list, nested list, ``{rows, cols, data}`` (ROS, OpenCV) as a float array."""
    if isinstance(value, dict) and "data" in value:
        value = value["data"]
    try:
        m = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"{where}: expected numbers") from None
    except OverflowError:  # JSON and YAML integers have no bound
        raise InputError(f"{where}: a number beyond the float range") from None
    if shape is not None:
        if m.size != int(np.prod(shape)):
            raise InputError(f"{where}: expected {int(np.prod(shape))} numbers, got {m.size}")
        m = m.reshape(shape)
    if not np.all(np.isfinite(m)):
        raise InputError(f"{where}: expected finite numbers")
    return m.ravel() if shape is None else m


def _size(data: dict[str, Any], keys: tuple[str, str], where: str) -> tuple[int, int]:
    w, h = data.get(keys[0]), data.get(keys[1])
    if not all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in (w, h)):
        raise InputError(f"{where}: needs positive integers {keys[0]} and {keys[1]}")
    return int(w), int(h)


# Kalibr camera_model + distortion_model -> how its numbers map to a COLMAP model.
def _kalibr(cam: dict[str, Any], where: str) -> Camera:
    model, dist = cam.get("camera_model"), cam.get("distortion_model", "none")
    intr = _matrix(cam.get("intrinsics"), None, f"{where}.intrinsics")
    coeffs = _matrix(cam.get("distortion_coeffs", []), None, f"{where}.distortion_coeffs")
    res = cam.get("resolution")
    if not (isinstance(res, list) and len(res) == 2):
        raise InputError(f"{where}.resolution: expected [width, height]")
    w, h = _size({"w": res[0], "h": res[1]}, ("w", "h"), f"{where}.resolution")
    if model == "pinhole" and len(intr) == 4:
        fx, fy, cx, cy = intr
        if dist in ("none", None) or not np.any(coeffs):
            return Camera("PINHOLE", w, h, (fx, fy, cx, cy))
        if dist == "radtan" and len(coeffs) == 4:
            return Camera("OPENCV", w, h, (fx, fy, cx, cy, *coeffs))
        if dist == "equidistant" and len(coeffs) == 4:
            return Camera("OPENCV_FISHEYE", w, h, (fx, fy, cx, cy, *coeffs))
        if dist == "fov" and len(coeffs) == 1:
            return Camera("FOV", w, h, (fx, fy, cx, cy, *coeffs))
    if model == "eucm" and len(intr) == 6 and dist in ("none", None):
        alpha, beta, fx, fy, cx, cy = intr
        return Camera("EUCM", w, h, (fx, fy, cx, cy, alpha, beta))
    if model in ("ds", "omni"):
        raise InputError(f"{where}: Kalibr's '{model}' model has no COLMAP equivalent "
                         "(pycolmap has EUCM; recalibrate with camera_model eucm)")
    raise InputError(f"{where}: unsupported Kalibr camera '{model}' with distortion '{dist}' "
                     f"({len(intr)} intrinsics, {len(coeffs)} coefficients)")


def camera_from_mapping(data: Any, where: str, name: str | None = None) -> Camera:
    """A camera from a decoded JSON / YAML document of any supported flavour:

    * the observation file's block ``{model, width, height, params}`` (or a file holding one
      under ``camera``);
    * a Kalibr camchain (``cam0: {camera_model, intrinsics, distortion_model,
      distortion_coeffs, resolution}``; ``name`` picks the camera when there are several);
    * ROS ``camera_info`` (``camera_matrix: {data}``, ``distortion_model`` plumb_bob,
      rational_polynomial or equidistant, ``distortion_coefficients: {data}``), or a
      ``CameraInfo`` message's fields (ROS 1 ``K``, ``D``; ROS 2 ``k``, ``d``);
    * OpenCV (``camera_matrix`` or ``K``, ``distortion_coefficients`` or ``D``, 4-14
      coefficients, ``image_width`` / ``image_height``).
    """
    if not isinstance(data, dict):
        raise _not_a_camera(where, "expected a mapping (a camera description)")
    if isinstance(data.get("camera"), dict) and "model" in data["camera"]:
        data = data["camera"]
    if "model" in data and "params" in data:
        return Camera.from_dict(data, where=f"{where}: camera")
    chain = {k: v for k, v in data.items() if isinstance(v, dict) and "camera_model" in v}
    if chain:
        if name is None:
            if len(chain) > 1:
                raise InputError(f"{where}: holds cameras {', '.join(chain)}; choose one "
                                 f"as {where}#NAME")
            name = next(iter(chain))
        if name not in chain:
            raise InputError(f"{where}: no camera '{name}' (has {', '.join(chain)})")
        try:
            return _kalibr(chain[name], f"{where}: {name}")
        except InputError as e:
            text = str(e)
            raise InputError(text if text.startswith(where) else f"{where}: {name}: {text}"
                             ) from None
    # ROS 2 camera_info messages (``ros2 topic echo``) name them k and d
    key_K = next((k for k in ("camera_matrix", "K", "cameraMatrix", "k") if k in data), None)
    if key_K is None:
        raise _not_a_camera(where, "not a camera file (no 'model', Kalibr 'camera_model', "
                            "or camera_matrix / K)")
    K = _matrix(data[key_K], (3, 3), f"{where}: {key_K}")
    key_D = next((k for k in ("distortion_coefficients", "D", "dist_coeffs", "distCoeffs", "d")
                  if k in data), None)
    D = None if key_D is None else _matrix(data[key_D], None, f"{where}: {key_D}")
    w, h = _size(data, ("image_width", "image_height") if "image_width" in data
                 else ("width", "height"), where)
    model = data.get("distortion_model")
    fisheye = model in ("equidistant", "fisheye") or bool(data.get("fisheye", False))
    if model not in (None, "plumb_bob", "rational_polynomial", "equidistant", "fisheye",
                     "radtan"):
        raise InputError(f"{where}: distortion_model '{model}' is not supported (plumb_bob, "
                         "rational_polynomial, equidistant)")
    try:
        return Camera.from_opencv(K, D, w, h, fisheye=fisheye)
    except InputError as e:
        raise InputError(f"{where}: {e}") from None


def _opencv_matrix(loader: Any, node: Any) -> dict[str, Any]:
    return loader.construct_mapping(node, deep=True)


def read_yaml(path: str | Path) -> Any:
    """A YAML document (OpenCV's ``%YAML:1.0`` header and ``!!opencv-matrix`` tags read too),
    or an :class:`InputError` naming the file and line."""
    import yaml

    path = Path(path)
    text = read_text(path)
    if text.startswith("%YAML:"):  # OpenCV writes a directive YAML 1.1 parsers reject
        text = text.split("\n", 1)[1] if "\n" in text else ""
    loader = type("_Loader", (yaml.SafeLoader,), {})
    loader.add_constructor("tag:yaml.org,2002:opencv-matrix", _opencv_matrix)
    try:
        return yaml.load(text, Loader=loader)  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        at = f":{mark.line + 1}:{mark.column + 1}" if mark is not None else ""
        problem = getattr(e, "problem", None) or type(e).__name__
        raise InputError(f"{path}{at}: invalid YAML ({problem})") from None
    except RecursionError:
        raise InputError(f"{path}: YAML nested too deeply") from None


def read_opencv_xml(path: str | Path) -> Camera:
    """From an OpenCV XML file (``cv::FileStorage``) with the OpenCV keys above."""
    import cv2

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except cv2.error:
        raise InputError(f"{path}: not an OpenCV XML file") from None
    try:
        if not fs.isOpened():
            raise InputError(f"{path}: not an OpenCV XML file")
        data: dict[str, Any] = {}
        for key in ("camera_matrix", "K", "cameraMatrix", "distortion_coefficients", "D",
                    "dist_coeffs", "distCoeffs"):
            n = fs.getNode(key)
            if not n.empty() and n.mat() is not None:
                data[key] = n.mat().tolist()
        for key in ("image_width", "image_height", "width", "height"):
            n = fs.getNode(key)
            if not n.empty():
                data[key] = int(n.real())
        n = fs.getNode("distortion_model")
        if not n.empty():
            data["distortion_model"] = n.string()
        return camera_from_mapping(data, str(path))
    finally:
        fs.release()


def read_opencv_yaml(path: str | Path) -> Camera:
    """From an OpenCV, ROS ``camera_info`` or Kalibr YAML file (see
    :func:`camera_from_mapping`), or an OpenCV XML file."""
    if Path(path).suffix.lower() == ".xml":
        return read_opencv_xml(path)
    return camera_from_mapping(read_yaml(path), str(path))


_NUMBER = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
_MATRIX_ROW = re.compile(rf"^\s*\[?\s*({_NUMBER})\s*[,;\s]\s*({_NUMBER})\s*[,;\s]\s*"
                         rf"({_NUMBER})\s*[\],;]*\s*$")


def _matrix_rows(text: str) -> list[list[float]] | None:
    """The rows of a bare camera matrix text (3 numbers a line, separated by spaces or
    commas, ``#`` comments and blank lines skipped); None if the text is not one."""
    rows = []
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        m = _MATRIX_ROW.match(line)
        if m is None:
            return None
        rows.append([float(v) for v in m.groups()])
    return rows if rows else None


def camera_from_matrix_text(text: str, where: str, image_size: ImageSize | None) -> Camera:
    """A PINHOLE camera from a bare 3x3 camera matrix ``K`` (``fx 0 cx; 0 fy cy; 0 0 1``),
    as text; the image size from ``image_size`` (a pair, or a function giving it: called
    only here), which such a file does not hold."""
    rows = _matrix_rows(text)
    if rows is None or len(rows) != 3:
        raise _not_a_camera(where, "expected 3 rows of 3 numbers (a camera matrix K)")
    K = np.array(rows)
    if not np.allclose(K[2], [0.0, 0.0, 1.0]) or K[1, 0] != 0.0:
        raise InputError(f"{where}: not a camera matrix K (expected 'fx s cx', '0 fy cy', "
                         f"'0 0 1'; the last rows are {rows[1]}, {rows[2]})")
    if image_size is None:
        raise InputError(f"{where}: a bare 3x3 camera matrix does not give the image size: "
                         "pass image_size=(width, height), or use a file that states it "
                         "(e.g. a COLMAP cameras.txt line 'ID PINHOLE W H fx fy cx cy')")
    w, h = image_size() if callable(image_size) else image_size
    try:
        return Camera.from_opencv(K, None, int(w), int(h))
    except InputError as e:
        raise InputError(f"{where}: {e}") from None


def read_camera(path: str | Path, image_size: ImageSize | None = None) -> Camera:
    """Intrinsics from a JSON camera block (or an observation file holding one), a COLMAP
    ``cameras.txt`` or reconstruction folder, an OpenCV / ROS / Kalibr YAML file, an OpenCV
    XML file, or a bare 3x3 camera matrix as text (no distortion: PINHOLE). ``PATH#ID``
    picks one camera of several (COLMAP camera id, Kalibr name). ``image_size``: (width,
    height) or a function giving it, for a bare camera matrix, which states none (the
    command line's ``detect`` takes it from the first image). A file in none of these
    formats is an :class:`InputError` listing them."""
    text = str(path)
    name = None
    if "#" in text and not Path(text).exists():
        text, name = text.rsplit("#", 1)
    path = Path(text)
    if path.is_dir():
        return read_colmap_cameras(path, _colmap_id(name, path))
    suffix = path.suffix.lower()
    if suffix in (".yaml", ".yml"):
        return camera_from_mapping(read_yaml(path), str(path), name)
    if suffix == ".xml":
        return read_opencv_xml(path)
    if suffix == ".json":
        return camera_from_mapping(read_json(path), str(path), name)
    try:
        content = read_text(path)
    except NotTextError:
        raise _not_a_camera(str(path), "not a text file (binary data: an image?)") from None
    if _matrix_rows(content) is not None:
        return camera_from_matrix_text(content, str(path), image_size)
    return read_colmap_cameras(path, _colmap_id(name, path))


def _colmap_id(name: str | None, path: Path) -> int | None:
    if name is None:
        return None
    try:
        return int(name)
    except ValueError:
        raise InputError(f"{path}: a COLMAP camera is chosen by its integer id, not "
                         f"{name!r}") from None
