"""ROS bags to grey frames: one image topic of a ROS 1 ``.bag`` or a ROS 2 bag (a folder
with ``metadata.yaml``, or its ``.db3`` / ``.mcap`` file), read with the pure-Python
``rosbags`` library (no ROS installation), as the :class:`~mirror_factors.frontend.frames.
FrameSource` that files and videos give; the camera from the bag's ``camera_info``.

* ``sensor_msgs/Image`` in mono8/16, bgr8, rgb8, bgra8, rgba8 (and their 16-bit forms),
  bayer_* (8 and 16 bit), yuv422 / uyvy / yuyv and 8UC1 / 16UC1, converted by
  ``rosbags-image`` (16-bit images then scaled to 8 bits as 16-bit image files are);
  ``sensor_msgs/CompressedImage`` in JPEG or PNG, decoded as image files are. A frame that
  does not decode (a corrupt JPEG, a message shorter than its image) is a note naming its
  time, and the rest goes on.
* A frame's name is its header stamp in nanoseconds (the camera's time, which a robot's
  logs and tf share); where a driver leaves the stamp unset, the bag's recording time.
* ``every`` keeps every N-th message of the topic, ``max_rate`` then drops messages less
  than 1 / max_rate s (by the recording time) after the last one kept: a 30 Hz stream of a
  slowly moved mirror repeats each pose many times.
* The intrinsics come from ``camera_info``: the topic given, or the one beside the image
  topic by ROS naming (``/cam0/image_raw`` and ``/cam0/image_raw/compressed`` ->
  ``/cam0/camera_info``); ``plumb_bob``, ``rational_polynomial`` and ``equidistant`` through
  :func:`mirror_factors.io.camera_files.camera_from_mapping` (ROS 1 fields ``D/K/R/P``,
  ROS 2 ``d/k/r/p``). For a rectified topic (``image_rect...``) the camera is ``P``'s pinhole
  without distortion. The images must have the camera_info's size.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from mirror_factors.core.cameras import Camera
from mirror_factors.errors import InputError, first_line
from mirror_factors.frontend.frames import FrameSource, Raw, _decoder_messages
from mirror_factors.io.camera_files import camera_from_mapping

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
TRANSPORTS = ("compressed", "theora", "compressedDepth", "zstd")  # image_transport subtopics
READ_ENCODINGS = ("mono8, mono16, bgr8, rgb8, bgra8, rgba8, their 16-bit forms, bayer_*, "
                  "yuv422, uyvy, yuyv, 8UC1, 16UC1")


def _bag_path(path: Path, notes: list[str]) -> Path:
    """``path``, or the one storage file of a ROS 2 bag folder without ``metadata.yaml``
    (a recording that was cut off), noted."""
    if not path.is_dir() or (path / "metadata.yaml").exists():
        return path
    files = sorted(f for f in path.iterdir() if f.suffix in (".db3", ".mcap"))
    if len(files) != 1:
        raise InputError(f"{path}: not a ROS 2 bag folder (no metadata.yaml, and "
                         f"{len(files) or 'no'} .db3 / .mcap files)")
    notes.append(f"{path}: no metadata.yaml (a recording cut off?): reading {files[0].name}")
    return files[0]


def _reader(path: Path) -> Any:
    """An opened ``rosbags`` reader on ``path``, or an :class:`InputError` saying why not."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    if not path.exists():
        raise InputError(f"{path}: no such bag (a ROS 1 .bag file or a ROS 2 bag folder)")
    if path.is_file() and path.suffix not in (".bag", ".db3", ".mcap"):
        raise InputError(f"{path}: not a ROS bag (a ROS 1 .bag file, or a ROS 2 bag folder "
                         "or its .db3 / .mcap file)")
    try:
        # ROS 2 bags written before message definitions were stored need the types
        reader = AnyReader([path], default_typestore=get_typestore(Stores.LATEST))
        reader.open()
    except Exception as e:  # rosbags, sqlite and mcap raise many kinds on a damaged file
        raise InputError(f"{path}: not a ROS bag rosbags can read ({first_line(e)[:200]})"
                         ) from None
    return reader


