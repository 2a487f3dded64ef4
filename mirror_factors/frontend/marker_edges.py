"""Sub-pixel ArUco marker outlines from their outer edges, fitted in the lens's normalised plane.

A marker's outer border is a black square on white: its four edges are straight lines on the
target, and the images of straight lines through a plane mirror are straight in the camera's
normalised (undistorted) image plane. So each edge is located at sub-pixel precision along
profiles across it (:func:`_edge_points`: the position of the step that holds the profile's
light), the edge points are taken into the normalised plane through the lens, a line is
fitted to each edge there, and the marker's corners are the intersections of adjacent lines.
Its centre is the intersection of the diagonals (the image of the square's centre under the
homography a plane's image is in that plane).

Measured on the rendered fiducial plate of ``benchmarks/bench_captures.py`` (1280x720 OPENCV
lens, markers 40-79 px across, seeds 1-2, 4 views each): ``CORNER_REFINE_CONTOUR`` fits lines
to the thresholded contour's integer pixels; its corners are 1.1 px inside the true ones with
0.11-0.13 px of scatter along and across the diagonals, which leaves 0.080 px RMS per axis in
the centres, noise-free or not. From the edge fits: 0.014 px noise-free, 0.021 px with the
benchmark's blur, noise and JPEG. Integrated in the gamma-encoded grey, each fitted edge lay
0.28 px inside the true one (+-0.01 px; 0.00 with a linear gamma): the half-light level of a
gamma-encoded edge is nearer its black side. The same for all four edges, it moves the corners
but the centre by 0.005 px RMS (0.01 px at most, measured by moving the true edges 0.3 px
inwards).

The profiles are integrated in light, the grey decoded as ``(g / 255) ** DECODE_GAMMA`` (2.2,
as sRGB-like 8-bit images are encoded): blur mixes light, not encoded grey, and the encoding
raises the little light the blur carries into the black border from the white bits behind it
(0.5 % of white reads as 9 % grey), by an amount that differs with the bits next to each stretch
of the border. On small markers that bias is the same in every view of a marker: the held-out
640x480 plate (markers 17-33 px across, modules of 2.8-5.5 px; seeds 1-3, 30 views) had
0.049 px RMS per axis in the centres and one marker 0.11 px off on average, integrated in the
encoded grey (2 passes); 0.025 px and 0.036 px in light (3 passes). Shortening the profile's
reach (0.3 of a module instead of 0.45, or no 1.5 px floor) did not remove it (0.045-0.053 px
RMS, 0.09-0.11 px). On gamma-1 renders decoding with 2.2 costs little (0.027 -> 0.031 px RMS,
per-marker 0.028 -> 0.027 px).
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from mirror_factors.core.cameras import Camera

FloatArray = NDArray[np.float64]
EDGE_SPAN = (0.15, 0.85)  # the part of each edge sampled (clear of the corners' blur)
PROFILE_STEP = 0.25  # px between the samples of a profile across an edge
MIN_CONTRAST = 20.0  # grey levels between the black and white ends of a usable profile
PASSES = 3  # line fits, each profiling across the edges the previous one found
DECODE_GAMMA = 2.2  # 8-bit grey g is light (g / 255) ** DECODE_GAMMA (sRGB-like encoding)


def _lines_meet(a: FloatArray, b: FloatArray) -> FloatArray | None:
    """The point (2,) where homogeneous lines ``a`` and ``b`` (3,) cross (None: parallel)."""
    x = np.cross(a, b)
    if abs(x[2]) < 1e-15 or not np.isfinite(x).all():
        return None
    return x[:2] / x[2]


def diagonals_meet(quad: FloatArray) -> FloatArray | None:
    """Where the diagonals 0-2 and 1-3 of a quadrilateral (4, 2) cross (None: they do not)."""
    h = np.column_stack([quad, np.ones(4)])
    return _lines_meet(np.cross(h[0], h[2]), np.cross(h[1], h[3]))


def _fit_line(xy: FloatArray) -> FloatArray | None:
    """Total least-squares line (3,) ``a x + b y + c = 0``, (a, b) unit, through points
    (m, 2); points beyond 3 robust sigmas of a first fit are dropped and it is refitted."""
    keep = np.ones(len(xy), bool)
    line = None
    for _ in range(2):
        if keep.sum() < 3:
            return None
        p = xy[keep]
        mean = p.mean(axis=0)
        _, _, vt = np.linalg.svd(p - mean, full_matrices=False)
        n = vt[1]
        line = np.array([n[0], n[1], -n @ mean])
        r = xy @ line[:2] + line[2]
        scale = 1.4826 * np.median(np.abs(r[keep])) + 1e-12
        keep = np.abs(r) < 3.0 * scale
    return line


def _edge_points(image: NDArray[np.float32], pixels: FloatArray, normals: FloatArray,
                 reach: float) -> FloatArray:
    """Sub-pixel edge points (m, 2) from profiles of +-``reach`` px about ``pixels`` (k, 2)
    along ``normals`` (k, 2, unit, from the black inside to the white outside).

    Each profile's edge is where a step between its two ends' grey levels would hold the
    same amount of light: ``s_end - integral((g - dark) / (light - dark)) ds``. Unlike the
    half-way crossing of an interpolated profile, the integral of a blurred edge does not
    depend on where the edge falls between pixel centres (the crossing's error varies with
    that phase by +-0.07 px, which along an edge near a pixel row or column tilts its line);
    any symmetric blur leaves it unchanged, in light (``image``, linear in it), not in the
    gamma-encoded grey. Profiles of less than ``MIN_CONTRAST`` grey levels are skipped."""
    s = np.arange(-reach, reach + 1e-9, PROFILE_STEP)
    at = pixels[:, None, :] + s[None, :, None] * normals[:, None, :]
    grey = cv2.remap(image, at[..., 0].astype(np.float32), at[..., 1].astype(np.float32),
                     cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=np.nan)
    grey = grey.astype(float)
    end = max(2, len(s) // 5)
    dark, light = grey[:, :end].mean(axis=1), grey[:, -end:].mean(axis=1)
    with np.errstate(invalid="ignore"):
        contrast = 255.0 * ((np.maximum(light, 0.0) / 255.0) ** (1.0 / DECODE_GAMMA)
                            - (np.maximum(dark, 0.0) / 255.0) ** (1.0 / DECODE_GAMMA))
    ok = np.isfinite(grey).all(axis=1) & (contrast > MIN_CONTRAST)
    frac = (grey[ok] - dark[ok, None]) / (light - dark)[ok, None]
    # trapezoidal integral of the light fraction over [s_0, s_end]
    lit = PROFILE_STEP * (frac.sum(axis=1) - 0.5 * (frac[:, 0] + frac[:, -1]))
    return pixels[ok] + (s[-1] - lit)[:, None] * normals[ok]


def refine_marker_outline(gray: NDArray[np.uint8], corners_px: FloatArray, camera: Camera,
                          modules: int) -> FloatArray | None:
    """A marker's corners in ``camera``'s normalised image plane (4, 2), from line fits to
    its four outer edges; ``corners_px`` (4, 2): its corners in raw pixels, in order round
    the square (the detector's, within about a pixel); ``modules``: the marker's side in
    modules (bits and border), which bounds how far across an edge is looked. None when an
    edge has too few usable points (too little contrast, off the image)."""
    xy = camera.normalized_from_pixels(corners_px)
    side_px = float(np.mean(np.linalg.norm(np.roll(corners_px, -1, axis=0) - corners_px,
                                           axis=1)))
    # across the edge: not beyond half the black border's width inwards (the bits behind it)
    reach = float(np.clip(0.45 * side_px / modules, 1.5, 4.0))
    # the marker's neighbourhood only, as floats (profiles reach at most ~2 px beyond the
    # seed corners' box after the first pass moves the edges by about a pixel)
    pad = int(np.ceil(reach)) + 4
    x0, y0 = np.maximum(np.floor(corners_px.min(axis=0)).astype(int) - pad, 0)
    x1, y1 = np.ceil(corners_px.max(axis=0)).astype(int) + pad + 1
    # in light: blur spreads light linearly, the gamma encoding does not (see the module)
    image = (255.0 * (gray[y0:y1, x0:x1].astype(np.float32) / 255.0) ** DECODE_GAMMA
             ).astype(np.float32)
    origin = np.array([x0, y0], dtype=float)
    for _ in range(PASSES):
        centre = xy.mean(axis=0)
        lines = []
        for i in range(4):
            a, b = xy[i], xy[(i + 1) % 4]
            length_px = np.linalg.norm(camera.pixels_from_points([[*a, 1.0]])
                                       - camera.pixels_from_points([[*b, 1.0]]))
            t = np.linspace(*EDGE_SPAN, max(8, int(length_px * (EDGE_SPAN[1] - EDGE_SPAN[0]))))
            pts = a + t[:, None] * (b - a)
            eps = 1e-3 * (b - a)
            # the edge's direction in pixels, through the lens at each sample
            fwd = camera.pixels_from_points(np.column_stack([pts + eps, np.ones(len(t))]))
            back = camera.pixels_from_points(np.column_stack([pts - eps, np.ones(len(t))]))
            px = camera.pixels_from_points(np.column_stack([pts, np.ones(len(t))]))
            d = fwd - back
            normals = np.column_stack([d[:, 1], -d[:, 0]]) / np.linalg.norm(d, axis=1)[:, None]
            inward = camera.pixels_from_points([[*centre, 1.0]])[0] - px
            normals *= np.where((normals * inward).sum(axis=1) > 0, -1.0, 1.0)[:, None]
            edge = _edge_points(image, px - origin, normals, reach) + origin
            if len(edge) < max(4, len(t) // 2):
                return None
            line = _fit_line(camera.normalized_from_pixels(edge))
            if line is None:
                return None
            lines.append(line)
        refined = [_lines_meet(lines[i - 1], lines[i]) for i in range(4)]
        if any(c is None for c in refined):
            return None
        xy = np.array(refined)
    return xy
