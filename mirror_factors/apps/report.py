"""A visual report of a calibration: residuals, per-image RMS, 3D scene, image overlays.

``report.html`` is the interactive page (:mod:`mirror_factors.apps.report_html`); the same
figures as PNG (for papers) and ``report.md`` beside it. Pixels are projected with the
camera the calibration ended with: the result's refined ``camera`` when it has one, else the
observation file's.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mirror_factors.apps.figures import residual_gain
from mirror_factors.apps.plotting import pyplot, save
from mirror_factors.apps.report_html import CameraData, camera_page, rig_page
from mirror_factors.calibration.observations import ObservationSet
from mirror_factors.core.cameras import Camera
from mirror_factors.core.geometry import plane_from_normal_distance
from mirror_factors.core.projection import BatchProjector, reproject_images
from mirror_factors.errors import InputError
from mirror_factors.io.jsonio import is_number, read_json
from mirror_factors.io.output import write_text_atomic


def pose_matrix(entry: Any, where: str = "cam_from_base") -> np.ndarray:
    """The 4x4 matrix of a result file's pose entry, validated."""
    if not isinstance(entry, dict):
        raise InputError(f"{where}: expected an object with rotation and translation")
    try:
        R = np.asarray(entry["rotation"], dtype=float).reshape(3, 3)
        t = np.asarray(entry["translation"], dtype=float).reshape(3)
    except (KeyError, TypeError, ValueError, OverflowError):
        raise InputError(f"{where}: rotation must be 3x3 and translation 3 numbers") from None
    if not (np.all(np.isfinite(R)) and np.all(np.isfinite(t))
            and np.allclose(R @ R.T, np.eye(3), atol=1e-6)):
        raise InputError(f"{where}: not a finite rigid transform")
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def _list(value: Any) -> list[Any]:
    """A result file's list field for display; anything else shows as nothing."""
    return value if isinstance(value, list) else []


def safe_name(name: str) -> str:
    """An image name as a file name: anything but letters, digits, '.', '-', '_' as '_'."""
    return re.sub(r"[^A-Za-z0-9._-]", "_", name)[:120] or "_"


REPORT_FILES = ("report.html", "report.md", "residual_histogram.png", "per_image_rms.png",
                "scene_3d.png", "rig_3d.png")


def existing_outputs(folder: Path) -> list[Path]:
    """Files in ``folder`` that a report would overwrite."""
    if not folder.is_dir():
        return []
    return [folder / n for n in REPORT_FILES if (folder / n).exists()] + sorted(
        folder.glob("overlay_*.png"))


@dataclass(frozen=True)
class ImageReprojection:
    """One image of a result: point ``ids`` (k,), ``observed`` and ``predicted`` pixels
    (k, 2) (NaN where not predictable), ``outlier`` flags (k,), whether it was ``used``."""

    name: str
    ids: list[str]
    observed: np.ndarray
    predicted: np.ndarray
    outlier: np.ndarray
    used: bool
    path: str | None


def result_camera(result: dict[str, Any], obs: ObservationSet) -> Camera:
    """The camera of a result: its refined ``camera`` when it has one (the intrinsics the
    pose was estimated with), else the observation file's."""
    block = result.get("camera")
    if block is None:
        return obs.camera
    return Camera.from_dict(block, "result: camera")


def _labels(result: dict[str, Any], obs: ObservationSet) -> dict[str, int]:
    """The result's ``initializer.labels`` (image -> index into the file's symmetries)."""
    init = result.get("initializer")
    labels = init.get("labels", {}) if isinstance(init, dict) else {}
    if not (isinstance(labels, dict) and all(
            type(k) is int and 0 <= k <= len(obs.symmetries) for k in labels.values())):
        raise InputError("result: initializer.labels must map image names to 1.."
                         f"{len(obs.symmetries)} (the observation file's symmetries)")
    return labels


