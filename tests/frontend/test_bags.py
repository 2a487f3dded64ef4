"""ROS bags as input: ``detect --bag`` gives the observations ``detect`` gives on the same
frames as files (ROS 1, ROS 2 sqlite and MCAP; raw and compressed; with camera_info)."""

import json

import cv2
import numpy as np
import pytest
from scenes import CAM, board_scene, chessboard_texture, render_plane

from mirror_factors.apps.cli import main
from mirror_factors.core.cameras import Camera
from mirror_factors.errors import InputError
from mirror_factors.frontend.bags import (
    camera_from_info,
    camera_info_beside,
    image_from_message,
    open_bag,
    write_image_bag,
)
from mirror_factors.frontend.frames import open_source, to_gray

COLS, ROWS, SQUARE, PX = 7, 6, 0.03, 40
STAMPS = [1_700_000_000_000_000_000 + 250_000_000 * k for k in range(4)]
# the rendered frames at half size (lean), and a camera for them with some distortion
HALF = Camera("OPENCV", CAM.width // 2, CAM.height // 2,
              (*(np.array(CAM.params) / 2), -0.02, 0.01, 0.0, 0.0))


@pytest.fixture(scope="module")
def rendered():
    """Four grey frames of the chessboard, each through another mirror pose (half size)."""
    _, sc = board_scene(COLS, ROWS, SQUARE, 4, seed=9)
    tex = chessboard_texture(COLS, ROWS, PX)
    origin = np.array([2 * PX, 2 * PX]) / (PX / SQUARE)
    return [cv2.resize(render_plane(tex, PX / SQUARE, origin, sc, j), (HALF.width, HALF.height),
                       interpolation=cv2.INTER_AREA) for j in range(4)]


def _detect(args, out):
    assert main(["detect", *args, "--chessboard", f"{COLS}x{ROWS}", "--square", "30",
                 "--units", "mm", "-o", str(out)]) == 0
    return json.loads(out.read_text())


def _bag_and_files(tmp_path, rendered, storage, kind, with_info):
    """The frames as a bag (``kind``: an encoding, or jpeg / png compressed) and as files
    (the compressed bytes as they are, raw pixels as PNG): (folder, bag, topic)."""
    compressed = kind if kind in ("jpeg", "png") else None
    if kind == "mono16":
        images = [g.astype(np.uint16) * 256 + 3 for g in rendered]
    elif kind in ("bgr8", "rgb8"):
        images = [cv2.cvtColor(g, cv2.COLOR_GRAY2BGR if kind == "bgr8" else cv2.COLOR_GRAY2RGB)
                  for g in rendered]
    else:  # mono8, compressed, and bayer_*: a grey scene's mosaic is the grey image itself
        images = rendered
    folder = tmp_path / "frames"
    folder.mkdir()
    for k, img in enumerate(images):
        suffix = ".jpg" if kind == "jpeg" else ".png"
        (folder / f"f{k}{suffix}").write_bytes(cv2.imencode(suffix, img)[1].tobytes())
    topic = "/cam0/image_raw" + ("/compressed" if compressed else "")
    bag = tmp_path / ("run.bag" if storage == "ros1" else "run")
    write_image_bag(bag, images, topic, storage=storage, encoding=kind, compressed=compressed,
                    stamps_ns=STAMPS, camera=HALF if with_info else None)
    return folder, bag, topic


VARIANTS = [("ros1", "mono8", True), ("sqlite", "jpeg", True), ("mcap", "png", False),
            ("mcap", "mono16", True), ("sqlite", "rgb8", False), ("ros1", "bayer_rggb8", True)]


@pytest.mark.parametrize("storage, kind, with_info", VARIANTS)
def test_bag_frames_are_the_files_frames(tmp_path, rendered, storage, kind, with_info):
    folder, bag, topic = _bag_and_files(tmp_path, rendered, storage, kind, with_info)
    notes = []
    files = list(open_source([str(folder)], notes))
    source = open_source([], notes, bag=str(bag), topic=topic)
    bagged = list(source)
    assert notes == ([] if with_info else [
        f"{bag}: no camera_info at /cam0/camera_info (the bag's CameraInfo topics: none; "
        "--camera-info-topic picks one): the intrinsics are estimated from the views"])
    assert [name for name, _, _ in bagged] == [str(t) for t in STAMPS]
    assert {path for _, path, _ in bagged} == {str(bag)}
    assert source.camera == (HALF if with_info else None)
    for (_, _, a), (_, _, b) in zip(bagged, files, strict=True):
        if kind.startswith("bayer"):  # demosaiced: a slight blur at the edges
            assert np.abs(a.astype(int) - b).mean() < 2.0
        else:
            assert np.array_equal(a, b)