def _topic_list(topics: dict[str, Any], types: Sequence[str]) -> str:
    rows = [f"{name} ({info.msgtype.rsplit('/', 1)[-1]}, {info.msgcount} messages)"
            for name, info in topics.items() if info.msgtype in types]
    return ", ".join(rows) if rows else "none"


def _find_topic(path: Path, topics: dict[str, Any], topic: str | None, types: Sequence[str],
                flag: str) -> str:
    """``topic`` (a leading ``/`` added where missing) if the bag has it with one of
    ``types``; else an error listing the bag's topics of those types, with counts."""
    kinds = " or ".join(t.rsplit("/", 1)[-1] for t in types)
    listed = f"the bag's {kinds} topics: {_topic_list(topics, types)}"
    if topic is None:
        raise InputError(f"{path}: --bag needs {flag} ({listed})")
    name = topic if topic in topics or topic.startswith("/") else "/" + topic
    if name not in topics:
        raise InputError(f"{path}: no topic {topic} ({listed})")
    info = topics[name]
    if info.msgtype not in types:
        raise InputError(f"{path}: {name} carries {info.msgtype}, not {kinds} ({listed})")
    if info.msgcount == 0:
        raise InputError(f"{path}: {name} has no messages")
    return name


def camera_info_beside(image_topic: str) -> str:
    """The ``camera_info`` topic ROS names beside ``image_topic``: in the namespace of the
    image (an image_transport subtopic such as ``.../compressed`` stripped first)."""
    parts = image_topic.rstrip("/").split("/")
    if len(parts) > 2 and parts[-1] in TRANSPORTS:
        parts = parts[:-1]
    return "/".join(parts[:-1]) + "/camera_info"


def _is_rectified(image_topic: str) -> bool:
    parts = image_topic.rstrip("/").split("/")
    if len(parts) > 2 and parts[-1] in TRANSPORTS:
        parts = parts[:-1]
    return parts[-1].startswith("image_rect")


def camera_from_info(msg: Any, where: str, rectified: bool = False) -> Camera | None:
    """The camera of a ``sensor_msgs/CameraInfo`` message (ROS 1 or ROS 2 field names), or
    ``None`` for an uncalibrated one (``K`` all zero, as ROS marks it); ``rectified``: the
    pinhole of the projection ``P`` (the camera of a rectified image), no distortion."""
    def field(name: str) -> Any:
        return getattr(msg, name) if hasattr(msg, name) else getattr(msg, name.lower())

    K = np.asarray(field("K"), dtype=float)
    if K.size == 9 and not np.any(K):
        return None
    mapping: dict[str, Any] = {"width": int(msg.width), "height": int(msg.height)}
    if rectified:
        P = np.asarray(field("P"), dtype=float)
        if P.size != 12:
            raise InputError(f"{where}: P: expected 12 numbers, got {P.size}")
        mapping["K"] = P.reshape(3, 4)[:, :3].tolist()
    else:
        D = np.asarray(field("D"), dtype=float)
        mapping.update(K=K.tolist(), D=D.tolist())
        if msg.distortion_model or D.size:
            mapping["distortion_model"] = msg.distortion_model
    return camera_from_mapping(mapping, where)


@dataclass
class _Info:
    """The ``camera_info`` a bag's camera comes from: its topic, the first message's
    fields (every later one must have the same) and the camera they give."""

    topic: str
    fields: tuple
    camera: Camera | None


def _info_fields(msg: Any) -> tuple:
    names = ("D", "K", "R", "P") if hasattr(msg, "K") else ("d", "k", "r", "p")
    return (msg.width, msg.height, msg.distortion_model,
            *(tuple(np.asarray(getattr(msg, n), dtype=float).tolist()) for n in names))


def _deserialized(reader: Any, raw: bytes, msgtype: str, where: str) -> Any:
    try:
        return reader.deserialize(raw, msgtype)
    except Exception as e:  # a corrupt message
        raise _CorruptMessageError(f"{where}: the message does not deserialize "
                                   f"({first_line(e)[:120]})") from None


class _CorruptMessageError(InputError):
    """A message that does not deserialize."""


