"""`detect` on rendered frames and videos: chessboards, KLT and ArUco fiducials."""

import json

import cv2
import numpy as np
import pytest
from scenes import CAM, board_scene, chessboard_texture, facing_scene, render_plane

from mirror_factors.apps.cli import main
from mirror_factors.core.cameras import Camera
from mirror_factors.core.geometry import reflect_points, transform_points
from mirror_factors.errors import InputError
from mirror_factors.frontend.detect import detect_chessboard
from mirror_factors.frontend.rendering import Board, Scene, render_capture
from mirror_factors.frontend.targets import ChessboardTarget


def test_detect_cli_chessboard(tmp_path):
    cols, rows, square, px = 7, 6, 0.03, 40
    target, sc = board_scene(cols, rows, square, 5, seed=9)
    tex = chessboard_texture(cols, rows, px)
    origin = np.array([2 * px, 2 * px]) / (px / square)
    for j in range(5):
        cv2.imwrite(str(tmp_path / f"img{j}.png"), render_plane(tex, px / square, origin, sc, j))
    (tmp_path / "cam.json").write_text(json.dumps({"camera": CAM.to_dict()}))
    out = tmp_path / "obs.json"
    assert main(["detect", str(tmp_path), "--camera", str(tmp_path / "cam.json"),
                 "--chessboard", f"{cols}x{rows}", "--square", str(square), "-o",
                 str(out)]) == 0
    data = json.loads(out.read_text())
    assert len(data["images"]) == 5 and data["images"][0]["path"] == "img0.png"
    got = np.array(list(data["images"][2]["observations"].values()))
    want = np.array([sc.observations[2][pid] for pid in target.ids])
    assert np.abs(got - want).max() < 1.0 and np.sqrt(np.mean((got - want) ** 2)) < 0.3
    assert main(["calibrate", str(out), "-o", str(tmp_path / "res.json")]) == 0
    res = json.loads((tmp_path / "res.json").read_text())
    t = np.array(res["cam_from_base"]["translation"])
    assert np.linalg.norm(t - sc.cam_from_base.translation()) < 0.01
    assert main(["report", str(tmp_path / "res.json"), str(out), "-o",
                 str(tmp_path / "rep")]) == 0
    assert (tmp_path / "rep" / "report.md").exists()
    assert len(list((tmp_path / "rep").glob("overlay_*.png"))) == 5
    # bad inputs: one line, exit 2
    assert main(["detect", str(tmp_path / "nothing*.png"), "--camera",
                 str(tmp_path / "cam.json"), "--chessboard", "7x6", "-o",
                 str(tmp_path / "o2.json")]) == 2
    assert main(["detect", str(tmp_path), "--camera", str(tmp_path / "cam.json"),
                 "--chessboard", "7by6", "-o", str(tmp_path / "o2.json")]) == 2
    assert not (tmp_path / "o2.json").exists()
    # no intrinsics: Zhang's method on the mirror views, then calibrate refines them
    nocam = tmp_path / "obs_nocam.json"
    assert main(["detect", str(tmp_path), "--chessboard", f"{cols}x{rows}", "--square",
                 str(square), "-o", str(nocam)]) == 0
    data = json.loads(nocam.read_text())
    assert data["refine_intrinsics"] == ["focal", "principal", "distortion"]
    f0 = data["camera"]["params"][0]
    assert abs(f0 - CAM.params[0]) < 0.05 * CAM.params[0]  # Zhang's start
    assert main(["calibrate", str(nocam), "-o", str(tmp_path / "res_nocam.json")]) == 0
    res = json.loads((tmp_path / "res_nocam.json").read_text())
    f = res["camera"]["params"][0]
    assert abs(f - CAM.params[0]) < max(res["camera_sigma3"][0], 1e-9)  # inside 3-sigma
    t = np.array(res["cam_from_base"]["translation"])
    assert np.all(np.abs(t - sc.cam_from_base.translation())
                  < np.array(res["sigma3"]["translation"]))


def test_transform_points_helper_consistency():
    _, sc = board_scene(4, 3, 0.05, 3, seed=1)
    p = transform_points(sc.cam_from_base, np.zeros((1, 3)))
    assert np.allclose(p[0], sc.cam_from_base.translation())


