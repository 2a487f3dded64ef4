"""The interactive figures of a calibration, as plotly figure dicts (``{"data", "layout"}``).

Every function takes plain arrays and returns a JSON-ready dict that ``Plotly.newPlot``
draws; none imports plotly, so a figure costs only its numbers. The report page
(:mod:`mirror_factors.apps.report_html`) and any live page draw through these functions and
the one template of :mod:`mirror_factors.apps.page`.

Frames: the scene and the normals are in the camera frame (x right, y down, z forward);
pixels are raw image pixels (x right, y down, origin at the top-left corner of the image).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from mirror_factors.core.information import tangent_basis

Figure = dict[str, Any]

INLIER = "#2ca02c"
OUTLIER = "#ff7f0e"
RESIDUAL = "#d62728"
SUGGESTED = "#ff7f0e"
MIRROR = "#17becf"
VIRTUAL = "#9467bd"
AXIS_COLOURS = ("#d62728", "#2ca02c", "#1f77b4")  # x, y, z


def numbers(values: Any, digits: int = 4) -> Any:
    """An array as nested lists of floats rounded to ``digits`` decimals, NaN as None (JSON
    has no NaN; plotly reads null as a gap)."""
    a = np.round(np.asarray(values, dtype=float), digits)
    if a.ndim == 0:
        return None if not np.isfinite(a) else float(a)
    out = a.astype(object)
    out[~np.isfinite(a)] = None
    return out.tolist()


def _segments(starts: np.ndarray, ends: np.ndarray) -> list[np.ndarray]:
    """Columns of line segments ``starts[i] -> ends[i]`` (n, k) joined by gaps (NaN rows),
    for one line trace that draws them all."""
    n, k = starts.shape
    pts = np.full((3 * n, k), np.nan)
    pts[0::3], pts[1::3] = starts, ends
    return [pts[:, i] for i in range(k)]


def _lines3d(starts: np.ndarray, ends: np.ndarray, name: str, colour: str, width: float = 3,
             **extra: Any) -> dict[str, Any]:
    x, y, z = _segments(np.asarray(starts, float).reshape(-1, 3),
                        np.asarray(ends, float).reshape(-1, 3))
    return {"type": "scatter3d", "mode": "lines", "name": name, "x": numbers(x),
            "y": numbers(y), "z": numbers(z), "line": {"color": colour, "width": width},
            "hoverinfo": "skip", **extra}


def _points3d(p: np.ndarray, name: str, colour: Any, size: float = 4, symbol: str = "circle",
              text: Sequence[str] | None = None, **extra: Any) -> dict[str, Any]:
    p = np.asarray(p, float).reshape(-1, 3)
    trace = {"type": "scatter3d", "mode": "markers", "name": name, "x": numbers(p[:, 0]),
             "y": numbers(p[:, 1]), "z": numbers(p[:, 2]),
             "marker": {"color": colour, "size": size, "symbol": symbol}, **extra}
    if text is not None:
        trace["text"] = list(text)
        trace["hovertemplate"] = "%{text}<br>(%{x:.4g}, %{y:.4g}, %{z:.4g})<extra></extra>"
    return trace


def _scene_layout(title: str, unit: str, up: tuple[float, float, float],
                  eye: tuple[float, float, float], axes: Sequence[str]) -> dict[str, Any]:
    u = f" ({unit})" if unit else ""
    return {"title": {"text": title, "font": {"size": 14}},
            "margin": {"l": 0, "r": 0, "t": 40, "b": 0}, "height": 560,
            "legend": {"x": 0, "y": 1, "bgcolor": "rgba(255,255,255,0.7)"},
            "scene": {"aspectmode": "data",
                      "xaxis": {"title": {"text": axes[0] + u}},
                      "yaxis": {"title": {"text": axes[1] + u}},
                      "zaxis": {"title": {"text": axes[2] + u}},
                      "camera": {"up": dict(zip("xyz", up, strict=True)),
                                 "eye": dict(zip("xyz", eye, strict=True))}}}


CAMERA_AXES = ("x (right)", "y (down)", "z (forward)")


def frustum(rays: np.ndarray, depth: float, cam_from_frame: np.ndarray | None = None
            ) -> tuple[np.ndarray, np.ndarray]:
    """Line segments (starts, ends) of a camera frustum: its centre to the image corners at
    ``depth`` along z and the far rectangle. ``rays`` (4, 2): the normalised coordinates of
    the image corners in order. ``cam_from_frame`` (4x4): draw in that frame instead of the
    camera's."""
    corners = np.hstack([rays, np.ones((4, 1))]) * depth
    starts = np.vstack([np.zeros((4, 3)), corners])
    ends = np.vstack([corners, np.roll(corners, -1, axis=0)])
    if cam_from_frame is not None:
        R, t = cam_from_frame[:3, :3], cam_from_frame[:3, 3]
        starts, ends = (starts - t) @ R, (ends - t) @ R  # p_F = R^T (p_C - t)
    return starts, ends


