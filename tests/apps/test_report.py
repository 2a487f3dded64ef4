"""``report``: the reprojections use the intrinsics the calibration ended with, and the
HTML page is one self-contained file with every section."""

import html
import json
import re
from dataclasses import replace

import numpy as np
import pytest

from mirror_factors.apps.cli import main
from mirror_factors.apps.datasets import takahashi2012_dir
from mirror_factors.apps.figures import mirror_quads, sphere_coordinates
from mirror_factors.apps.report import reprojections
from mirror_factors.apps.report_html import residuals, suggested_normals
from mirror_factors.calibration.observations import load_observations
from mirror_factors.core.cameras import Camera
from mirror_factors.core.geometry import reflect_points as reflect
from mirror_factors.core.simulation import STRONG_DISTORTION_CAMERA, simulate


def inlier_rms(reps):
    used = [r for r in reps if r.used]
    inl, _, _ = residuals(used)
    return float(np.sqrt(np.mean(inl**2)))


@pytest.fixture(scope="module")
def takahashi_detected(tmp_path_factory):
    """The bundled JPEGs detected without a camera file (Zhang's intrinsics, refined by
    calibrate), calibrated and reported."""
    folder = tmp_path_factory.mktemp("takahashi")
    images = sorted(str(p) for p in takahashi2012_dir().glob("input*.jpg"))
    obs, res = folder / "obs.json", folder / "res.json"
    assert main(["detect", *images, "--chessboard", "10x7", "--square", "20", "--units", "mm",
                 "-o", str(obs)]) == 0
    assert main(["calibrate", str(obs), "-o", str(res)]) in (0, 3)
    # PNG overlays (5 s of matplotlib) are tested with detection; here the page
    assert main(["report", str(res), str(obs), "-o", str(folder / "rep"), "--max-images",
                 "0"]) == 0
    return folder, json.loads(res.read_text())


def test_report_projects_with_the_refined_camera_of_detected_images(takahashi_detected):
    folder, result = takahashi_detected
    assert result["camera"]["refined"]  # detect asked calibrate to refine its estimate
    obs = load_observations(folder / "obs.json")
    reps = reprojections(result, obs)
    assert inlier_rms(reps) == pytest.approx(result["reprojection_rms_px"], rel=1e-3)
    # the observation file's camera (Zhang's estimate) is tens of pixels off: the old report
    without = {k: v for k, v in result.items() if k != "camera"}
    assert inlier_rms(reprojections(without, obs)) > 10 * result["reprojection_rms_px"]
    page = (folder / "rep" / "report.html").read_text()
    rows = re.findall(r'<tr data-item="\d+">(.*?)</tr>', page)
    rms = [float(re.findall(r'data-sort="([^"]+)"', row)[3]) for row in rows]  # #, pts, out, RMS
    assert len(rms) == 5 and max(rms) < 1.0  # the old report: 60-71 px per image


def test_report_with_refined_intrinsics_matches_calibrate(tmp_path):
    rng = np.random.default_rng(4)
    scene = simulate(rng, n_images=40, camera=STRONG_DISTORTION_CAMERA, pixel_sigma=0.5)
    data = scene.observation_set().to_dict()
    p = list(STRONG_DISTORTION_CAMERA.params)
    p[0] *= 1.02
    p[1] *= 1.02
    p[4] = 0.0  # k1 forgotten: the given camera is 2 % off in focal length, no radial term
    data["camera"] = replace(STRONG_DISTORTION_CAMERA, params=tuple(p)).to_dict()
    obs, res = tmp_path / "obs.json", tmp_path / "res.json"
    obs.write_text(json.dumps(data))
    assert main(["calibrate", str(obs), "-o", str(res), "--refine-intrinsics",
                 "focal,principal,distortion"]) in (0, 3)
    result = json.loads(res.read_text())
    got = inlier_rms(reprojections(result, load_observations(obs)))
    assert got == pytest.approx(result["reprojection_rms_px"], rel=1e-3)
    assert got < 1.0
    given = {k: v for k, v in result.items() if k != "camera"}  # what the old report drew
    assert inlier_rms(reprojections(given, load_observations(obs))) > 5 * got
    assert main(["report", str(res), str(obs), "-o", str(tmp_path / "rep"), "--max-images",
                 "0"]) == 0
    page = (tmp_path / "rep" / "report.html").read_text()
    assert "Intrinsics refined (OPENCV)" in page and 'data-figure="c0-distortion"' in page


def test_report_html_is_self_contained_with_every_section(takahashi_detected):
    folder, result = takahashi_detected
    page = (folder / "rep" / "report.html").read_text()
    assert (folder / "rep" / "report.html").stat().st_size < 10e6
    # nothing loaded from elsewhere: no src/href to another file or host
    assert not re.search(r'<(script|link|img|iframe)[^>]+(src|href)=', page)
    assert page.count("data:image/jpeg;base64,") == 5  # every image, inside the page
    for text in ("Verdict", "Pose: cam_from_base", "Weak directions", "Scene in the camera",
                 "Mirror normals", "Per image", "Residuals", "Intrinsics refined", "&lt;origin xyz",
                 "static_transform_publisher", f'data-verdict="{result["quality"]}"'):
        assert text in page, text
    t = result["cam_from_base"]["translation"]
    assert " ".join(f"{v:.9g}" for v in t) in page


