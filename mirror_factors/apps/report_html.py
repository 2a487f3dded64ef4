"""``report.html``: the calibration as one interactive page that opens offline.

Top to bottom: the verdict with what to do about each reason; the pose (matrix,
quaternion, URDF, ROS lines to copy) with its 3-sigma per axis; the weak directions and the
suggested mirror motion; the 3-D scene in the camera frame; the mirror normals on the
sphere; the per-image residual table (click a row: that image with its residual vectors
magnified); the residual histogram against the Rayleigh density; with refined intrinsics
the distortion field and the intrinsic 3-sigma; for a rig every camera and the relative
transforms. Drawing is :mod:`mirror_factors.apps.figures`, the template
:mod:`mirror_factors.apps.page`.
"""

from __future__ import annotations

import base64
from typing import Any

import numpy as np

from mirror_factors.apps import figures
from mirror_factors.apps.page import Page, esc
from mirror_factors.apps.report_data import CameraData
from mirror_factors.core.cameras import Camera
from mirror_factors.core.geometry import reflect_points
from mirror_factors.io.jsonio import is_number

MAX_SCENE_MIRRORS = 30  # mirror patches drawn in the 3-D scene (every virtual camera is)
IMAGE_BUDGET_BYTES = 4_000_000  # embedded JPEGs in all; the rest show on a blank frame
IMAGE_MAX_SIDE = 1280  # px of an embedded image's longer side, down to 400 px for many images
DISTORTION_GRID = (32, 24)

# What to do about a reason of the verdict: the first pattern found in it gives the advice.
ADVICE = (
    ("intrinsics do not fit", "Refine the intrinsics (calibrate --refine-intrinsics, with a "
     "model that has distortion), or calibrate the camera again with the lens as used."),
    ("outside the camera", "Check that the camera file is for these images' resolution (scale "
     "its intrinsics) and that the pixels are in pixels."),
    ("outliers", "Open the images with the most outliers below: mislabelled or mis-ordered "
     "points, a board seen directly rather than in the mirror, or motion blur."),
    ("do not fit the pixel sigma", "Look at the histogram: a long tail means mislabelled "
     "points; a wider bell than the curve means the stated pixel sigma is too small or the "
     "intrinsics are wrong."),
    ("well below the residuals", "State a pixel sigma the detector achieves, or 'auto'."),
    ("need a pixel sigma", "Mislabelled points or wrong intrinsics: check the overlays below "
     "for residuals that all point the same way."),
    ("left out", "Open the images that were not used: the mirror pose could not be solved "
     "(too few points seen, or the points mislabelled)."),
    ("usable mirror poses", "Capture more mirror poses: 10 or more, tilted about two axes."),
)


def advice(reason: str) -> str:
    """What to do about one reason of the verdict."""
    low = reason.lower()
    for pattern, text in ADVICE:
        if pattern in low:
            return text
    return "See the reason; the sections below show the data it is about."


def suggested_normals(result: dict[str, Any]) -> list[tuple[np.ndarray, str]]:
    """The mirror normals (camera frame) that the result's weak-direction records suggest,
    with a label; none from a result file without the records (older versions)."""
    records = result.get("weak_direction_records")
    out = []
    for k, rec in enumerate(records if isinstance(records, list) else []):
        if not isinstance(rec, dict):
            continue
        n = three(rec.get("suggested_normal"))
        if n is None or np.linalg.norm(n) < 0.5:
            continue
        kind = rec.get("kind") if rec.get("kind") in ("attitude", "position") else "direction"
        tilt = rec.get("tilt_deg")
        out.append((np.asarray(n) / np.linalg.norm(n), f"for the weak {kind}" + (
            f", tilt ~{float(tilt):.0f} deg" if is_number(tilt) else "") + f" (line {k + 1})"))
    return out


def strings(value: Any) -> list[str]:
    """A result file's list of strings; anything else (a damaged file) as nothing."""
    return [v for v in value if isinstance(v, str)] if isinstance(value, list) else []


def three(value: Any) -> list[float] | None:
    """Three finite numbers from a result file, else None."""
    if isinstance(value, list) and len(value) == 3 and all(is_number(v) for v in value):
        v = [float(x) for x in value]
        return v if all(np.isfinite(v)) else None
    return None