def mirror_quads(normals: np.ndarray, distances: np.ndarray, virtual_points: np.ndarray,
                 margin: float = 0.15) -> np.ndarray:
    """The part of each mirror that shows the points: (m, 4, 3) corners (camera frame) of a
    square on the plane ``n . x = d`` around where the camera's rays to the virtual points
    (m, k, 3; the points reflected in that mirror) meet it, ``margin`` wider on each side."""
    n = np.asarray(normals, float).reshape(-1, 3)
    d = np.asarray(distances, float).reshape(-1)
    v = np.asarray(virtual_points, float).reshape(len(n), -1, 3)
    scale = d[:, None] / np.einsum("mkj,mj->mk", v, n)
    hits = v * scale[:, :, None]
    centre = hits.mean(axis=1)
    u, w = tangent_basis(n)
    rel = hits - centre[:, None]
    half = np.maximum(np.abs(np.einsum("mkj,mj->mk", rel, u)).max(axis=1),
                      np.abs(np.einsum("mkj,mj->mk", rel, w)).max(axis=1))
    return squares(centre, n, np.maximum(half * (1 + margin), 0.05 * d))


def squares(centres: np.ndarray, normals: np.ndarray, halves: np.ndarray) -> np.ndarray:
    """(m, 4, 3) corners of squares of half-side ``halves`` (m,) about ``centres`` (m, 3),
    each in the plane through its centre with that unit normal (m, 3)."""
    n = np.asarray(normals, float).reshape(-1, 3)
    u, w = tangent_basis(n)
    signs = np.array([(-1, -1), (1, -1), (1, 1), (-1, 1)], float)
    h = np.asarray(halves, float).reshape(-1, 1, 1)
    return (np.asarray(centres, float).reshape(-1, 1, 3)
            + h * (signs[None, :, :1] * u[:, None] + signs[None, :, 1:] * w[:, None]))


def _quads_mesh(quads: np.ndarray, name: str, colour: str, opacity: float) -> dict[str, Any]:
    q = quads.reshape(-1, 3)
    base = 4 * np.arange(len(quads))
    i = np.concatenate([base, base])
    j = np.concatenate([base + 1, base + 2])
    k = np.concatenate([base + 2, base + 3])
    return {"type": "mesh3d", "name": name, "showlegend": True, "x": numbers(q[:, 0]),
            "y": numbers(q[:, 1]), "z": numbers(q[:, 2]), "i": i.tolist(), "j": j.tolist(),
            "k": k.tolist(), "color": colour, "opacity": opacity, "hoverinfo": "name"}