def reprojections(result: dict[str, Any], obs: ObservationSet) -> list[ImageReprojection]:
    """Per image, the observed and predicted pixels of a result file's solution, projected
    with :func:`result_camera` (a symmetric target's images relabelled as the result's
    initializer settled them)."""
    from initializers.labels import relabelled  # the initializer: only when reprojecting

    obs = relabelled(obs, _labels(result, obs))
    project = BatchProjector(result_camera(result, obs).calibration())
    T = pose_matrix(result["cam_from_base"])
    raw = result.get("outliers") or []
    if not (isinstance(raw, list) and all(isinstance(o, list) and len(o) == 2
                                          and all(isinstance(x, str) for x in o) for o in raw)):
        raise InputError("result: outliers must be a list of [image, point id] pairs")
    outliers = {tuple(o) for o in raw}
    points = {k: (np.asarray(v, dtype=float) if v is not None else None)
              for k, v in obs.points_in_base.items()}
    found = result.get("points") or {}
    if not isinstance(found, dict):
        raise InputError("result: points must be an object of id -> {position}")
    for pid, entry in found.items():
        try:
            points[pid] = np.asarray(entry["position"], dtype=float).reshape(3)
        except (KeyError, TypeError, ValueError, OverflowError):
            raise InputError(f"result: points.{pid}: expected a position of 3 numbers") from None
    mirrors = result.get("mirrors", [])
    if not isinstance(mirrors, list) or not all(isinstance(m, dict) for m in mirrors):
        raise InputError("result: mirrors must be a list of objects")
    if len(mirrors) != len(obs.images):
        raise InputError(f"the result has {len(mirrors)} mirrors, the observation file "
                         f"{len(obs.images)} images: not the same calibration")
    for img, mirror in zip(obs.images, mirrors, strict=True):
        if mirror.get("image") != img.name:
            raise InputError(f"result mirror '{mirror.get('image')}' does not match image "
                             f"'{img.name}'")
    shown = [j for j, m in enumerate(mirrors) if m.get("used") and m.get("normal") is not None]
    rows = {j: [i for i, pid in enumerate(obs.images[j].point_ids)
                if points.get(pid) is not None] for j in shown}
    try:
        planes = np.array([plane_from_normal_distance(
            np.asarray(mirrors[j]["normal"], dtype=float).reshape(3),
            float(mirrors[j]["distance"])).planeCoefficients() for j in shown]).reshape(-1, 4)
    except (KeyError, TypeError, ValueError, OverflowError):
        raise InputError("result: a used mirror needs a finite normal (3) and distance") from None
    predicted = reproject_images(T, planes, [
        np.array([points[obs.images[j].point_ids[i]] for i in rows[j]]).reshape(-1, 3)
        for j in shown], project)
    by_image = dict(zip(shown, predicted, strict=True))
    out = []
    for j, (img, mirror) in enumerate(zip(obs.images, mirrors, strict=True)):
        pred = np.full((len(img.point_ids), 2), np.nan)
        if j in by_image:
            pred[rows[j]] = by_image[j]
        flags = np.array([(img.name, pid) in outliers for pid in img.point_ids])
        out.append(ImageReprojection(img.name, img.point_ids, img.pixels, pred, flags,
                                     bool(mirror.get("used")), img.path))
    return out


def make_report(result_path: Path, obs: ObservationSet, obs_path: Path, folder: Path,
                max_images: int = 12) -> list[Path]:
    """Write ``report.html``, the figures and ``report.md`` into ``folder``; returns the
    files written."""
    result = read_json(result_path)
    if not isinstance(result, dict) or "cam_from_base" not in result:
        raise InputError(f"{result_path}: not a mirror-calib result (no cam_from_base)")
    try:
        return report_from(camera_data(result, obs, obs_path), folder, max_images)
    except InputError as e:  # the result's fields: say which file
        raise InputError(str(e) if str(e).startswith(str(result_path))
                         else f"{result_path}: {e}") from None