def corner_rays(camera: Camera) -> np.ndarray:
    """Normalised image coordinates (4, 2) of the image corners, clockwise from the top
    left (the pinhole of the same focal lengths where the model has no inverse there)."""
    w, h = camera.width, camera.height
    px = np.array([[0.0, 0.0], [w, 0.0], [w, h], [0.0, h]])
    rays = camera.normalized_from_pixels(px)
    if not np.all(np.isfinite(rays)):
        cam = camera.colmap
        rays = (px - [cam.principal_point_x, cam.principal_point_y]) / list(
            camera.focal_lengths)
    return rays


def jpeg_uri(img: np.ndarray | None) -> str | None:
    """An image (BGR) as a JPEG data: URI; None for none."""
    import cv2

    if img is None:
        return None
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 80])
    return "data:image/jpeg;base64," + base64.b64encode(buf.tobytes()).decode() if ok else None


def residuals(reps: list[Any]) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
    """The inlier and outlier residual norms (px), and each image's residual norms."""
    each = [np.linalg.norm(r.predicted - r.observed, axis=1) for r in reps]
    inl = [e[np.isfinite(e) & ~r.outlier] for e, r in zip(each, reps, strict=True)]
    out = [e[np.isfinite(e) & r.outlier] for e, r in zip(each, reps, strict=True)]
    return (np.concatenate(inl) if inl else np.zeros(0),
            np.concatenate(out) if out else np.zeros(0), each)


def fitted_fraction(data: CameraData) -> float:
    """Parameters over measurements of the fit: one less calibrate's ``residual_dof`` over
    two per inlier observation of the used images; for older result files, counted: the
    pose (6), each used mirror (3), each reconstructed point (3) and each refined or held
    intrinsic."""
    used = [r for r in data.reps if r.used]
    measurements = 2 * sum(int(np.sum(np.isfinite(r.predicted).all(axis=1) & ~r.outlier))
                           for r in used)
    dof = data.result.get("residual_dof")  # calibrate's own count, where the file has it
    if isinstance(dof, int) and not isinstance(dof, bool) and 0 <= dof <= measurements > 0:
        return 1.0 - dof / measurements
    found = data.result.get("points")
    camera = data.result.get("camera")
    # held intrinsics count as fitted, as calibrate's dof and covariance count them
    terms = (strings(camera.get("refined")) + strings(camera.get("held"))
             if isinstance(camera, dict) else [])
    params = 6 + 3 * len(used) + 3 * (len(found) if isinstance(found, dict) else 0) + len(
        terms)
    return min(params / measurements, 1.0) if measurements else 0.0


def verdict_section(page: Page, result: dict[str, Any], anchor: str) -> None:
    quality = result.get("quality")
    quality = quality if isinstance(quality, str) else "unknown"
    css = quality if quality in ("good", "suspect") else "other"
    page.add(f'<h2 id="{esc(anchor)}">Verdict</h2><p><span class="verdict {css}" '
             f'data-verdict="{esc(quality)}">{esc(quality.upper())}</span></p>')
    reasons = strings(result.get("quality_reasons"))
    if reasons:
        page.table(["reason", "what to do"], [[r, advice(r)] for r in reasons], css="advice")
    elif quality == "initial_only":
        page.paragraph("The analytical solution only (--init-only): not refined, so no "
                       "verdict and no covariance; the residuals below are the start's.", "note")
    elif quality == "good":
        page.paragraph("Every check passed: the residuals fit the pixel noise, the outliers "
                       "and left-out images are few, and the covariance holds.", "note")
    warnings = strings(result.get("warnings"))
    if warnings:
        page.heading(3, "Warnings")
        page.bullets(warnings)


