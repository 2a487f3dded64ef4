"""A visual report of a calibration: residuals, per-image RMS, 3D scene, image overlays.

``report.html`` is the interactive page (:mod:`mirror_factors.apps.report_html`); the same
figures as PNG (for papers) and ``report.md`` beside it. Pixels are projected with the
camera the calibration ended with: the result's refined ``camera`` when it has one, else the
observation file's.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np

from mirror_factors.apps.figures import residual_gain
from mirror_factors.apps.plotting import pyplot, save
from mirror_factors.apps.report_data import (  # noqa: F401 (pose_matrix, reprojections: API)
    CameraData,
    ImageReprojection,
    camera_data,
    pose_matrix,
    reprojections,
)
from mirror_factors.apps.report_html import camera_page, rig_page
from mirror_factors.calibration.observations import ObservationSet
from mirror_factors.core.information import tangent_basis
from mirror_factors.errors import InputError
from mirror_factors.io.jsonio import is_number, read_json
from mirror_factors.io.output import write_text_atomic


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
    names = [str(c.get("name", f"camera{k}")) for k, c in enumerate(cameras)]
    datas = []
    for k, (entry, obs, path) in enumerate(zip(cameras, sets, obs_paths, strict=True)):
        try:
            datas.append(camera_data(entry, obs, path))
        except InputError as e:
            raise InputError(f"{result_path}: cameras[{k}]: {e}") from None
    for data in datas:  # the PNG overlays' images read in full once, for the page too
        data.images.keep(i for _, i in overlay_picks(data.reps, max_images))
    poses = [d.cam_from_base for d in datas]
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


def report_from(data: CameraData, folder: Path, max_images: int = 12, html: bool = True
                ) -> list[Path]:
    """:func:`make_report` for one camera's :func:`camera_data`; ``html``: write
    ``report.html`` too (a rig's page is its own)."""
    reps = data.reps
    picks = overlay_picks(reps, max_images)
    data.images.keep(i for _, i in picks)  # read once, for the page and the overlays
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

    written.append(_scene_3d(data, folder / "scene_3d.png", plt))

    overlays = _overlays(data, picks, folder, plt)
    written += overlays
    md = _markdown(data, per_image, res_in, written, overlays)
    write_text_atomic(folder / "report.md", md, force=True)
    written.append(folder / "report.md")
    return written


MAX_SCENE_MIRRORS = 12  # mirror planes drawn in the 3D scene; the rest are summarised


def _scene_3d(data: CameraData, path: Path, plt) -> Path:
    """The scene in the camera frame: base points, camera axes, a sample of the mirror
    planes and every virtual camera centre (the camera reflected in each mirror); beside it
    the spread of the mirror normals (their tilt about the camera x and y axes), so that the
    figure reads at 1000 mirror poses as at 5."""
    sol = data.solution
    T = sol.cam_from_base
    pts = [p for p in sol.points_in_base.values() if p is not None]
    P = np.array(pts).reshape(-1, 3) @ T[:3, :3].T + T[:3, 3]  # in the camera frame
    normals, dists = sol.normals, sol.distances
    used = sol.used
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
        u, v = tangent_basis(n)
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


def overlay_picks(reps: list[ImageReprojection], max_images: int) -> list[tuple[int, int]]:
    """The images given a PNG overlay: ``max_images`` spread evenly over those with a path,
    as (k among those, index into ``reps``)."""
    with_path = [i for i, r in enumerate(reps) if r.path]
    if not with_path or max_images <= 0:
        return []
    pick = np.unique(np.linspace(0, len(with_path) - 1, min(max_images, len(with_path)))
                     .round().astype(int))
    return [(int(k), with_path[k]) for k in pick]


def _overlays(data: CameraData, picks: list[tuple[int, int]], folder: Path, plt
              ) -> list[Path]:
    import cv2

    out = []
    for k, i in picks:
        r = data.reps[i]
        img = data.images.full(i)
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


def _markdown(data: CameraData, per_image, res_in, written, overlays) -> str:
    import gtsam

    result, reps, T = data.result, data.reps, data.cam_from_base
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