def test_a_bad_result_camera_is_one_line_and_writes_nothing(tmp_path, capsys,
                                                           takahashi_detected):
    folder, result = takahashi_detected
    bad = dict(result, camera={**result["camera"], "params": [1.0, 2.0]})
    (tmp_path / "res.json").write_text(json.dumps(bad))
    out = tmp_path / "rep"
    assert main(["report", str(tmp_path / "res.json"), str(folder / "obs.json"), "-o",
                 str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "camera" in err[0]
    assert not (out / "report.html").exists()


def test_camera_block_round_trips_with_its_refined_list():
    block = {**STRONG_DISTORTION_CAMERA.to_dict(), "refined": ["fx"]}
    assert Camera.from_dict(block) == STRONG_DISTORTION_CAMERA


def test_mirror_patches_lie_on_their_planes_and_hold_the_rays():
    rng = np.random.default_rng(2)
    n = rng.normal(size=(6, 3)) * [0.3, 0.3, 1.0] + [0, 0, 2.0]
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    d = rng.uniform(0.4, 0.6, 6)
    points = rng.uniform(-0.1, 0.1, (4, 3)) + [0, 0, 0.1]
    virtual = np.array([reflect(points, nk, dk) for nk, dk in zip(n, d, strict=True)])
    quads = mirror_quads(n, d, virtual)
    assert quads.shape == (6, 4, 3)
    np.testing.assert_allclose(np.einsum("mcj,mj->mc", quads, n), d[:, None] * np.ones(4),
                               atol=1e-12)
    for q, nk, dk, v in zip(quads, n, d, virtual, strict=True):
        hits = v * (dk / (v @ nk))[:, None]  # where the rays to the virtual points meet it
        centre, half = q.mean(axis=0), np.linalg.norm(q[0] - q.mean(axis=0)) / np.sqrt(2)
        assert np.all(np.abs((hits - centre) @ (q[1] - q[0])) / np.linalg.norm(q[1] - q[0])
                      <= half)
        # the reflection is an involution and keeps the plane's points
        np.testing.assert_allclose(reflect(reflect(points, nk, dk), nk, dk), points,
                                   atol=1e-12)


def test_suggested_normals_are_read_from_the_weak_direction_records(takahashi_detected):
    _, result = takahashi_detected
    weak, records = result["weak_directions"], result["weak_direction_records"]
    assert [r["text"] for r in records] == weak and len(weak) >= 1
    got = suggested_normals(result)
    # the records hold what the lines say: the normal (2 decimals there), the 1-sigma
    wanted = [[float(v) for v in re.search(r"normal \[([^\]]+)\]", w).group(1).split(",")]
              for w in weak if "normal [" in w]
    assert len(got) == len(wanted) == len(records)
    for (normal, label), want, rec in zip(got, wanted, records, strict=True):
        np.testing.assert_allclose(normal, want, atol=0.006)
        assert f"tilt ~{rec['tilt_deg']:.0f} deg" in label and rec["kind"] in label
        size = f"{rec['sigma']:.2g} deg" if rec["sigma_unit"] == "deg" else \
            f"{rec['sigma']:.3g} {rec['sigma_unit']}"
        assert f"is known to {size} (1 sigma)" in rec["text"]
        assert rec["axis"] in rec["text"] and np.linalg.norm(rec["direction"]) == \
            pytest.approx(1.0)
    tilt, azimuth = sphere_coordinates(np.array([[0.0, 0, 1], [1.0, 0, 1], [0, 1.0, 1]]))
    np.testing.assert_allclose(tilt, [0, 45, 45])
    np.testing.assert_allclose(azimuth[1:], [0, 90])  # +x right, +y down (clockwise)


def test_a_result_without_weak_direction_records_still_reports(tmp_path, takahashi_detected):
    folder, result = takahashi_detected
    old = {k: v for k, v in result.items() if k != "weak_direction_records"}
    assert suggested_normals(old) == [] and old["weak_directions"]
    (tmp_path / "res.json").write_text(json.dumps(old))
    assert main(["report", str(tmp_path / "res.json"), str(folder / "obs.json"), "-o",
                 str(tmp_path / "rep"), "--max-images", "0"]) == 0
    page = (tmp_path / "rep" / "report.html").read_text()
    assert "has no weak-direction records" in page
    assert all(html.escape(w, quote=True) in page for w in old["weak_directions"])
    assert "suggested mirror 1" not in page


def test_each_image_is_read_once_for_the_page_and_the_overlays(tmp_path, takahashi_detected,
                                                               monkeypatch):
    import cv2

    from mirror_factors.apps.report import make_report

    folder, _ = takahashi_detected
    obs = load_observations(folder / "obs.json")
    reads = []
    real = cv2.imread
    monkeypatch.setattr(cv2, "imread", lambda path, *a: reads.append(path) or real(path, *a))
    files = make_report(folder / "res.json", obs, folder / "obs.json", tmp_path / "rep",
                        max_images=2)
    assert len([f for f in files if f.name.startswith("overlay_")]) == 2
    page = (tmp_path / "rep" / "report.html").read_text()
    assert page.count("data:image/jpeg;base64,") == 5  # every image on the page
    # each image read once: the two overlays' in full (for the page too), the rest reduced
    assert sorted(reads) == sorted(str(folder / img.path) for img in obs.images)


def test_fitted_fraction_is_calibrates_own_dof_and_the_count_agrees(takahashi_detected):
    from mirror_factors.apps.report_data import camera_data
    from mirror_factors.apps.report_html import fitted_fraction

    folder, result = takahashi_detected
    data = camera_data(result, load_observations(folder / "obs.json"), folder / "obs.json")
    assert isinstance(result["residual_dof"], int) and result["residual_dof"] > 0
    from_dof = fitted_fraction(data)
    without = replace(data, result={k: v for k, v in result.items() if k != "residual_dof"})
    assert 0 < from_dof < 0.2
    assert fitted_fraction(without) == pytest.approx(from_dof, abs=1e-12)