def scene_figure(points_in_cam: np.ndarray, point_ids: Sequence[str], corner_rays: np.ndarray,
                 normals: np.ndarray, distances: np.ndarray, shown: Sequence[int],
                 virtual_points: np.ndarray, outliers_virtual: np.ndarray,
                 suggested: Sequence[tuple[np.ndarray, str]] = (), unit: str = "",
                 title: str = "") -> Figure:
    """The calibration in the camera frame: the camera (frustum and axes), the base points,
    the mirrors ``shown`` (indices into ``normals`` (m, 3) / ``distances`` (m,), the planes
    ``n . x = d``) as patches with their virtual points (``virtual_points`` (len(shown), k,
    3)), every virtual camera centre (the camera reflected in each mirror: a cloud that
    reads at 1000 mirrors as at 5), the outlier observations (``outliers_virtual`` (o, 3),
    where the outlying points' reflections are) and ``suggested`` mirrors (normal, label)
    drawn where the capture's mirrors are, tilted to the suggested normal."""
    P = np.asarray(points_in_cam, float).reshape(-1, 3)
    n = np.asarray(normals, float).reshape(-1, 3)
    d = np.asarray(distances, float).reshape(-1)
    reach = float(np.median(d)) if len(d) else float(np.linalg.norm(P, axis=1).max() or 1.0)
    traces = []
    s, e = frustum(np.asarray(corner_rays, float), 0.25 * reach)
    traces.append(_lines3d(s, e, "camera", "#444444", 2))
    for axis, colour, label in zip(np.eye(3), AXIS_COLOURS, CAMERA_AXES, strict=True):
        traces.append(_lines3d(np.zeros((1, 3)), axis[None] * 0.15 * reach, f"camera {label}",
                               colour, 5, showlegend=False))
    traces.append(_points3d(P, "base points", "black", 3, text=list(point_ids)))
    if len(shown):
        V = np.asarray(virtual_points, float).reshape(len(shown), -1, 3)
        quads = mirror_quads(n[list(shown)], d[list(shown)], V)
        label = (f"mirrors ({len(shown)} of {len(n)} shown)" if len(shown) < len(n)
                 else f"mirrors ({len(n)})")
        traces.append(_quads_mesh(quads, label, MIRROR, 0.25))
        traces.append(_points3d(V.reshape(-1, 3), "virtual points (shown mirrors)",
                                VIRTUAL, 2, opacity=0.5))
    if len(n):
        traces.append(_points3d(2.0 * d[:, None] * n, f"virtual cameras ({len(n)})", VIRTUAL,
                                3 if len(n) < 100 else 2, symbol="diamond", opacity=0.6))
    o = np.asarray(outliers_virtual, float).reshape(-1, 3)
    if len(o):
        # a square: WebGL markers are font glyphs, and "x" has none in common fonts
        traces.append(_points3d(o, f"outliers ({len(o)})", OUTLIER, 5, symbol="square"))
    if suggested and len(shown):
        centre = quads.reshape(-1, 3).mean(axis=0)
        half = float(np.median(np.linalg.norm(quads[:, 0] - quads.mean(axis=1), axis=1)))
        half /= np.sqrt(2.0)
        for k, (normal, label) in enumerate(suggested):
            ns = np.asarray(normal, float) / np.linalg.norm(normal)
            quad = squares(centre[None], ns[None], np.array([half]))
            traces.append(_quads_mesh(quad, f"suggested mirror {k + 1}: {label}",
                                      SUGGESTED, 0.45))
            traces.append(_lines3d(centre[None], (centre + 0.5 * reach * ns)[None],
                                   f"suggested normal {k + 1}", SUGGESTED, 6,
                                   showlegend=False))
    layout = _scene_layout(title or "the calibration in the camera frame", unit,
                           (0, -1, 0), (0.85, -0.85, -1.5), CAMERA_AXES)
    return {"data": traces, "layout": layout}