def make_rig_report(result_path: Path, sets: list[ObservationSet], obs_paths: list[Path],
                    folder: Path, max_images: int = 12) -> list[Path]:
    """A rig result: one sub-report per camera (its folder under ``folder``), a figure of
    the cameras on the base, and ``report.md`` with every pairwise transform."""
    result = read_json(result_path)
    cameras = result.get("cameras") if isinstance(result, dict) else None
    if not isinstance(cameras, list) or not all(isinstance(c, dict) for c in cameras):
        raise InputError(f"{result_path}: not a mirror-calib rig result (no cameras)")
    if len(cameras) != len(sets):
        raise InputError(f"{result_path}: the rig has {len(cameras)} cameras, "
                         f"{len(sets)} observation files were given (one per camera, in order)")
    poses = [pose_matrix(c.get("cam_from_base"), f"cameras[{k}].cam_from_base")
             for k, c in enumerate(cameras)]
    names = [str(c.get("name", f"camera{k}")) for k, c in enumerate(cameras)]
    datas = [camera_data(entry, obs, path) for entry, obs, path in
             zip(cameras, sets, obs_paths, strict=True)]
    page = rig_page(result, datas, names)
    written: list[Path] = []
    subs = []
    for name, data in zip(names, datas, strict=True):
        sub = folder / safe_name(name)
        written += report_from(data, sub, max_images, html=False)
        subs.append(sub)
    plt = pyplot()
    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    pts = np.array([p for p in sets[0].points_in_base.values() if p is not None])
    ax.scatter(pts[:, 0], pts[:, 1], pts[:, 2], c="k", s=8, label="base points")
    centres = np.array([-(T[:3, :3].T @ T[:3, 3]) for T in poses])
    scale = float(np.ptp(np.vstack([pts, centres]), axis=0).max() or 0.1)
    for name, T, c in zip(names, poses, centres, strict=True):
        for axis, colour in zip(T[:3, :3], ("r", "g", "b"), strict=True):  # rows: cam axes
            a = c + 0.15 * scale * axis
            ax.plot([c[0], a[0]], [c[1], a[1]], [c[2], a[2]], colour)
        ax.text(*c, name, fontsize=8)
    ax.set_xlabel("base x")
    ax.set_ylabel("base y")
    ax.set_zlabel("base z")
    ax.set_title("the rig in the base frame (camera axes x red, y green, z blue)", fontsize=9)
    ax.set_box_aspect((1, 1, 1))
    folder.mkdir(parents=True, exist_ok=True)
    written.append(save(fig, folder / "rig_3d.png"))
    unit = f" ({result['units']})" if isinstance(result.get("units"), str) else ""
    lines = ["# Mirror calibration report: camera rig", "",
             f"- **quality: {result.get('quality', '-')}**"]
    lines += [f"  - {r}" for r in _list(result.get("quality_reasons"))]
    lines += ["", "![rig](rig_3d.png)", "", f"## Pairwise transforms{unit}", "",
              "| to_from_from | translation | 3-sigma translation | 3-sigma rotation (deg) |",
              "|---|---|---|---|"]
    for r in _list(result.get("relative")):
        if not isinstance(r, dict):
            continue
        s3 = r.get("sigma3") if isinstance(r.get("sigma3"), dict) else {}
        lines.append(f"| {r.get('to')}_from_{r.get('from')} | {_vec(r.get('translation'), '.5g')}"
                     f" | {_vec(s3.get('translation'), '.3g')} | "
                     f"{_vec(s3.get('rotation_deg'), '.3f')} |")
    lines += ["", "## Cameras", ""]
    lines += [f"- [{name}]({sub.name}/report.md)" for name, sub in zip(names, subs, strict=True)]
    write_text_atomic(folder / "report.md", "\n".join(lines) + "\n", force=True)
    written.append(folder / "report.md")
    write_text_atomic(folder / "report.html", page, force=True)
    written.append(folder / "report.html")
    return written


def camera_data(result: dict[str, Any], obs: ObservationSet, obs_path: Path) -> CameraData:
    """One camera's result with its reprojections, as the HTML page draws it."""
    reps = reprojections(result, obs)
    return CameraData(result, obs, obs_path.parent, pose_matrix(result["cam_from_base"]), reps,
                      result_camera(result, obs))