@pytest.mark.parametrize("storage, kind, with_info", VARIANTS[:3])
def test_detect_bag_gives_the_observations_of_the_files(tmp_path, rendered, storage, kind,
                                                         with_info, capsys):
    folder, bag, topic = _bag_and_files(tmp_path, rendered, storage, kind, with_info)
    camera_args = []
    if with_info:  # the camera_info's camera as a file, for the files
        (tmp_path / "cam.json").write_text(json.dumps({"camera": HALF.to_dict()}))
        camera_args = ["--camera", str(tmp_path / "cam.json")]
    files = _detect([str(folder), *camera_args], tmp_path / "files.json")
    bagged = _detect(["--bag", str(bag), "--topic", topic], tmp_path / "bag.json")
    if with_info:
        assert "intrinsics from /cam0/camera_info (OPENCV 512x384" in capsys.readouterr().out
    assert [img["name"] for img in bagged["images"]] == [str(t) for t in STAMPS]
    assert {img["path"] for img in bagged["images"]} == {bag.name}
    assert bagged["camera"] == files["camera"]
    # camera_info: the camera as given; none: Zhang's estimate, to refine, as for files
    assert ("refine_intrinsics" in bagged) == ("refine_intrinsics" in files) != with_info
    assert len(bagged["images"]) == len(files["images"]) == 4
    for a, b in zip(bagged["images"], files["images"], strict=True):
        assert a["observations"] == b["observations"]


def test_encodings_decode_as_files_do(tmp_path):
    from rosbags.typesys import Stores, get_typestore

    types = get_typestore(Stores.LATEST).types
    rng = np.random.default_rng(1)
    grey = rng.integers(0, 255, (40, 50), dtype=np.uint8)
    colour = rng.integers(0, 255, (40, 50, 3), dtype=np.uint8)

    def message(pixels, encoding, pad=0):
        rows = pixels.reshape(pixels.shape[0], -1).view(np.uint8)
        rows = np.pad(rows, ((0, 0), (0, pad)))
        header = types["std_msgs/msg/Header"](
            stamp=types["builtin_interfaces/msg/Time"](sec=1, nanosec=0), frame_id="c")
        return types["sensor_msgs/msg/Image"](
            header=header, height=pixels.shape[0], width=pixels.shape[1], encoding=encoding,
            is_bigendian=0, step=rows.shape[1], data=rows.ravel())

    def file_grey(pixels):  # what detect makes of the same pixels in an image file
        cv2.imwrite(str(tmp_path / "f.png"), pixels)
        return to_gray(cv2.imread(str(tmp_path / "f.png"), cv2.IMREAD_UNCHANGED))

    deep = grey.astype(np.uint16) * 200
    for pixels, encoding, want in ((grey, "mono8", grey), (grey, "8UC1", grey),
                                   (colour, "bgr8", file_grey(colour)),
                                   (colour[..., ::-1].copy(), "rgb8", file_grey(colour)),
                                   (deep, "mono16", file_grey(deep)),
                                   (deep, "16UC1", file_grey(deep))):
        for pad in (0, 3):  # rows padded to an alignment are packed first
            got = to_gray(image_from_message(message(pixels, encoding, pad), "t", []))
            assert np.array_equal(got, want), (encoding, pad)
    # a Bayer mosaic of a red-orange scene: ROS's pattern names (rggb: red at the top-left)
    # must map to OpenCV's (named by the second row); swapped red and blue would be 87
    bgr = np.zeros((40, 50, 3), np.uint8)
    bgr[...] = (20, 100, 200)
    mosaic = np.empty((40, 50), np.uint8)
    mosaic[0::2, 0::2], mosaic[1::2, 1::2] = 200, 20  # red, blue
    mosaic[0::2, 1::2] = mosaic[1::2, 0::2] = 100  # green
    got = image_from_message(message(mosaic, "bayer_rggb8"), "t", [])
    want = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)  # 121
    assert np.abs(got[2:-2, 2:-2].astype(int) - want[2:-2, 2:-2]).max() <= 1
    notes = []
    short = message(grey, "mono8")
    short.data = short.data[:-10]
    assert image_from_message(short, "/cam at 5 ns", notes) is None
    assert "/cam at 5 ns: 1990 bytes cannot hold a 50x40 mono8 image" in notes[0]
    with pytest.raises(InputError, match="encoding '32FC1' is not one detect reads"):
        image_from_message(message(grey.astype(np.float32), "32FC1"), "t", [])