def pose_section(page: Page, data: CameraData, key: str) -> None:
    import gtsam

    T = data.cam_from_base
    q = gtsam.Rot3(T[:3, :3]).toQuaternion()
    unit = f" ({data.unit})" if data.unit else " (the points' unit)"
    page.heading(2, "Pose: cam_from_base (p_C = R p_B + t)")
    page.code("4x4 matrix cam_from_base" + unit, "\n".join(
        "[" + ", ".join(f"{v: .9g}" for v in row) + "]" for row in T))
    page.code("quaternion x y z w", " ".join(f"{v:.9f}" for v in (q.x(), q.y(), q.z(), q.w())))
    page.code("translation t" + unit, " ".join(f"{v:.9g}" for v in T[:3, 3]))
    transforms = data.result.get("transforms")
    transforms = transforms if isinstance(transforms, dict) else {}
    for field, label in (("urdf_origin", "URDF origin (base -> camera optical frame, metres)"),
                         ("ros2_static_transform_publisher", "ROS 2 static transform"),
                         ("ros1_static_transform_publisher", "ROS 1 static transform")):
        if isinstance(transforms.get(field), str):
            page.code(label, transforms[field])
    s3 = data.result.get("sigma3")
    s3 = s3 if isinstance(s3, dict) else {}
    rot, tr = three(s3.get("rotation_deg")), three(s3.get("translation"))
    if rot is not None and tr is not None:
        page.figure(key, figures.bars_figure(
            [("attitude 3-sigma (deg)", ["about x", "about y", "about z"], rot),
             ("position 3-sigma" + unit, ["along x", "along y", "along z"], tr)],
            "3-sigma per camera axis (x right, y down, z forward)"))
    else:
        page.paragraph("No covariance in the result (an analytic start only, or the problem "
                       "is degenerate): no uncertainty to show.", "note")


def scene_sections(page: Page, data: CameraData, key: str) -> None:
    """The weak directions, the 3-D scene and the normals sphere."""
    result, sol, T = data.result, data.solution, data.cam_from_base
    weak = strings(result.get("weak_directions"))
    suggestions = suggested_normals(result)
    page.heading(2, "Weak directions")
    if weak:
        page.bullets(weak, "weak")
        if suggestions:
            page.paragraph("The suggested mirror poses are drawn in orange in the scene and "
                           "on the sphere below.", "note")
        elif "weak_direction_records" not in result:
            page.paragraph("This result file has no weak-direction records (an older "
                           "version wrote it): the suggested mirror poses are not drawn; "
                           "calibrate again to draw them.", "note")
    else:
        page.paragraph("None: every direction of the pose is about as well known as the "
                       "best-known one.", "note")
    ids = [pid for pid, p in sol.points_in_base.items() if p is not None]
    P = np.array([sol.points_in_base[i] for i in ids]).reshape(-1, 3) @ T[:3, :3].T + T[:3, 3]
    used, normals, dists = sol.used, sol.normals, sol.distances
    mirrors = sol.mirrors
    shown = np.unique(np.linspace(0, len(used) - 1, min(MAX_SCENE_MIRRORS, len(used)))
                      .round().astype(int)).tolist() if used else []
    virtual = np.array([reflect_points(P, normals[k], dists[k]) for k in shown]).reshape(
        len(shown), -1, 3)
    pos = {pid: i for i, pid in enumerate(ids)}
    slot = {j: k for k, j in enumerate(used)}
    bad = []
    for j, r in enumerate(data.reps):
        if j not in slot:
            continue
        k = slot[j]
        bad += [reflect_points(P[pos[pid]], normals[k], dists[k])[0]
                for pid, flag in zip(r.ids, r.outlier, strict=True) if flag and pid in pos]
    page.heading(2, "Scene in the camera frame")
    page.paragraph("Drag to rotate, scroll to zoom, click a legend entry to hide it. Mirrors: "
                   "the part of each mirror that shows the points; virtual cameras: the camera "
                   "reflected in each mirror (every mirror); outliers: the reflections of the "
                   "outlying points.", "note")
    page.figure(f"{key}-scene", figures.scene_figure(
        P, ids, corner_rays(data.camera), normals, dists, shown, virtual, np.array(bad),
        suggestions, data.unit))
    page.heading(2, "Mirror normals")
    page.figure(f"{key}-normals", figures.normals_figure(
        normals, dists, [mirrors[j].get("image", "") for j in used], suggestions, data.unit))