def test_detect_cli_fiducials_in_a_video(tmp_path):
    """Three fiducials rendered as blobs in a video of a smoothly moving mirror, tracked."""
    from mirror_factors.core.simulation import mirror_normal

    pts = np.array([[0.0, 0.0, 0.0], [0.12, 0.0, 0.0], [0.0, 0.1, 0.0]])
    sc = facing_scene(pts, 3, seed=4, rotation_deg=8.0)
    p_cam = transform_points(sc.cam_from_base, pts)
    truth = []
    for k in range(40):
        a, b = np.radians(8.0 * np.sin(0.15 * k)), np.radians(6.0 * np.cos(0.1 * k))
        truth.append(CAM.pixels_from_points(reflect_points(p_cam, mirror_normal(a, b), 0.6)))
    video = tmp_path / "run.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10,
                             (CAM.width, CAM.height), False)
    assert writer.isOpened()
    for uv in truth:
        img = np.full((CAM.height, CAM.width), 20, np.uint8)
        for q in uv:
            cv2.circle(img, tuple(int(round(v * 16)) for v in q), 7 * 16, 235, -1,
                       cv2.LINE_AA, shift=4)
        writer.write(cv2.GaussianBlur(img, (7, 7), 2.0))
    writer.release()
    (tmp_path / "fid.json").write_text(json.dumps({
        "points": {f"F{i + 1}": p.tolist() for i, p in enumerate(pts)},
        "first_frame": {f"F{i + 1}": uv.tolist() for i, uv in enumerate(truth[0])}}))
    (tmp_path / "cam.json").write_text(json.dumps({"camera": CAM.to_dict()}))
    out = tmp_path / "obs.json"
    assert main(["detect", str(video), "--camera", str(tmp_path / "cam.json"), "--fiducials",
                 str(tmp_path / "fid.json"), "-o", str(out)]) == 0
    data = json.loads(out.read_text())
    assert len(data["images"]) == 40 and data["images"][0]["path"] == "run.avi"
    errs = [np.linalg.norm(np.array(img["observations"][f"F{i + 1}"]) - truth[k][i])
            for k, img in enumerate(data["images"]) for i in range(3)]
    assert np.median(errs) < 0.5 and max(errs) < 1.5


def test_detect_cli_aruco_fiducials_reacquired_after_loss(tmp_path):
    """Four ArUco markers on the body, seen through a moving mirror in a video: detected in
    the flipped first frame, tracked by KLT, all lost over two blank frames and one covered
    over two others while the rest stay tracked; each is detected again after."""
    from types import SimpleNamespace

    from mirror_factors.core.geometry import plane_from_normal_distance
    from mirror_factors.core.simulation import mirror_normal

    px_per_unit, side = 1000, 40  # texture pixels per metre, marker side (texture pixels)
    tex = np.full((180, 200), 255, np.uint8)
    aruco = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
    corners = [(10, 10), (130, 10), (10, 110), (130, 110)]  # first pixel (column, row)
    for mid, (c0, r0) in zip((3, 7, 11, 15), corners, strict=True):
        tex[r0:r0 + side, c0:c0 + side] = cv2.aruco.generateImageMarker(aruco, mid, side)
    # texture pixel (c, r) is centred on the board point (c, r) / px_per_unit
    pts = np.array([[(c0 + (side - 1) / 2) / px_per_unit, (r0 + (side - 1) / 2) / px_per_unit,
                     0.0] for c0, r0 in corners])
    sc = facing_scene(pts, 3, seed=4, rotation_deg=8.0)
    p_cam = transform_points(sc.cam_from_base, pts)
    video = tmp_path / "run.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10,
                             (CAM.width, CAM.height), False)
    truth = []
    for k in range(30):
        a, b = np.radians(8.0 * np.sin(0.15 * k)), np.radians(6.0 * np.cos(0.1 * k))
        n = mirror_normal(a, b)
        truth.append(CAM.pixels_from_points(reflect_points(p_cam, n, 0.6)))
        view = SimpleNamespace(cam_from_base=sc.cam_from_base,
                               mirrors=[plane_from_normal_distance(n, 0.6)])
        shown = tex.copy()
        if k in (20, 21):  # F4's marker covered
            shown[110:150, 130:170] = 255
        img = render_plane(shown, px_per_unit, np.zeros(2), view, 0)
        writer.write(np.zeros_like(img) if k in (12, 13) else img)
    writer.release()
    (tmp_path / "fid.json").write_text(json.dumps({
        "points": {f"F{i + 1}": p.tolist() for i, p in enumerate(pts)},
        "aruco": {"dictionary": "DICT_4X4_50",
                  "markers": {"F1": 3, "F2": 7, "F3": 11, "F4": 15}}}))
    (tmp_path / "cam.json").write_text(json.dumps({"camera": CAM.to_dict()}))
    out = tmp_path / "obs.json"
    assert main(["detect", str(video), "--camera", str(tmp_path / "cam.json"), "--fiducials",
                 str(tmp_path / "fid.json"), "-o", str(out)]) == 0
    data = json.loads(out.read_text())
    frames = [int(img["name"].rsplit("_", 1)[1]) for img in data["images"]]
    assert frames == [k for k in range(30) if k not in (12, 13)]  # the blank ones dropped
    seen = {k: set(img["observations"]) for k, img in zip(frames, data["images"], strict=True)}
    assert all(seen[k] == {"F1", "F2", "F3"} for k in (20, 21))
    assert all(len(seen[k]) == 4 for k in frames if k not in (20, 21))  # F4 back at 22
    errs = [np.linalg.norm(np.array(img["observations"][pid]) - truth[k][int(pid[1]) - 1])
            for k, img in zip(frames, data["images"], strict=True)
            for pid in img["observations"]]
    assert np.median(errs) < 0.5 and max(errs) < 1.5
    (tmp_path / "bad.json").write_text(json.dumps({
        "points": {"F1": [0, 0, 0]}, "aruco": {"dictionary": "DICT_4X4_50",
                                               "markers": {"F9": 3}}}))
    assert main(["detect", str(video), "--camera", str(tmp_path / "cam.json"), "--fiducials",
                 str(tmp_path / "bad.json"), "-o", str(tmp_path / "o2.json")]) == 2
    spec = json.loads((tmp_path / "fid.json").read_text())
    spec["aruco"]["dictionary"] = "DICT_NONE_SUCH"
    (tmp_path / "bad.json").write_text(json.dumps(spec))
    assert main(["detect", str(video), "--camera", str(tmp_path / "cam.json"), "--fiducials",
                 str(tmp_path / "bad.json"), "-o", str(tmp_path / "o2.json")]) == 2
    assert not (tmp_path / "o2.json").exists()