def test_camera_info_models_fields_and_naming():
    from rosbags.typesys import Stores, get_typestore

    assert camera_info_beside("/cam0/image_raw") == "/cam0/camera_info"
    assert camera_info_beside("/cam0/image_raw/compressed") == "/cam0/camera_info"
    assert camera_info_beside("/image") == "/camera_info"
    K = [600.0, 0, 320, 0, 610, 240, 0, 0, 1]
    P = [580.0, 0, 330, 0, 0, 590, 245, 0, 0, 0, 1, 0]
    for store, upper in ((Stores.ROS1_NOETIC, True), (Stores.LATEST, False)):
        types = get_typestore(store).types

        def info(model, D, K=K, types=types, upper=upper):
            case = str.upper if upper else str.lower
            fields = {case("D"): np.array(D, float), case("K"): np.array(K, float),
                      case("R"): np.eye(3).ravel(), case("P"): np.array(P, float)}
            return types["sensor_msgs/msg/CameraInfo"](
                header=None, height=480, width=640, distortion_model=model, binning_x=0,
                binning_y=0, roi=None, **fields)

        cam = camera_from_info(info("plumb_bob", [0.1, -0.2, 0.001, 0.002, 0.0]), "ci")
        assert cam.model == "OPENCV" and cam.params == (600, 610, 320, 240, 0.1, -0.2, 0.001,
                                                        0.002)
        cam = camera_from_info(info("rational_polynomial", [0.1, 0, 0, 0, 0, 0.05, 0, 0]),
                               "ci")
        assert cam.model == "FULL_OPENCV" and cam.params[9] == 0.05
        cam = camera_from_info(info("equidistant", [0.1, 0.01, 0, 0]), "ci")
        assert cam.model == "OPENCV_FISHEYE" and cam.params[4:] == (0.1, 0.01, 0, 0)
        # a rectified image: P's pinhole, the distortion already removed
        cam = camera_from_info(info("plumb_bob", [0.1, 0, 0, 0, 0]), "ci", rectified=True)
        assert cam.model == "PINHOLE" and cam.params == (580, 590, 330, 245)
        assert camera_from_info(info("plumb_bob", [], K=[0.0] * 9), "ci") is None
        with pytest.raises(InputError, match="distortion_model 'fov'"):
            camera_from_info(info("fov", [0.1]), "ci")


def test_a_ros2_camera_info_echoed_to_a_file_is_a_camera_file(tmp_path):
    from mirror_factors.io.camera_files import read_camera

    (tmp_path / "info.yaml").write_text(
        "header:\n  stamp: {sec: 1, nanosec: 0}\n  frame_id: cam\nheight: 480\nwidth: 640\n"
        "distortion_model: plumb_bob\nd: [0.1, -0.2, 0.0, 0.0, 0.0]\n"
        "k: [600.0, 0.0, 320.0, 0.0, 610.0, 240.0, 0.0, 0.0, 1.0]\n"
        "r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]\n"
        "p: [600.0, 0.0, 320.0, 0.0, 0.0, 610.0, 240.0, 0.0, 0.0, 0.0, 1.0, 0.0]\n"
        "binning_x: 0\nbinning_y: 0\n")
    cam = read_camera(tmp_path / "info.yaml")
    assert cam.model == "OPENCV" and cam.params == (600, 610, 320, 240, 0.1, -0.2, 0, 0)


