"""Detection through a mirror on rendered images: chessboard, ChArUco, KLT fiducials."""

import json

import cv2
import numpy as np
import pytest

from mirror_factors.apps.cli import main
from mirror_factors.core.cameras import Camera
from mirror_factors.core.geometry import reflect_points, transform_points
from mirror_factors.core.simulation import simulate
from mirror_factors.frontend.targets import (
    CharucoTarget,
    ChessboardTarget,
    board_view,
    find_charuco_mirrored,
    settle_orderings,
)
from mirror_factors.frontend.tracking import track_points

CAM = Camera("PINHOLE", 1024, 768, (700.0, 700.0, 512.0, 384.0))


def render_plane(texture, px_per_unit, origin_units, scenario, j, camera=CAM):
    """Render a planar texture (board units, z = 0 in the base frame) seen through mirror j.

    A board point (x, y, 0) reaches pixel K proj(A p + b); as a function of the texture pixel
    that is a homography.
    """
    from mirror_factors.core.geometry import normal_distance_from_plane

    n, d = normal_distance_from_plane(scenario.mirrors[j])
    T = scenario.cam_from_base.matrix()
    # image of texture pixel (c, r): board point ((c / s) - ox, (r / s) - oy, 0)
    corners_tex = np.array([[0, 0], [texture.shape[1], 0], [texture.shape[1],
                                                            texture.shape[0]],
                            [0, texture.shape[0]]], dtype=float)
    board = np.column_stack([corners_tex / px_per_unit - origin_units, np.zeros(4)])
    p = reflect_points(board @ T[:3, :3].T + T[:3, 3], n, d)
    img_pts = camera.pixels_from_points(p)
    H = cv2.getPerspectiveTransform(corners_tex.astype(np.float32), img_pts.astype(np.float32))
    img = cv2.warpPerspective(texture, H, (camera.width, camera.height), flags=cv2.INTER_AREA,
                              borderValue=128)
    return cv2.GaussianBlur(img, (3, 3), 0.7)


def chessboard_texture(cols, rows, px):
    """(cols+1) x (rows+1) squares; the square between the first 4 inner corners is black."""
    sq = np.indices((rows + 1, cols + 1)).sum(axis=0) % 2  # 0 at the top-left square
    tex = np.where(sq == 0, 0, 255).astype(np.uint8)
    # inner corner (0, 0) is at texture (px, px); the square right-below it is (1, 1): 0+... )
    tex = np.kron(tex, np.ones((px, px), np.uint8))
    return np.pad(tex, px, constant_values=255)


def facing_scene(pts, n_images, seed, rotation_deg=20.0):
    """A board just behind the camera, its front facing the mirror (a display on a robot).

    The front is the board's -z side (P1 -> P2 right, P1 -> P(cols+1) down, seen from the
    front), so the camera-from-board rotation takes z_B to about -z_C.
    """
    import gtsam

    rng = np.random.default_rng(seed)
    R = gtsam.Rot3.Expmap(np.radians(10.0) * rng.uniform(-1, 1, 3)) * gtsam.Rot3.Rx(np.pi)
    centre = pts.mean(axis=0)
    t = np.array([rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), -0.05])
    cam_from_base = gtsam.Pose3(R, t - R.matrix() @ centre)
    return simulate(rng, n_images=n_images, pixel_sigma=0.0, camera=CAM, points_in_base=pts,
                    rotation_deg=rotation_deg, mirror_distance=0.6, cam_from_base=cam_from_base)


def board_scene(cols, rows, square, n_images, seed):
    target = ChessboardTarget(cols, rows, square)
    return target, facing_scene(target.points(), n_images, seed)


@pytest.mark.parametrize("cols, rows", [(7, 6), (6, 6), (7, 5)])
def test_chessboard_correspondences_through_a_mirror(cols, rows):
    square, px = 0.03, 40
    target, sc = board_scene(cols, rows, square, 4, seed=cols * 10 + rows)
    tex = chessboard_texture(cols, rows, px)
    # texture pixel of inner corner (0, 0): px (padding) + px (first square)
    origin = np.array([2 * px, 2 * px]) / (px / square)
    # the square between inner corners (0,0),(1,0),(0,1),(1,1) has index (1,1) -> black
    views = []
    for j in range(4):
        img = render_plane(tex, px / square, origin, sc, j)
        v = board_view(f"v{j}", "", img, target, CAM)
        assert v is not None
        views.append(v)
    warnings = []
    kept = settle_orderings(views, target, warnings)
    assert [v for v, _ in kept] == views
    orders = [o for _, o in kept]
    truth_px = [np.array([sc.observations[j][pid] for pid in target.ids]) for j in range(4)]
    # A wrong ordering is off by a square (tens of px); the right one has sub-pixel corners.
    diffs = [v.corners[o] - t for v, o, t in zip(views, orders, truth_px, strict=True)]
    errors = [np.abs(d).max() for d in diffs]
    rms = [np.sqrt(np.mean(d**2)) for d in diffs]
    if target.colour_breaks_symmetry:
        assert max(errors) < 1.0 and max(rms) < 0.3 and not warnings
    else:  # each image right up to one of the board's turns, which the file lists
        ids = target.ids
        turns = [dict(zip(ids, ids, strict=True)), *target.symmetries()]
        assert len(turns) == (4 if cols == rows else 2)
        for v, o, t in zip(views, orders, truth_px, strict=True):
            # the turn relabels detected corner k (written as P(k+1)) as turn[P(k+1)]
            best = min(np.abs(v.corners[o] - t[[ids.index(turn[p]) for p in ids]]).max()
                       for turn in turns)
            assert best < 1.0
        assert any("symmetric" in w for w in warnings)