def test_detect_skips_frames_too_small_to_show_a_target(tmp_path, capsys):
    """A 1x1 image was an internal error (OpenCV's adaptive threshold asserts); now it is
    skipped with a note, and a run with nothing else says why nothing was found."""
    tiny = tmp_path / "tiny.png"
    cv2.imwrite(str(tiny), np.zeros((1, 1), np.uint8))
    out = tmp_path / "obs.json"
    assert main(["detect", str(tiny), "--chessboard", "7x6", "--square", "25", "-o",
                 str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "1x1 px is too small" in err and not out.exists()


def _capture(tmp_path, n_views=5):
    """A 640x480 capture of a 7x5-corner (8x6-square) board, its frames written as PNG."""
    cam = Camera("PINHOLE", 640, 480, (540.0, 540.0, 319.5, 239.5))
    cap = render_capture(cam, Board(7, 5, 0.03), n_views, seed=4,
                         scene=Scene(board_fraction=0.45))
    for k, v in enumerate(cap.views):
        cv2.imwrite(str(tmp_path / f"f{k}.png"), v.image)
    (tmp_path / "cam.json").write_text(json.dumps({"camera": cam.to_dict()}))
    return cap


def test_squares_counted_instead_of_corners_fails_fast_and_says_so(tmp_path, capsys):
    """8x6 (the squares) for a 7x5-corner board searched every frame at length and ended
    with "no usable detection"; now the 7x5 grid is seen, and detect stops after 3 frames."""
    cap = _capture(tmp_path, 4)
    frames = [(f"f{k}", "", v.image) for k, v in enumerate(cap.views)]
    done = []
    with pytest.raises(InputError, match=r"no 8x6 chessboard found, but a 7x5 grid in 3 "
                                         r"frame.*counts inner corners.*--chessboard 7x5"):
        detect_chessboard(iter(frames), ChessboardTarget(8, 6, 0.03), None, done.append,
                          workers=1)
    assert len(done) == 3
    out = tmp_path / "obs.json"
    assert main(["detect", str(tmp_path), "--camera", str(tmp_path / "cam.json"),
                 "--chessboard", "8x6", "--square", "0.03", "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "pass --chessboard 7x5" in err and not out.exists()


def test_a_swapped_size_says_where_p1_and_the_axes_are(tmp_path, capsys):
    """5x7 for a 7x5 board is found with the base frame turned by 90 deg; it was silent."""
    _capture(tmp_path, 3)
    out = tmp_path / "obs.json"
    assert main(["detect", str(tmp_path), "--camera", str(tmp_path / "cam.json"),
                 "--chessboard", "5x7", "--square", "0.03", "-o", str(out)]) == 0
    err = capsys.readouterr().err
    assert "x runs from P1 to P2 along the 5-corner side" in err
    assert "pass --chessboard 7x5 (the base frame turns by 90 deg)" in err
    first = json.loads(out.read_text())["images"][0]
    p1 = np.round(first["observations"]["P1"]).astype(int)
    assert f"in '{first['name']}' P1 is at pixel ({p1[0]}, {p1[1]})" in err
    # the board as printed (7 corners a row): no such warning
    assert main(["detect", str(tmp_path), "--camera", str(tmp_path / "cam.json"),
                 "--chessboard", "7x5", "--square", "0.03", "-o", str(out), "--force"]) == 0
    assert "P1 is at pixel" not in capsys.readouterr().err