def test_bag_errors_are_one_line_and_corrupt_frames_are_skipped(tmp_path, capsys):
    rng = np.random.default_rng(2)
    frames = [rng.integers(0, 255, (48, 64), dtype=np.uint8) for _ in range(10)]
    stamps = [2_000_000_000 + 100_000_000 * k for k in range(10)]
    bag = tmp_path / "run.bag"
    write_image_bag(bag, frames, "/cam0/image_raw/compressed", compressed="png",
                    stamps_ns=stamps, camera=Camera("PINHOLE", 64, 48, (50, 50, 32, 24)))
    # a corrupt frame (its bytes overwritten in the file): a note naming its time
    raw = bytearray(bag.read_bytes())
    png = cv2.imencode(".png", frames[3])[1].tobytes()
    at = raw.find(png)
    raw[at:at + len(png)] = bytes(len(png))
    bag.write_bytes(bytes(raw))
    notes = []
    source = open_bag(bag, "/cam0/image_raw/compressed", notes)
    assert source.camera.params == (50, 50, 32, 24) and source.expected == 10
    assert [name for name, _, _ in source] == [str(t) for k, t in enumerate(stamps) if k != 3]
    assert any(f"at {stamps[3]} ns: the compressed frame (png" in n for n in notes)
    # every N-th message, then at most HZ frames a second (by the recording time)
    pick = open_bag(bag, "/cam0/image_raw/compressed", [], every=2, max_rate=3.0)
    assert [name for name, _, _ in pick] == [str(stamps[k]) for k in (0, 4, 8)]
    out = tmp_path / "obs.json"
    cases = [
        (["--bag", str(bag), "--topic", "/cam1/image_raw"],
         "no topic /cam1/image_raw (the bag's Image or CompressedImage topics: "
         "/cam0/image_raw/compressed (CompressedImage, 10 messages))"),
        (["--bag", str(bag)], "--bag needs --topic"),
        (["--bag", str(bag), "--topic", "/cam0/camera_info"],
         "/cam0/camera_info carries sensor_msgs/msg/CameraInfo, not Image or CompressedImage"),
        (["--bag", str(tmp_path / "none.bag"), "--topic", "/x"], "no such bag"),
        (["--bag", str(tmp_path / "obs_in.json"), "--topic", "/x"], "not a ROS bag"),
        (["--bag", str(tmp_path / "junk.bag"), "--topic", "/x"], "not a ROS bag rosbags can"),
        (["--bag", str(bag), "--topic", "/cam0/image_raw/compressed", "--camera-info-topic",
          "/cam9/camera_info"], "no topic /cam9/camera_info (the bag's CameraInfo topics: "
         "/cam0/camera_info (CameraInfo, 10 messages))"),
        (["--bag", str(bag), "--topic", "/cam0/image_raw/compressed", "--every", "0"],
         "--every takes a whole number"),
        ([str(tmp_path), "--bag", str(bag), "--topic", "/x"], "give images or --bag"),
        (["--bag", str(bag), "--topic", "/cam0/image_raw/compressed", "--camera",
          str(tmp_path / "cam.json"), "--camera-info-topic", "/cam0/camera_info"],
         "--camera and --camera-info-topic both give the intrinsics"),
    ]
    (tmp_path / "cam.json").write_text(json.dumps({"camera": HALF.to_dict()}))
    (tmp_path / "obs_in.json").write_text("{}")
    (tmp_path / "junk.bag").write_bytes(b"#ROSBAG V2.0\n" + bytes(100))
    for args, message in cases:
        assert main(["detect", *args, "--chessboard", "7x6", "-o", str(out)]) == 2, args
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and message in err, (args, err)
        assert not out.exists()
    # a camera_info of another size than the images: an error, as for a camera file
    small = tmp_path / "small"
    write_image_bag(small, frames[:2], "/cam/image_raw", storage="mcap",
                    camera=Camera("PINHOLE", 640, 480, (500, 500, 320, 240)))
    assert main(["detect", "--bag", str(small), "--topic", "/cam/image_raw",
                 "--chessboard", "7x6", "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert "the image is 64x48 px but the camera_info is 640x480" in err and not out.exists()
    # a camera_info that changes during the recording (checked in the images' pass)
    moved = tmp_path / "moved.bag"
    cams = [Camera("PINHOLE", 64, 48, (50, 50, 32, 24 + (k > 6))) for k in range(10)]
    write_image_bag(moved, frames, "/cam/image_raw", stamps_ns=stamps, camera=cams)
    source = open_bag(moved, "/cam/image_raw", [])
    assert source.camera == cams[0]
    with pytest.raises(InputError, match=f"camera_info changes at {stamps[7]} ns"):
        list(source)