def test_charuco_through_a_mirror():
    target = CharucoTarget(7, 5, 0.04, 0.03)
    board = target.board()
    px = 60
    tex = board.generateImage((7 * px, 5 * px), marginSize=0)
    pts = target.points()
    sc = facing_scene(pts, 2, seed=3, rotation_deg=15.0)
    img = render_plane(tex, px / target.square, np.zeros(2), sc, 0)
    found = find_charuco_mirrored(img, target)
    assert found is not None
    ids, uv = found
    assert len(ids) >= 0.8 * len(pts)
    truth = np.array([sc.observations[0][f"P{i + 1}"] for i in ids])
    # a wrong id is a square (~25 px here) off; the right ones are sub-pixel
    assert np.abs(uv - truth).max() < 1.5
    assert np.sqrt(np.mean((uv - truth) ** 2)) < 0.4
    # the same image unflipped does not decode: a mirror view
    detector = cv2.aruco.CharucoDetector(board)
    _, direct_ids, _, _ = detector.detectBoard(img)
    assert direct_ids is None or len(direct_ids) < 4


def test_klt_tracking_drops_lost_points(tmp_path):
    rng = np.random.default_rng(0)
    starts = np.array([[200.0, 200], [400, 250], [300, 400], [600, 300]])
    frames = []
    for k in range(15):
        img = np.full((480, 720), 30, np.uint8)
        pos = starts + k * np.array([3.1, 1.7])
        pos[3, 0] += 9.0 * k if k > 8 else 0.0  # point 4 jumps away: lost
        for q in pos:
            cv2.circle(img, tuple(int(round(v * 16)) for v in q), 6 * 16, 230, -1,
                       cv2.LINE_AA, shift=4)
        frames.append((f"f{k}", "", cv2.GaussianBlur(img, (5, 5), 1.5)))
    tracks = track_points(frames, starts + rng.normal(scale=0.0, size=starts.shape))
    name, _, alive, px = tracks[8]
    assert alive.all() and np.abs(px - (starts + 8 * np.array([3.1, 1.7]))).max() < 0.3
    assert not tracks[-1][2][3] and tracks[-1][2][:3].all()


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


def test_pick_clicks_become_first_frame_and_headless_is_one_line(tmp_path, monkeypatch,
                                                               capsys):
    from mirror_factors.frontend import picking

    img = np.zeros((120, 160), np.uint8)
    clicks = [(10.0, 20.0), (50.5, 60.0), (100.0, 30.0)]
    titles = []
    got = picking.click_points(img, ["F1", "F2", "F3"], lambda n: clicks[:n], titles.append)
    assert got == {"F1": [10.0, 20.0], "F2": [50.5, 60.0], "F3": [100.0, 30.0]}
    assert "F1, F2, F3" in titles[0]
    with pytest.raises(picking.InputError, match="at least 3"):
        picking.click_points(img, ["F1", "F2", "F3"], lambda n: clicks[:2], titles.append)
    with pytest.raises(picking.InputError, match="outside the image"):
        picking.click_points(img, ["F1", "F2", "F3"], lambda n: [(500.0, 1.0)] * 3,
                             titles.append)
    # through the command, with matplotlib's ginput standing in for the user
    cv2.imwrite(str(tmp_path / "f0.png"), img)
    (tmp_path / "fid.json").write_text(json.dumps(
        {"points": {"F1": [0, 0, 0], "F2": [0.1, 0, 0], "F3": [0, 0.1, 0]}}))
    import matplotlib.pyplot as plt

    monkeypatch.setattr(picking, "_HEADLESS", set())
    monkeypatch.setattr(plt, "ginput", lambda n, timeout=0: clicks[:n])
    out = tmp_path / "clicked.json"
    assert main(["pick", str(tmp_path / "f0.png"), "--fiducials", str(tmp_path / "fid.json"),
                 "-o", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["first_frame"]["F2"] == [50.5, 60.0] and data["points"]["F3"] == [0, 0.1, 0]
    assert main(["pick", str(tmp_path / "f0.png"), "--fiducials", str(tmp_path / "fid.json"),
                 "-o", str(out)]) == 2  # exists: not overwritten without --force
    monkeypatch.setattr(picking, "_HEADLESS", {"agg"})
    assert main(["pick", str(tmp_path / "f0.png"), "--fiducials", str(tmp_path / "fid.json"),
                 "-o", str(tmp_path / "other.json"), "--force"]) == 2
    assert "needs a display" in capsys.readouterr().err
    assert not (tmp_path / "other.json").exists()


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