def report_from(data: CameraData, folder: Path, max_images: int = 12, html: bool = True
                ) -> list[Path]:
    """:func:`make_report` for one camera's :func:`camera_data`; ``html``: write
    ``report.html`` too (a rig's page is its own)."""
    result, obs, reps = data.result, data.obs, data.reps
    page = camera_page(data) if html else None  # before any file: a bad result writes none
    plt = pyplot()
    folder.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    if page is not None:
        write_text_atomic(folder / "report.html", page, force=True)
        written.append(folder / "report.html")

    res_in, res_out, per_image = [], [], []
    for r in reps:
        e = np.linalg.norm(r.predicted - r.observed, axis=1)
        ok = np.isfinite(e)
        res_in += e[ok & ~r.outlier].tolist()
        res_out += e[ok & r.outlier].tolist()
        inl = e[ok & ~r.outlier]
        per_image.append(float(np.sqrt(np.mean(inl**2))) if inl.size else np.nan)

    fig, ax = plt.subplots(figsize=(6, 4))
    top = max(res_in + [1.0])
    ax.hist(res_in, bins=40, range=(0, top), color="tab:blue", label="inliers")
    if res_out:
        ax.hist(np.minimum(res_out, top), bins=40, range=(0, top), color="tab:red",
                label=f"outliers ({len(res_out)}, clipped at {top:.2f} px)")
    ax.set_xlabel("reprojection error (px)")
    ax.set_ylabel("observations")
    ax.legend()
    ax.set_title("residuals of the calibration")
    written.append(save(fig, folder / "residual_histogram.png"))

    fig, ax = plt.subplots(figsize=(max(6, min(16, 0.25 * len(reps))), 4))
    x = np.arange(len(reps))
    colours = ["tab:blue" if r.used else "tab:gray" for r in reps]
    if len(reps) <= 100:
        ax.bar(x, np.nan_to_num(per_image), color=colours)
    else:  # one line collection: a thousand bar patches cost ~2 s to lay out and draw
        ax.vlines(x, 0.0, np.nan_to_num(per_image), colors=colours,
                  linewidth=max(0.5, 600 / len(reps)))
        ax.set_ylim(bottom=0.0)
    if len(reps) <= 40:
        ax.set_xticks(x, [r.name for r in reps], rotation=60, ha="right", fontsize=7)
    ax.set_ylabel("RMS reprojection error (px)")
    ax.set_title("per-image RMS (inliers; grey: image not used)")
    written.append(save(fig, folder / "per_image_rms.png"))

    written.append(_scene_3d(result, obs, folder / "scene_3d.png", plt))

    overlays = _overlays(reps, data.obs_folder, folder, max_images, plt)
    written += overlays
    md = _markdown(result, obs, reps, per_image, res_in, written, overlays)
    write_text_atomic(folder / "report.md", md, force=True)
    written.append(folder / "report.md")
    return written


MAX_SCENE_MIRRORS = 12  # mirror planes drawn in the 3D scene; the rest are summarised