def images_section(page: Page, data: CameraData, key: str) -> None:
    """The per-image table and the overlay view, then the residual histogram."""
    reps, cam = data.reps, data.camera
    inl, out, each = residuals(reps)
    rms = [float(np.sqrt(np.mean(e[np.isfinite(e) & ~r.outlier] ** 2)))
           if np.any(np.isfinite(e) & ~r.outlier) else float("nan")
           for e, r in zip(each, reps, strict=True)]
    order = sorted(range(len(reps)), key=lambda i: -rms[i] if np.isfinite(rms[i]) else 1.0)
    budget, uris = IMAGE_BUDGET_BYTES, {}
    with_path = sum(1 for r in reps if r.path)
    side = int(np.clip(IMAGE_MAX_SIDE * np.sqrt(16 / max(with_path, 1)), 400, IMAGE_MAX_SIDE))
    for i in order:  # the worst images first get their picture
        if not reps[i].path or budget <= 0:
            continue
        uri = jpeg_uri(data.images.reduced(i, side))
        if uri is not None and len(uri) <= budget:
            uris[i] = uri
            budget -= len(uri)
    items, rows = [], []
    for i, (r, e) in enumerate(zip(reps, each, strict=True)):
        ok = np.isfinite(r.predicted).all(axis=1) & ~r.outlier
        gain = figures.residual_gain(r.observed[ok], r.predicted[ok], cam.width, 0.08)
        title = (f"{r.name}: RMS {rms[i]:.3g} px, {int(r.outlier.sum())} outliers, "
                 f"residuals x{gain:g}" if np.isfinite(rms[i]) else f"{r.name}: not used")
        if r.path and i not in uris:
            title += " (image not embedded)"
        layout: dict[str, Any] = {"title": {"text": title, "font": {"size": 13}}}
        if i in uris:
            layout["images"] = figures.image_layout(cam.width, cam.height,
                                                    image_uri=uris[i])["images"]
        items.append({"data": figures.overlay_traces(r.observed, r.predicted, r.outlier,
                                                     r.ids, gain), "layout": layout})
        finite = e[np.isfinite(e) & ~r.outlier]
        worst = float(finite.max()) if finite.size else float("nan")
        rows.append([(str(i + 1), i), r.name, "yes" if r.used else "no",
                     (str(len(r.ids)), len(r.ids)),
                     (str(int(r.outlier.sum())), float(r.outlier.sum())),
                     (f"{rms[i]:.3f}" if np.isfinite(rms[i]) else "-", rms[i]),
                     (f"{worst:.3f}" if np.isfinite(worst) else "-", worst)])
    page.heading(2, "Per image")
    page.paragraph("Click a column heading to sort, a row to see that image: observed points "
                   "(green), residual vectors (reprojected - observed) magnified as the title "
                   "says, outliers (orange crosses). The worst image is shown first.", "note")
    table = page.table(["#", "image", "used", "points", "outliers", "RMS px", "max px"], rows,
                       sortable=True, view=key, wrap=False)
    view = page.view(key, figures.image_layout(cam.width, cam.height), items,
                     first=order[0] if order else None)
    page.add(f'<div class="row"><div class="scroll">{table}</div><div>{view}</div></div>')
    sigma = data.result.get("pixel_sigma_used")
    page.heading(2, "Residuals")
    page.figure(f"{key}-hist", figures.histogram_figure(
        inl, out, float(sigma) if is_number(sigma) and 0 < float(sigma) < 1e6 else None,
        fitted_fraction(data)))


def intrinsics_section(page: Page, data: CameraData, key: str) -> None:
    """With refined intrinsics: the distortion field, where the board was seen, the 3-sigma."""
    block = data.result.get("camera")
    if not isinstance(block, dict):
        return
    cam = data.camera
    page.heading(2, f"Intrinsics refined ({cam.model})")
    names = cam.params_info.split(", ")
    s3 = data.result.get("camera_sigma3")
    s3 = s3 if isinstance(s3, list) and len(s3) == len(names) else [None] * len(names)
    given = data.obs.camera
    same = given.model == cam.model and len(given.params) == len(cam.params)
    refined = set(strings(block.get("refined")))
    rows = [[n, f"{v:.6g}", f"{given.params[i]:.6g}" if same else "-",
             f"{s:.3g}" if is_number(s) else "-", "refined" if n in refined else "held"]
            for i, (n, v, s) in enumerate(zip(names, cam.params, s3, strict=True))]
    page.table(["parameter", "refined value", "given", "3-sigma", ""], rows)
    cols, lines = DISTORTION_GRID
    xs = np.linspace(0.5, cam.width - 0.5, cols)
    ys = np.linspace(0.5, cam.height - 0.5, lines)
    grid = np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 2)
    norm = cam.normalized_from_pixels(grid)
    c = cam.colmap
    pinhole = norm * list(cam.focal_lengths) + [c.principal_point_x, c.principal_point_y]
    seen = np.vstack([r.observed for r in data.reps]) if data.reps else np.zeros((0, 2))
    if len(seen) > 20000:
        seen = seen[np.random.default_rng(0).choice(len(seen), 20000, replace=False)]
    page.figure(f"{key}-distortion", figures.distortion_figure(
        cam.width, cam.height, grid, grid - pinhole, seen, cols))
    page.paragraph("Outside the observed pixels the distortion is extrapolated: trust it only "
                   "where the board was seen.", "note")