def _first_info(reader: Any, path: Path, topic: str, rectified: bool) -> _Info:
    """The first ``camera_info`` message on ``topic`` and its camera (``None``: an
    uncalibrated camera)."""
    conns = [c for c in reader.connections if c.topic == topic]
    where = f"{path}: {topic}"
    for conn, _, raw in reader.messages(connections=conns):
        msg = _deserialized(reader, raw, conn.msgtype, where)
        return _Info(topic, _info_fields(msg), camera_from_info(msg, where, rectified))
    raise InputError(f"{where} has no messages")


def open_bag(bag: str | Path, topic: str | None, notes: list[str], *,
             camera_info_topic: str | None = None, every: int = 1,
             max_rate: float | None = None, want_camera: bool = True) -> FrameSource:
    """The frames of ``topic`` in ``bag`` (see the module's docstring); with
    ``want_camera``, the camera from ``camera_info_topic`` or the ``camera_info`` beside
    the image topic (``FrameSource.camera``; none where the bag has none, noted), which must
    not change during the recording. Bad input (no such bag or topic, an unsupported
    encoding, a camera_info of another size than the images) is an :class:`InputError`."""
    if camera_info_topic is not None and not want_camera:
        raise InputError("--camera and --camera-info-topic both give the intrinsics: give "
                         "one")
    path = _bag_path(Path(bag), notes)
    reader = _reader(path)
    try:
        topics = reader.topics
        name = _find_topic(path, topics, topic, (IMAGE, COMPRESSED), "--topic")
        info: _Info | None = None
        if want_camera:
            if camera_info_topic is not None:
                info_topic = _find_topic(path, topics, camera_info_topic, (CAMERA_INFO,),
                                         "--camera-info-topic")
            else:
                info_topic = camera_info_beside(name)
                found = topics.get(info_topic)
                if found is None or found.msgtype != CAMERA_INFO or found.msgcount == 0:
                    notes.append(f"{path}: no camera_info at {info_topic} (the bag's "
                                 f"CameraInfo topics: {_topic_list(topics, (CAMERA_INFO,))}"
                                 "; --camera-info-topic picks one): the intrinsics are "
                                 "estimated from the views")
                    info_topic = ""
            if info_topic:
                info = _first_info(reader, path, info_topic, _is_rectified(name))
                if info.camera is None:
                    notes.append(f"{path}: {info_topic}: K is all zero (an uncalibrated "
                                 "camera): the intrinsics are estimated from the views")
                    info = None
        expected = -(-topics[name].msgcount // every)
        if max_rate is not None:  # at most: the bag's duration at that rate
            expected = min(expected, int(reader.duration / 1e9 * max_rate) + 1)
    finally:
        reader.close()
    camera, camera_from = None, ""
    if info is not None and info.camera is not None:
        camera = info.camera
        part = "P: a rectified image" if _is_rectified(name) else "K and D"
        camera_from = (f"{info.topic} ({camera.model} {camera.width}x{camera.height}, from "
                       f"its {part})")
    return FrameSource(lambda: _bag_frames(path, name, notes, every, max_rate, info),
                       notes, expected, camera, camera_from)


def _bag_frames(path: Path, topic: str, notes: list[str], every: int,
                max_rate: float | None, info: _Info | None) -> Iterator[Raw]:
    """The image messages, thinned (every ``every``-th, then none closer than 1 /
    ``max_rate`` s by recording time to the last kept), decoded; the camera_info messages
    read in the same pass (the same chunks) and checked against the first."""
    reader = _reader(path)
    period = 0 if max_rate is None else round(1e9 / max_rate)
    unset = False
    k = -1
    last: int | None = None
    camera = None if info is None else info.camera
    try:
        topics = {topic} | ({info.topic} if info is not None else set())
        conns = [c for c in reader.connections if c.topic in topics]
        messages = reader.messages(connections=conns)
        while True:
            try:
                item = next(messages, None)
            except Exception as e:  # a damaged chunk or page: the container is broken
                raise InputError(f"{path}: {topic}: reading stopped after {k + 1} message(s) "
                                 f"({first_line(e)[:200]})") from None
            if item is None:
                break
            conn, t, raw = item
            if info is not None and conn.topic == info.topic:
                where = f"{path}: {info.topic}"
                if _info_fields(_deserialized(reader, raw, conn.msgtype, where)) != info.fields:
                    raise InputError(f"{where}: the camera_info changes at {t} ns (the camera "
                                     "was recalibrated during the recording?): give --camera")
                continue
            k += 1
            if k % every or (last is not None and 0 <= t - last < period):
                continue
            last = t
            try:
                msg = _deserialized(reader, raw, conn.msgtype, f"{path}: {topic} at {t} ns")
            except _CorruptMessageError as e:
                notes.append(f"{e}: skipped")
                yield str(t), str(path), f"{topic} at {t} ns", None
                continue
            stamp = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
            if stamp == 0:
                stamp = t
                if not unset:
                    unset = True
                    notes.append(f"{path}: {topic}: header stamps unset: frames named by "
                                 "the recording time")
            where = f"{topic} at {stamp} ns"
            img = image_from_message(msg, where, notes)
            if img is not None and camera is not None and \
                    (img.shape[1], img.shape[0]) != (camera.width, camera.height):
                raise InputError(f"{path}: {where}: the image is {img.shape[1]}x{img.shape[0]}"
                                 f" px but the camera_info is {camera.width}x{camera.height}:"
                                 " intrinsics of another resolution (binning or an ROI?); "
                                 "give --camera")
            yield str(stamp), str(path), where, img
    finally:
        reader.close()


def image_from_message(msg: Any, where: str, notes: list[str] | None) -> NDArray | None:
    """The pixels of a ``sensor_msgs/Image`` (grey, 8 or 16 bit) or ``CompressedImage``
    (as decoded: grey, BGR or BGRA, as an image file would be); ``None`` for a frame that
    does not decode (noted). An encoding detect does not read is an :class:`InputError`."""
    if hasattr(msg, "format"):  # CompressedImage
        if "compressedDepth" in msg.format:
            raise InputError(f"{where}: '{msg.format}' is a depth image, not one to detect a "
                             "target in")
        with _decoder_messages(where, notes):
            img = cv2.imdecode(np.frombuffer(msg.data, np.uint8), cv2.IMREAD_UNCHANGED)
        if img is None and notes is not None:
            notes.append(f"{where}: the compressed frame ({msg.format or 'no format'}, "
                         f"{len(msg.data)} bytes) does not decode: skipped")
        return img
    from rosbags.image import ImageError, message_to_cvimage
    from rosbags.image.image import to_cvtype

    try:
        _, _, typestr, nchan = to_cvtype(msg.encoding)
    except ImageError:
        typestr, nchan = "", 0
    generic = msg.encoding[:1].isdigit()
    if typestr not in ("uint8", "uint16") or (generic and nchan != 1) \
            or msg.encoding in ("nv12", "nv21"):
        raise InputError(f"{where}: encoding '{msg.encoding}' is not one detect reads "
                         f"({READ_ENCODINGS})")
    row = msg.width * nchan * np.dtype(typestr).itemsize
    data = np.asarray(msg.data, dtype=np.uint8)
    if msg.step < row or data.size < msg.step * (msg.height - 1) + row or msg.height < 1:
        if notes is not None:
            notes.append(f"{where}: {data.size} bytes cannot hold a {msg.width}x{msg.height} "
                         f"{msg.encoding} image with rows of {msg.step} bytes: skipped")
        return None
    if msg.step != row or data.size != row * msg.height:  # padded rows: pack them
        rows = np.lib.stride_tricks.as_strided(data, (msg.height, row), (msg.step, 1))
        msg = replace(msg, data=np.ascontiguousarray(rows).ravel(), step=row)
    return message_to_cvimage(msg, "mono16" if typestr == "uint16" else "mono8")


def _camera_info_fields(camera: Camera) -> dict[str, Any]:
    """``K``, ``D``, ``distortion_model`` of a PINHOLE / OPENCV / FULL_OPENCV /
    OPENCV_FISHEYE camera, as ROS writes them."""
    models = {"PINHOLE": ("plumb_bob", 5), "OPENCV": ("plumb_bob", 5),
              "FULL_OPENCV": ("rational_polynomial", 8), "OPENCV_FISHEYE": ("equidistant", 4)}
    if camera.model not in models:
        raise InputError(f"a {camera.model} camera has no ROS camera_info form here")
    model, n = models[camera.model]
    fx, fy, cx, cy, *dist = camera.params
    D = np.zeros(n)
    D[:len(dist)] = dist
    K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
    return {"K": K, "D": D, "distortion_model": model}


def write_image_bag(path: str | Path, images: Sequence[NDArray], topic: str, *,
                    storage: str = "ros1", encoding: str = "mono8",
                    compressed: str | None = None, stamps_ns: Sequence[int] | None = None,
                    camera: Camera | Sequence[Camera] | None = None,
                    camera_info_topic: str | None = None) -> None:
    """A bag of ``images`` on ``topic`` (for tests, benchmarks and examples): ``storage``
    ``ros1`` (a ``.bag`` file), ``sqlite`` or ``mcap`` (a ROS 2 bag folder); each image is
    a raw ``sensor_msgs/Image`` whose pixels are already in ``encoding``, or with
    ``compressed`` (``jpeg`` / ``png``) a ``CompressedImage`` of it; ``stamps_ns``: header
    stamps and recording times (default: 10 Hz from 1 s); ``camera`` (or one per image): a
    ``camera_info`` beside each image on ``camera_info_topic`` (default: by ROS naming)."""
    from rosbags.rosbag1 import Writer as Writer1
    from rosbags.rosbag2 import StoragePlugin
    from rosbags.rosbag2 import Writer as Writer2
    from rosbags.typesys import Stores, get_typestore

    path = Path(path)
    ros1 = storage == "ros1"
    if storage not in ("ros1", "sqlite", "mcap"):
        raise InputError(f"storage: 'ros1', 'sqlite' or 'mcap', not {storage!r}")
    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.LATEST)
    types = store.types
    stamps = list(stamps_ns) if stamps_ns is not None else \
        [1_000_000_000 + 100_000_000 * k for k in range(len(images))]
    writer = Writer1(path) if ros1 else Writer2(
        path, version=9,
        storage_plugin=StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3)

    def header(t: int) -> Any:
        stamp = types["builtin_interfaces/msg/Time"](sec=t // 1_000_000_000,
                                                      nanosec=t % 1_000_000_000)
        extra = {"seq": 0} if ros1 else {}
        return types["std_msgs/msg/Header"](stamp=stamp, frame_id="camera", **extra)

    def serialize(msg: Any) -> bytes:
        return store.serialize_ros1(msg, msg.__msgtype__) if ros1 \
            else store.serialize_cdr(msg, msg.__msgtype__)

    with writer:
        kind = IMAGE if compressed is None else COMPRESSED
        image_conn = writer.add_connection(topic, kind, typestore=store)
        info_conn = None
        cameras = [camera] * len(images) if camera is None or isinstance(camera, Camera) \
            else list(camera)
        if camera is not None:
            info_conn = writer.add_connection(camera_info_topic or camera_info_beside(topic),
                                              CAMERA_INFO, typestore=store)
            cased = str.upper if ros1 else str.lower
            roi = types["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0,
                                                            width=0, do_rectify=False)
        for img, t, cam in zip(images, stamps, cameras, strict=True):
            if compressed is None:
                nbytes = img.dtype.itemsize * (img.shape[2] if img.ndim == 3 else 1)
                msg = types[IMAGE](header=header(t), height=img.shape[0], width=img.shape[1],
                                   encoding=encoding, is_bigendian=0,
                                   step=img.shape[1] * nbytes,
                                   data=np.ascontiguousarray(img).view(np.uint8).ravel())
            else:
                ok, buf = cv2.imencode(".jpg" if compressed == "jpeg" else ".png", img)
                if not ok:
                    raise InputError(f"{topic}: cannot encode a {img.shape} image as "
                                     f"{compressed}")
                msg = types[COMPRESSED](header=header(t), format=compressed,
                                        data=np.asarray(buf, np.uint8).ravel())
            writer.write(image_conn, t, serialize(msg))
            if info_conn is not None:
                f = _camera_info_fields(cam)
                P = np.hstack([f["K"], np.zeros((3, 1))])
                info = types[CAMERA_INFO](
                    header=header(t), height=cam.height, width=cam.width,
                    distortion_model=f["distortion_model"], binning_x=0, binning_y=0, roi=roi,
                    **{cased("D"): f["D"], cased("K"): f["K"].ravel(),
                       cased("R"): np.eye(3).ravel(), cased("P"): P.ravel()})
                writer.write(info_conn, t, serialize(info))