def _scene_3d(result, obs, path: Path, plt) -> Path:
    """The scene in the camera frame: base points, camera axes, a sample of the mirror
    planes and every virtual camera centre (the camera reflected in each mirror); beside it
    the spread of the mirror normals (their tilt about the camera x and y axes), so that the
    figure reads at 1000 mirror poses as at 5."""
    T = pose_matrix(result["cam_from_base"])
    pts = [np.asarray(v, dtype=float) for v in obs.points_in_base.values() if v is not None]
    pts += [np.asarray(e["position"], dtype=float) for e in (result.get("points") or {}).values()]
    P = np.array(pts) @ T[:3, :3].T + T[:3, 3]  # in the camera frame
    used = [m for m in result.get("mirrors", []) if m.get("used") and m.get("normal") is not None]
    normals = np.array([np.asarray(m["normal"], dtype=float) for m in used]).reshape(-1, 3)
    dists = np.array([float(m["distance"]) for m in used])
    fig = plt.figure(figsize=(12, 5.5))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    ax.scatter(P[:, 0], P[:, 2], -P[:, 1], c="k", s=8, label="base points")
    virtual = 2.0 * dists[:, None] * normals  # reflection of the camera centre (eq. 4)
    if len(virtual):
        ax.scatter(virtual[:, 0], virtual[:, 2], -virtual[:, 1], s=6, c="tab:purple",
                   alpha=0.5, label=f"virtual cameras ({len(virtual)})")
    scale = float(np.ptp(np.vstack([P, np.zeros((1, 3))]), axis=0).max() or 0.1)
    for axis, colour in zip(np.eye(3), ("r", "g", "b"), strict=True):
        a = axis * scale * 0.5
        ax.plot([0, a[0]], [0, a[2]], [0, -a[1]], colour)
    ax.text(0, 0, 0, "camera")
    pick = np.unique(np.linspace(0, len(used) - 1, min(MAX_SCENE_MIRRORS, len(used)))
                     .round().astype(int)) if len(used) else []
    for k in pick:
        n, c = normals[k], normals[k] * dists[k]
        u = np.cross(n, [1.0, 0, 0] if abs(n[0]) < 0.9 else [0, 1.0, 0])
        u /= np.linalg.norm(u)
        v = np.cross(n, u)
        s = 0.4 * scale
        quad = np.array([c + s * (a * u + b * v) for a, b in ((-1, -1), (1, -1), (1, 1),
                                                               (-1, 1), (-1, -1))])
        ax.plot(quad[:, 0], quad[:, 2], -quad[:, 1], color="tab:cyan", alpha=0.6, lw=0.8)
    ax.set_xlabel("x (right)")
    ax.set_ylabel("z (forward)")
    ax.set_zlabel("-y (up)")
    shown = f"{len(pick)} of {len(used)} mirror planes" if len(used) > len(pick) else \
        f"{len(used)} mirror planes"
    ax.set_title(f"camera frame: base points, {shown}", fontsize=9)
    ax.legend(fontsize=7, loc="upper left")
    ax.set_box_aspect((1, 1, 1))
    ax2 = fig.add_subplot(1, 2, 2)
    if len(normals):
        tilt_x = np.degrees(np.arctan2(-normals[:, 1], normals[:, 2]))
        tilt_y = np.degrees(np.arctan2(normals[:, 0], normals[:, 2]))
        ax2.scatter(tilt_y, tilt_x, s=8, c=dists, cmap="viridis")
        ax2.set_xlabel("mirror normal: rotation about the camera y axis (deg)")
        ax2.set_ylabel("rotation about the camera x axis (deg)")
        ax2.set_aspect("equal", adjustable="datalim")
        ax2.grid(True, alpha=0.3)
        ax2.set_title(f"spread of the {len(normals)} mirror normals (colour: distance)",
                      fontsize=9)
    return save(fig, path)


def _overlays(reps, obs_folder: Path, folder: Path, max_images: int, plt) -> list[Path]:
    import cv2

    with_path = [r for r in reps if r.path]
    if not with_path or max_images <= 0:
        return []
    pick = np.unique(np.linspace(0, len(with_path) - 1, min(max_images, len(with_path)))
                     .round().astype(int))
    out = []
    for k in pick:
        r = with_path[k]
        p = Path(r.path)
        p = p if p.is_absolute() else obs_folder / p
        img = cv2.imread(str(p))
        if img is None:
            continue
        fig, ax = plt.subplots(figsize=(8, 8 * img.shape[0] / img.shape[1]))
        ax.imshow(cv2.cvtColor(img, cv2.COLOR_BGR2RGB))
        o, q, bad = r.observed, r.predicted, r.outlier
        ax.scatter(o[~bad, 0], o[~bad, 1], s=30, facecolors="none", edgecolors="lime",
                   label="observed")
        if bad.any():
            ax.scatter(o[bad, 0], o[bad, 1], s=60, marker="X", c="orange", label="outlier")
        ok = np.isfinite(q).all(axis=1) & ~bad
        # residual vectors magnified so that pixel-level errors are visible, with a scale bar
        gain = residual_gain(o[ok], q[ok], img.shape[1])
        if ok.any():
            d = (q[ok] - o[ok]) * gain
            ax.quiver(o[ok, 0], o[ok, 1], d[:, 0], d[:, 1], angles="xy", scale_units="xy",
                      scale=1, color="red", width=0.004,
                      label=f"reprojected - observed, x{gain:g}")
            bar = 1.0 * gain
            x0, y0 = 0.04 * img.shape[1], 0.95 * img.shape[0]
            ax.plot([x0, x0 + bar], [y0, y0], color="white", lw=3)
            ax.text(x0, y0 - 0.015 * img.shape[0], f"1 px (x{gain:g})", color="white",
                    fontsize=8)
        ax.set_axis_off()
        ax.legend(loc="lower right", fontsize=8)
        ax.set_title(r.name)
        out.append(save(fig, folder / f"overlay_{k:04d}_{safe_name(r.name)}.png", dpi=100))
    return out