def camera_sections(page: Page, data: CameraData, key: str) -> None:
    """Every section of one camera, its figure keys prefixed by ``key``."""
    pose_section(page, data, f"{key}-sigma")
    scene_sections(page, data, key)
    images_section(page, data, f"{key}-images")
    intrinsics_section(page, data, key)


def header(page: Page, title: str, result: dict[str, Any]) -> None:
    page.add(f"<h1>{esc(title)}</h1>")
    rms = result.get("reprojection_rms_px")
    versions = result.get("versions") if isinstance(result.get("versions"), dict) else {}
    bits = [f"reprojection RMS {float(rms):.3f} px" if is_number(rms) else "",
            f"mirror-calib {versions.get('mirror_calib')}" if versions.get("mirror_calib")
            else ""]
    page.paragraph(" | ".join(b for b in bits if b), "meta")


def camera_page(data: CameraData, title: str = "Mirror calibration report") -> str:
    """The page of a one-camera calibration (HTML text)."""
    page = Page(title)
    header(page, title, data.result)
    verdict_section(page, data.result, "verdict")
    camera_sections(page, data, "c0")
    return page.render()


def rig_page(result: dict[str, Any], cams: list[CameraData], names: list[str],
             title: str = "Mirror calibration report: camera rig") -> str:
    """The page of a rig: its verdict, the cameras in the base frame, the relative transforms
    with their 3-sigma, then each camera's sections."""
    page = Page(title)
    header(page, title, result)
    verdict_section(page, result, "verdict")
    unit = result.get("units") if isinstance(result.get("units"), str) else ""
    pts = np.array([p for p in cams[0].obs.points_in_base.values() if p is not None])
    page.heading(2, "The rig")
    page.figure("rig", figures.rig_figure([c.cam_from_base for c in cams], names,
                                          [corner_rays(c.camera) for c in cams], pts, unit))
    rows = []
    for r in result.get("relative") if isinstance(result.get("relative"), list) else []:
        if not isinstance(r, dict):
            continue
        s3 = r.get("sigma3") if isinstance(r.get("sigma3"), dict) else {}
        t, st, sr = three(r.get("translation")), three(s3.get("translation")), three(
            s3.get("rotation_deg"))
        rows.append([f"{r.get('to')}_from_{r.get('from')}",
                     "-" if t is None else ", ".join(f"{v:.5g}" for v in t),
                     "-" if st is None else ", ".join(f"{v:.3g}" for v in st),
                     "-" if sr is None else ", ".join(f"{v:.3f}" for v in sr)])
    page.heading(2, "Relative transforms" + (f" ({unit})" if unit else ""))
    page.table(["to_from_from", "translation", "3-sigma translation",
                "3-sigma rotation (deg)"], rows)
    ros = strings(result.get("ros2_static_transforms"))
    if ros:
        page.code("ROS 2 static transforms (every camera)", "\n".join(ros))
    for k, (name, data) in enumerate(zip(names, cams, strict=True)):
        page.add(f'<section class="camera" id="camera-{k}">')
        page.heading(2, f"Camera {name}")
        page.add(f'<p><span class="verdict {esc(_css(data.result))}">'
                 f"{esc(str(data.result.get('quality', '-')).upper())}</span></p>")
        camera_sections(page, data, f"c{k}")
        page.add("</section>")
    return page.render()


def _css(result: dict[str, Any]) -> str:
    q = result.get("quality")
    return q if q in ("good", "suspect") else "other"