def sphere_coordinates(normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Normals (m, 3; camera frame) as (tilt from the optical axis, azimuth) in degrees,
    the azimuth from the camera x axis towards y (clockwise as the image is seen)."""
    n = np.asarray(normals, float).reshape(-1, 3)
    n = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    tilt = np.degrees(np.arccos(np.clip(n[:, 2], -1.0, 1.0)))
    return tilt, np.degrees(np.arctan2(n[:, 1], n[:, 0]))


def normals_figure(normals: np.ndarray, distances: np.ndarray | None, names: Sequence[str],
                   suggested: Sequence[tuple[np.ndarray, str]] = (), unit: str = "") -> Figure:
    """The mirror normals (m, 3; unit, camera frame, camera towards mirror) on the unit
    sphere, as seen from behind the camera in an equidistant projection about the optical
    axis (the radius is the normal's tilt from it, the angle its direction as in the image:
    right of centre is a mirror turned to the right), coloured by the mirror's distance,
    with the suggested next normals (``distances`` None: one colour). A 2-D plot: the
    capture's coverage reads at a glance and 1000 normals cost no WebGL."""
    tilt, azimuth = sphere_coordinates(normals)
    traces: list[dict[str, Any]] = []
    if len(tilt):
        traces.append({"type": "scatterpolar", "mode": "markers",
                       "name": f"mirror normals ({len(tilt)})", "r": numbers(tilt, 2),
                       "theta": numbers(azimuth, 2), "text": list(names),
                       "hovertemplate": "%{text}: tilt %{r:.1f} deg, towards %{theta:.0f} deg"
                                        "<extra></extra>",
                       "marker": {"size": 7, "color": MIRROR} if distances is None else {
                           "size": 7, "color": numbers(distances), "colorscale": "Viridis",
                           "showscale": True, "colorbar": {"title": {"text": "distance" + (
                               f" ({unit})" if unit else "")}, "len": 0.7}}})
    else:  # no normal yet (a live capture's start): the polar axes all the same
        traces.append({"type": "scatterpolar", "mode": "markers", "r": [], "theta": [],
                       "name": "no mirror normals yet", "hoverinfo": "skip"})
    for k, (normal, label) in enumerate(suggested):
        t, az = sphere_coordinates(np.asarray(normal, float)[None])
        traces.append({"type": "scatterpolar", "mode": "markers",
                       "name": f"suggested {k + 1}: {label}", "r": numbers(t, 2),
                       "theta": numbers(az, 2),
                       "marker": {"size": 14, "symbol": "diamond", "color": SUGGESTED,
                                  "line": {"color": "black", "width": 1}}})
    top = float(max(np.max(tilt, initial=0.0), max(
        (sphere_coordinates(np.asarray(n, float)[None])[0][0] for n, _ in suggested),
        default=0.0)))
    layout = {"title": {"text": "mirror normals seen from behind the camera: what the capture "
                                "covered", "font": {"size": 14}},
              "height": 480, "margin": {"l": 60, "r": 40, "t": 50, "b": 30},
              "legend": {"x": 0, "y": -0.05, "orientation": "h"},
              "polar": {"domain": {"x": [0.0, 0.84]},  # the colour bar beside, clear of it
                        "radialaxis": {"range": [0, max(10.0, 5 * np.ceil(top / 5 + 0.5))],
                                       "ticksuffix": " deg", "angle": 45, "nticks": 5},
                        "angularaxis": {"rotation": 0, "direction": "clockwise",
                                        "tickvals": [0, 90, 180, 270],
                                        "ticktext": ["+x (right)", "+y (down)", "-x (left)",
                                                     "-y (up)"]}}}
    return {"data": traces, "layout": layout}


def bars_figure(groups: Sequence[tuple[str, Sequence[str], Sequence[float]]],
                title: str, height: int = 260,
                targets: Sequence[float | None] | None = None) -> Figure:
    """Bar charts side by side, one per ``(axis title, bar names, values)`` group (e.g. the
    3-sigma of the attitude and of the position per camera axis). ``targets``: per group a
    value to reach (None: none), drawn as a dashed line, the bars green where within it and
    orange where not."""
    traces, layout = [], {"title": {"text": title, "font": {"size": 14}}, "height": height,
                          "showlegend": False, "margin": {"l": 60, "r": 20, "t": 40, "b": 40}}
    shapes = []
    gap, width = 0.08, (1.0 - 0.08 * (len(groups) - 1)) / max(len(groups), 1)
    for k, (axis_title, names, values) in enumerate(groups):
        sfx = "" if k == 0 else str(k + 1)
        v = numbers(values, 6)
        target = targets[k] if targets is not None else None
        colour: Any = AXIS_COLOURS[k % 3]
        if target is not None:
            colour = [INLIER if x is not None and x <= target else OUTLIER for x in v]
        traces.append({"type": "bar", "x": list(names), "y": v, "xaxis": f"x{sfx}",
                       "yaxis": f"y{sfx}", "marker": {"color": colour},
                       "text": [f"{x:.3g}" if x is not None else "-" for x in v],
                       "textposition": "auto" if target is None else "outside",
                       "cliponaxis": False, "hoverinfo": "x+y"})
        lo = k * (width + gap)
        layout[f"xaxis{sfx}"] = {"domain": [lo, lo + width], "anchor": f"y{sfx}"}
        layout[f"yaxis{sfx}"] = {"title": {"text": axis_title}, "anchor": f"x{sfx}",
                                 "rangemode": "tozero"}
        if target is not None:
            top = max([x for x in v if x is not None] + [target])
            layout[f"yaxis{sfx}"]["range"] = [0.0, 1.15 * top]
            shapes.append({"type": "line", "xref": f"x{sfx} domain", "yref": f"y{sfx}",
                           "x0": 0, "x1": 1, "y0": target, "y1": target,
                           "line": {"color": "#222222", "width": 2, "dash": "dash"}})
    if shapes:
        layout["shapes"] = shapes
    return {"data": traces, "layout": layout}


def histogram_figure(inliers: np.ndarray, outliers: np.ndarray, sigma: float | None,
                     fitted_fraction: float = 0.0, bins: int = 40) -> Figure:
    """Residual norms (px) of the inliers as a histogram, the outliers beside them (clipped
    at the histogram's end), and the Rayleigh density of the norm of a 2-D Gaussian error of
    ``sigma`` px per axis scaled to the inlier count (dashed). A fit absorbs part of the
    noise: with ``fitted_fraction`` = parameters / measurements the residuals of a correct
    model follow the Rayleigh density at ``sigma * sqrt(1 - fitted_fraction)`` (solid; the
    average leverage), which is the curve the bars should follow."""
    inl = np.asarray(inliers, float)
    out = np.asarray(outliers, float)
    top = float(max(np.percentile(inl, 99.5) * 1.15 if inl.size else 1.0,
                    4.0 * sigma if sigma else 0.0, 1e-3))
    edges = np.linspace(0.0, top, bins + 1)
    mids, width = 0.5 * (edges[1:] + edges[:-1]), edges[1] - edges[0]
    counts, _ = np.histogram(np.minimum(inl, top), edges)
    traces = [{"type": "bar", "x": numbers(mids), "y": counts.tolist(), "width": width,
               "name": f"inliers ({inl.size})", "marker": {"color": "#1f77b4"},
               "opacity": 0.8}]
    if out.size:
        oc, _ = np.histogram(np.minimum(out, top - 0.5 * width), edges)
        traces.append({"type": "bar", "x": numbers(mids), "y": oc.tolist(), "width": width,
                       "name": f"outliers ({out.size}; clipped at {top:.3g} px)",
                       "marker": {"color": OUTLIER}, "opacity": 0.8})
    if sigma and sigma > 0 and inl.size:
        r = np.linspace(0.0, top, 200)
        shrunk = sigma * np.sqrt(max(1.0 - fitted_fraction, 0.0))
        curves = [(sigma, f"Rayleigh at the sigma used, {sigma:.3g} px", "dash")]
        if fitted_fraction > 0.005 and shrunk > 0:
            curves.insert(0, (shrunk, f"expected residuals: Rayleigh at {sigma:.3g} px x "
                                      f"sqrt(1 - {fitted_fraction:.2f} fitted)", "solid"))
        for s_, name, dash in curves:
            density = r / s_**2 * np.exp(-0.5 * (r / s_) ** 2)
            traces.append({"type": "scatter", "mode": "lines", "x": numbers(r),
                           "y": numbers(density * inl.size * width, 3), "name": name,
                           "line": {"color": "black", "width": 2, "dash": dash}})
    layout = {"title": {"text": "residuals: reprojection error of every observation",
                        "font": {"size": 14}}, "barmode": "overlay", "height": 380,
              "xaxis": {"title": {"text": "reprojection error (px)"}},
              "yaxis": {"title": {"text": "observations"}},
              "legend": {"x": 0.55, "y": 0.98}, "margin": {"l": 60, "r": 20, "t": 40, "b": 50}}
    return {"data": traces, "layout": layout}


def image_layout(width: int, height: int, title: str = "", image_uri: str | None = None,
                 plot_height: int = 520) -> dict[str, Any]:
    """A plot in pixel coordinates of a ``width`` x ``height`` image (y down, equal scale),
    the image itself behind it when ``image_uri`` (a data: URI, or a URL the page can load;
    any size: it is stretched over the image's pixels) is given."""
    layout: dict[str, Any] = {
        "title": {"text": title, "font": {"size": 13}}, "height": plot_height,
        "margin": {"l": 50, "r": 10, "t": 40, "b": 40}, "showlegend": True,
        "legend": {"orientation": "h", "y": -0.06},
        "xaxis": {"range": [0, width], "constrain": "domain", "showgrid": False,
                  "zeroline": False},
        "yaxis": {"range": [height, 0], "scaleanchor": "x", "constrain": "domain",
                  "showgrid": False, "zeroline": False},
        "plot_bgcolor": "#f4f4f4"}
    if image_uri:
        layout["images"] = [{"source": image_uri, "xref": "x", "yref": "y", "x": 0, "y": 0,
                             "sizex": width, "sizey": height, "sizing": "stretch",
                             "layer": "below", "xanchor": "left", "yanchor": "top"}]
    return layout


def residual_gain(observed: np.ndarray, predicted: np.ndarray, width: int,
                  fraction: float = 0.04) -> float:
    """A round magnification (1, 2 or 5 times a power of ten) that draws the median residual
    at about ``fraction`` of the image width (and never shrinks it)."""
    if not len(observed):
        return 1.0
    med = float(np.median(np.linalg.norm(predicted - observed, axis=1)))
    target = max(fraction * width / max(med, 1e-3), 1.0)
    power = 10 ** np.floor(np.log10(target))
    return float(max(m * power for m in (1, 2, 5) if m * power <= target))


def pixel_markers(pixels: np.ndarray, name: str, text: Sequence[str] | None = None
                  ) -> dict[str, Any]:
    """Detected image points (k, 2 px) as open green circles (``text``: their hover labels)."""
    p = np.asarray(pixels, float).reshape(-1, 2)
    trace = {"type": "scatter", "mode": "markers", "x": numbers(p[:, 0], 2),
             "y": numbers(p[:, 1], 2), "name": name,
             "marker": {"symbol": "circle-open", "size": 8, "color": INLIER,
                        "line": {"width": 2}}}
    if text is not None:
        trace.update(text=list(text), hoverinfo="text")
    else:
        trace["hoverinfo"] = "x+y"
    return trace


def frame_figure(width: int, height: int, points: np.ndarray | None, image_uri: str | None,
                 title: str = "") -> Figure:
    """A camera frame (``width`` x ``height`` px; ``image_uri`` as :func:`image_layout`) with
    the points detected in it (k, 2 px; None: none found)."""
    found = np.zeros((0, 2)) if points is None else np.asarray(points, float).reshape(-1, 2)
    name = f"detected points ({len(found)})" if len(found) else "no board found"
    return {"data": [pixel_markers(found, name)],
            "layout": image_layout(width, height, title, image_uri)}


def overlay_traces(observed: np.ndarray, predicted: np.ndarray, outlier: np.ndarray,
                   ids: Sequence[str], gain: float) -> list[dict[str, Any]]:
    """One image's observations (k, 2 px): observed corners, the residual vectors
    (reprojected - observed) magnified ``gain`` times, and the outliers marked."""
    o = np.asarray(observed, float).reshape(-1, 2)
    q = np.asarray(predicted, float).reshape(-1, 2)
    bad = np.asarray(outlier, bool)
    ok = np.isfinite(q).all(axis=1)
    err = np.linalg.norm(q - o, axis=1)
    labels = [f"{pid}: {e:.3g} px" if np.isfinite(e) else f"{pid}: not reprojected"
              for pid, e in zip(ids, err, strict=True)]
    traces = []
    good = ok & ~bad
    x, y = _segments(o[good], o[good] + gain * (q[good] - o[good]))
    traces.append({"type": "scatter", "mode": "lines", "x": numbers(x, 2), "y": numbers(y, 2),
                   "name": f"residual x{gain:g}", "line": {"color": RESIDUAL, "width": 2.5},
                   "hoverinfo": "skip"})
    traces.append(pixel_markers(o[~bad], "observed",
                                [t for t, b in zip(labels, bad, strict=True) if not b]))
    if bad.any():
        traces.append({"type": "scatter", "mode": "markers", "x": numbers(o[bad, 0], 2),
                       "y": numbers(o[bad, 1], 2), "name": f"outliers ({int(bad.sum())})",
                       "text": [t for t, b in zip(labels, bad, strict=True) if b],
                       "hoverinfo": "text",
                       "marker": {"symbol": "x", "size": 11, "color": OUTLIER}})
        x, y = _segments(o[bad & ok], q[bad & ok])
        traces.append({"type": "scatter", "mode": "lines", "x": numbers(x, 2),
                       "y": numbers(y, 2), "name": "outlier to its reprojection (x1)",
                       "line": {"color": OUTLIER, "width": 1, "dash": "dot"},
                       "hoverinfo": "skip"})
    return traces


def distortion_figure(width: int, height: int, grid: np.ndarray, displacement: np.ndarray,
                      seen: np.ndarray, columns: int) -> Figure:
    """The lens distortion over the whole image: at each ``grid`` pixel (g, 2) its
    ``displacement`` (g, 2 px) from where a pinhole of the same focal lengths and principal
    point would put the ray, as a map of its size and as arrows; ``seen`` (s, 2): the
    observed pixels (where the board was seen, i.e. where the data constrain the model).
    ``grid`` is row-major with ``columns`` points per row."""
    g = np.asarray(grid, float).reshape(-1, 2)
    dv = np.asarray(displacement, float).reshape(-1, 2)
    mag = np.linalg.norm(dv, axis=1).reshape(-1, columns)
    xs, ys = g[:columns, 0], g[::columns, 1]
    finite = mag[np.isfinite(mag)]
    top = float(finite.max()) if finite.size else 0.0
    step = float(np.hypot(*(g[1] - g[0]))) if len(g) > 1 else 1.0
    gain = 0.9 * step / top if top > 0 else 1.0
    x, y = _segments(g, g + gain * dv)
    traces = [{"type": "heatmap", "x": numbers(xs, 1), "y": numbers(ys, 1),
               "z": numbers(mag, 3), "colorscale": [[0, "#ffffff"], [1, "#e6550d"]],
               "zsmooth": "best", "opacity": 0.85,
               "colorbar": {"title": {"text": "px"}}, "name": "displacement",
               "hovertemplate": "(%{x:.0f}, %{y:.0f}): %{z:.3g} px<extra></extra>"},
              {"type": "scatter", "mode": "lines", "x": numbers(x, 1), "y": numbers(y, 1),
               "line": {"color": "#222222", "width": 1.5},
               "name": f"displacement x{gain:.3g}", "hoverinfo": "skip"}]
    s = np.asarray(seen, float).reshape(-1, 2)
    if len(s):
        traces.append({"type": "scatter", "mode": "markers", "x": numbers(s[:, 0], 1),
                       "y": numbers(s[:, 1], 1), "name": f"observed pixels ({len(s)})",
                       "marker": {"size": 4, "color": "#1f77b4", "opacity": 0.8},
                       "hoverinfo": "skip"})
    layout = image_layout(width, height, "distortion: displacement from the pinhole image "
                          f"(max {top:.3g} px), and where the board was seen")
    return {"data": traces, "layout": layout}


def rig_figure(cams_from_base: Sequence[np.ndarray], names: Sequence[str],
               corner_rays: Sequence[np.ndarray], points_in_base: np.ndarray,
               unit: str = "") -> Figure:
    """Every camera of a rig (frustum and axes) and the base points, in the base frame."""
    P = np.asarray(points_in_base, float).reshape(-1, 3)
    centres = np.array([-(T[:3, :3].T @ T[:3, 3]) for T in cams_from_base]).reshape(-1, 3)
    everything = np.vstack([P, centres])
    size = float(np.ptp(everything, axis=0).max()) or 1.0
    traces = [_points3d(P, "base points", "black", 3)]
    for T, name, rays, c in zip(cams_from_base, names, corner_rays, centres, strict=True):
        s, e = frustum(np.asarray(rays, float), 0.15 * size, T)
        traces.append(_lines3d(s, e, name, "#444444", 2, showlegend=False))
        for axis, colour in zip(T[:3, :3], AXIS_COLOURS, strict=True):  # rows: camera axes
            traces.append(_lines3d(c[None], (c + 0.1 * size * axis)[None], name, colour, 5,
                                   showlegend=False))
    traces.append({**_points3d(centres, "cameras", "#444444", 4, text=list(names)),
                   "mode": "markers+text", "textposition": "top center"})
    layout = _scene_layout("the rig in the base frame (camera axes: x red, y green, z blue)",
                           unit, (0, 0, 1), (1.4, 1.4, 1.0), ("base x", "base y", "base z"))
    return {"data": traces, "layout": layout}