def _fmt(value: Any, spec: str) -> str:
    """A number from the result file formatted, or '-' for anything else."""
    return format(value, spec) if is_number(value) else "-"


def _vec(values: Any, spec: str) -> str:
    return "[" + ", ".join(_fmt(v, spec) for v in values) + "]" if isinstance(values, list) \
        else "-"


def _markdown(result, obs, reps, per_image, res_in, written, overlays) -> str:
    import gtsam

    T = pose_matrix(result["cam_from_base"])
    q = gtsam.Rot3(T[:3, :3]).toQuaternion()
    lines = ["# Mirror calibration report", ""]
    quality = result.get("quality")
    if isinstance(quality, str):
        lines.append(f"- **quality: {quality}**")
        for r in _list(result.get("quality_reasons")):
            lines.append(f"  - {r}")
    lines += [f"- cam_from_base translation: {_vec(T[:3, 3].tolist(), '.6g')}",
              f"- quaternion (x, y, z, w): {_vec([q.x(), q.y(), q.z(), q.w()], '.6f')}"]
    s3 = result.get("sigma3")
    if isinstance(s3, dict):
        lines.append(f"- 3-sigma rotation (deg): {_vec(s3.get('rotation_deg'), '.4f')}, "
                     f"translation: {_vec(s3.get('translation'), '.4g')}")
    used = sum(r.used for r in reps)
    outliers = result.get("outliers") or []
    lines += [f"- images used: {used} of {len(reps)}; observations: {len(res_in)} inliers, "
              f"{len(outliers) if isinstance(outliers, list) else '-'} outliers",
              f"- reprojection RMS {_fmt(result.get('reprojection_rms_px'), '.3f')} px, "
              f"mean {_fmt(result.get('reprojection_mean_px'), '.3f')} px"]
    transforms = result.get("transforms")
    if isinstance(transforms, dict) and isinstance(transforms.get("urdf_origin"), str):
        lines.append(f"- URDF (base -> camera optical frame): `{transforms['urdf_origin']}`")
    for key, prefix in (("weak_directions", ""), ("warnings", "warning: ")):
        items = result.get(key)
        for w in items if isinstance(items, list) else []:
            lines.append(f"- {prefix}{w}")
    lines += ["", "## Figures", ""]
    for p in written:
        if p.suffix == ".png" and p not in overlays:
            lines += [f"![{p.stem}]({p.name})", ""]
    if overlays:
        lines += ["## Observed (green) and reprojected (red) points", ""]
        lines += [f"![{p.stem}]({p.name})" for p in overlays]
        lines.append("")
    lines += ["## Per image", "", "| image | used | RMS px |", "|---|---|---|"]
    for r, rms in zip(reps, per_image, strict=True):
        lines.append(f"| {r.name} | {'yes' if r.used else 'no'} | "
                     f"{'-' if not np.isfinite(rms) else f'{rms:.3f}'} |")
    return "\n".join(lines) + "\n"
