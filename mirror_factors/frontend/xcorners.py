"""Sub-pixel X-corners of a board whose squares carry markers (ChArUco), refined over the
marker-free pixels only.

``cv2.cornerSubPix`` solves for the point that every image gradient in a window is
orthogonal to; on a ChArUco board the window around an X-corner also takes in the edges of
the markers inside the two white squares, whose lines do not pass through the corner and
pull it off (rendered truth, noiseless: 0.059 px RMS against 0.022 px on a plain chessboard
of the same geometry). Here the same estimator (the gradient-weighted least squares point of
Foerstner and cornerSubPix) is solved over the pixels of the window that lie outside every
marker, each marker grown by half its margin inside its square, so that the square edges
through the corner (and their blur) are kept whole and the markers' edges left out. Which
pixels those are is found in board coordinates through a homography fitted to the
neighbouring corners, so perspective and the lens's local distortion are followed. With a
``camera`` whose lens bends lines, each window is resampled so that the board's edges are
straight in it (as ``targets.straightened_subpix`` does for a chessboard's corners): over
lens-curved edges the gradients pull the corner towards the edges' tangents, on their convex
side (OPENCV k1 = -0.35, f = 640 px: 0.01-0.02 px outwards beyond 200 px from the centre).
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from mirror_factors.core.cameras import Camera

FloatArray = NDArray[np.float64]

PRESMOOTH_SIGMA = 1.0  # px: Gaussian smoothing of the image before its gradients are taken
MAX_HALF_WINDOW = 20  # px: the largest half-window
MAX_ITER = 20
EPS_PX = 1e-3  # px: a step below this ends the iteration
MAX_SHIFT = 2  # px: a corner refined further than this from its first estimate keeps that
MIN_ANCHORS = 7  # points a local homography is fitted to, at least
REACH = (1.5, 2.5)  # squares: the anchors a corner's homography is fitted to (then, wider)
MARKER_GROW = 0.5  # of a marker's margin inside its square: how far its mask reaches beyond it
STRAIGHT_BELOW = 1e-3  # px: a window bent less than this by the lens is refined as it is


def lens_pixels(camera: Camera, xy: FloatArray) -> FloatArray:
    """Raw pixels (..., 2) of normalised image points ``xy`` (..., 2) through ``camera``."""
    flat = np.asarray(xy, dtype=float).reshape(-1, 2)
    return camera.pixels_from_points(np.column_stack([flat, np.ones(len(flat))])
                                     ).reshape(np.shape(xy))


def local_lens(camera: Camera, c: FloatArray, eps: float = 1e-4
               ) -> tuple[FloatArray, FloatArray, FloatArray] | None:
    """The lens about the pixel ``c`` (2,): the normalised point ``x0`` (2,) there, the
    derivative ``J`` (2, 2) of pixels by normalised coordinates at ``x0`` and its inverse;
    None off the lens's domain. ``s(p) = c + J (N(p) - x0)`` (``N``: undistortion) takes
    raw pixels to straightened ones, lines straight and the identity to first order at ``c``;
    ``W(s) = D(x0 + J^-1 (s - c))`` is its inverse."""
    x0 = camera.normalized_from_pixels(np.asarray(c, dtype=float).reshape(1, 2))[0]
    if not np.isfinite(x0).all():
        return None
    steps = x0 + np.array([[eps, 0.0], [-eps, 0.0], [0.0, eps], [0.0, -eps]])
    d = lens_pixels(camera, steps)
    J = np.column_stack([d[0] - d[1], d[2] - d[3]]) / (2 * eps)
    if not np.isfinite(J).all() or abs(np.linalg.det(J)) < 1e-12:
        return None
    return x0, J, np.linalg.inv(J)


def bilinear(image: NDArray[np.float32], x: FloatArray, y: FloatArray) -> FloatArray:
    """``image`` sampled at (x, y) (any shape) by bilinear interpolation in float64, edges
    replicated (``cv2.remap`` rounds positions to 1/32 px, a 0.03 px step)."""
    h, w = image.shape
    x = np.clip(x, 0.0, w - 1.0)
    y = np.clip(y, 0.0, h - 1.0)
    x0 = np.minimum(np.floor(x).astype(np.intp), w - 2)
    y0 = np.minimum(np.floor(y).astype(np.intp), h - 2)
    fx, fy = x - x0, y - y0
    img = image.astype(np.float64, copy=False)
    top = img[y0, x0] * (1 - fx) + img[y0, x0 + 1] * fx
    bottom = img[y0 + 1, x0] * (1 - fx) + img[y0 + 1, x0 + 1] * fx
    return top * (1 - fy) + bottom * fy


def local_homography(anchor_xy: FloatArray, anchor_px: FloatArray, centre: FloatArray,
                     reach: float) -> FloatArray | None:
    """Board-plane -> image homography (3, 3) fitted to the anchors (``anchor_xy`` (M, 2)
    board units, ``anchor_px`` (M, 2) px) within ``reach`` (board units) of ``centre`` (2,);
    ``None`` unless ``MIN_ANCHORS`` or more of them span the plane (no line holds them all:
    the smaller spread across their principal axes at least a quarter of the larger) and
    fit it within 1 px RMS."""
    near = np.linalg.norm(anchor_xy - centre, axis=1) <= reach
    if near.sum() < MIN_ANCHORS:
        return None
    src, dst = anchor_xy[near], anchor_px[near]
    spread = np.linalg.svd(src - src.mean(axis=0), compute_uv=False)
    if spread[1] < 0.25 * spread[0]:
        return None
    H, _ = cv2.findHomography(src, dst, 0)
    if H is None or not np.isfinite(H).all():
        return None
    fit = cv2.perspectiveTransform(src.reshape(-1, 1, 2), H).reshape(-1, 2)
    if np.sqrt(np.mean(np.sum((fit - dst) ** 2, axis=1))) > 1.0:
        return None
    return H


def marker_free(shape: tuple[int, int], origin: tuple[int, int], H: FloatArray,
                markers: FloatArray, grow: float) -> NDArray[np.bool_]:
    """Which pixels of a window (``shape`` (rows, cols), its top-left pixel at ``origin``
    (u, v)) lie outside the image under ``H`` (board -> image) of every axis-aligned marker
    (K, 4, 2) grown by ``grow`` (board units) on every side."""
    mask = np.ones(shape, np.uint8)
    lo = markers.min(axis=1) - grow  # (K, 2)
    hi = markers.max(axis=1) + grow
    for (x0, y0), (x1, y1) in zip(lo, hi, strict=True):
        quad = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
        poly = cv2.perspectiveTransform(quad.reshape(-1, 1, 2), H).reshape(-1, 2) - origin
        cv2.fillConvexPoly(mask, np.round(poly * 16).astype(np.int32), 0, cv2.LINE_8, 4)
    return mask.astype(bool)


def solve_xcorner(uv: FloatArray, gx: FloatArray, gy: FloatArray, keep: NDArray[np.bool_],
                  start: FloatArray, r: int) -> FloatArray | None:
    """The point (2,) px every gradient (``gx``, ``gy`` (M,)) at the pixels ``uv`` (M, 2) it
    keeps (``keep`` (M,)) is orthogonal to, in the least-squares sense with cornerSubPix's
    weights (a Gaussian of the half-window ``r`` px, cut to the window around the current
    point), iterated from ``start`` (2,); ``None`` when its system is singular or it moves
    over ``MAX_SHIFT`` px from ``start``."""
    q = np.asarray(start, dtype=float).copy()
    for _ in range(MAX_ITER):
        d = uv - q
        wgt = np.exp(-np.sum(d * d, axis=1) / (r * r)) * keep * np.all(np.abs(d) <= r, axis=1)
        gxx, gxy, gyy = wgt * gx * gx, wgt * gx * gy, wgt * gy * gy
        A = np.array([[gxx.sum(), gxy.sum()], [gxy.sum(), gyy.sum()]])
        if np.linalg.cond(A) > 1e6:
            return None
        rhs = np.array([gxx @ uv[:, 0] + gxy @ uv[:, 1], gxy @ uv[:, 0] + gyy @ uv[:, 1]])
        new = np.linalg.solve(A, rhs)
        if np.linalg.norm(new - start) > MAX_SHIFT:
            return None
        moved = np.linalg.norm(new - q)
        q = new
        if moved < EPS_PX:
            break
    return q


def straightened_gradients(smooth: NDArray[np.float32], origin: tuple[int, int],
                           camera: Camera, lens: tuple[FloatArray, FloatArray, FloatArray],
                           p0: FloatArray, centre: tuple[int, int], m: int
                           ) -> tuple[FloatArray, FloatArray] | bool | None:
    """The gradients (each ((2m+1)^2,), row-major) of the window of half-size ``m`` about the
    pixel ``centre`` (u, v), resampled at ``W(p)`` (:func:`local_lens` about ``p0``, from
    ``lens``) in ``smooth`` (whose top-left pixel is ``origin`` (u, v) of the image), by
    central differences of a window one pixel wider; None when the lens bends it by under
    ``STRAIGHT_BELOW`` px, False where the lens does not map it."""
    x0, _, inv = lens
    cu, cv = centre
    wv, wu = np.mgrid[cv - m - 1:cv + m + 2, cu - m - 1:cu + m + 2].astype(float)
    rel = np.stack([wu - p0[0], wv - p0[1]], axis=-1)
    with np.errstate(all="ignore"):
        warped = lens_pixels(camera, x0 + rel @ inv.T)
    bend = np.abs(warped - np.stack([wu, wv], axis=-1)).max()
    if not np.isfinite(bend):
        return False
    if bend < STRAIGHT_BELOW:
        return None
    patch = bilinear(smooth, warped[..., 0] - origin[0], warped[..., 1] - origin[1])
    return ((0.5 * (patch[1:-1, 2:] - patch[1:-1, :-2])).ravel(),
            (0.5 * (patch[2:, 1:-1] - patch[:-2, 1:-1])).ravel())


def _window_frame(camera: Camera | None, p0: FloatArray, anchor_xy: FloatArray,
                  anchor_px: FloatArray, anchor_norm: FloatArray | None, corner: FloatArray,
                  square: float):
    """The lens about ``p0`` (:func:`local_lens`; None without a camera or off its domain)
    and the corner's local homography (board -> pixels, straightened about ``p0`` where
    there is a lens; None: no well-spread anchors within ``REACH`` squares)."""
    lens = None if camera is None else local_lens(camera, p0)
    board, anchors = anchor_xy, anchor_px
    if lens is not None:  # the anchors in pixels straightened about p0
        anchors = p0 + (anchor_norm - lens[0]) @ lens[1].T
        ok = np.isfinite(anchors).all(axis=1)
        board, anchors = anchor_xy[ok], anchors[ok]
    H = local_homography(board, anchors, corner, REACH[0] * square)
    if H is None:
        H = local_homography(board, anchors, corner, REACH[1] * square)
    return lens, H


def refine_xcorners(gray: NDArray[np.uint8], pixels: FloatArray, corner_xy: FloatArray,
                    markers: FloatArray, square: float, anchor_xy: FloatArray,
                    anchor_px: FloatArray, mask_markers: bool = True,
                    camera: Camera | None = None) -> FloatArray:
    """X-corners (N, 2) refined over the marker-free pixels of each corner's window.

    ``gray``: the image (H, W); ``pixels`` (N, 2): the corners' first estimates (px);
    ``corner_xy`` (N, 2): the same corners on the board (board units); ``markers`` (K, 4, 2):
    the markers' corners on the board (axis-aligned squares, board units); ``square``: the
    square's side (board units); ``anchor_xy`` (M, 2) / ``anchor_px`` (M, 2): board points
    and their pixels (e.g. the corners and the decoded markers' centres) to which each
    corner's local homography (:func:`local_homography`, within ``REACH`` squares) is fitted.
    The half-window is half the local corner spacing (2 to ``MAX_HALF_WINDOW`` px), the
    gradients those of the image smoothed by ``PRESMOOTH_SIGMA``, weighted as cornerSubPix
    weights them; each marker is grown by ``MARKER_GROW`` of its margin, so that its blurred
    edge stays out while the square edges keep theirs. A corner whose neighbourhood gives no
    homography, whose system is singular, or which would move over ``MAX_SHIFT`` px keeps
    its first estimate. ``mask_markers=False`` solves over the whole window (for
    comparison: the markers' bias). ``camera``: each window straightened through its lens
    (:func:`local_lens`; the anchors taken into the same straightened pixels, the corner
    mapped back), unless the lens bends it less than ``STRAIGHT_BELOW`` px.
    """
    height, width = gray.shape
    # the gradients over the corners' bounding box and the windows' reach beyond it
    pad = MAX_HALF_WINDOW + MAX_SHIFT + 8
    u0, v0 = (np.floor(np.asarray(pixels).min(axis=0)).astype(int) - pad).clip(0)
    u1, v1 = np.ceil(np.asarray(pixels).max(axis=0)).astype(int) + pad
    smooth = cv2.GaussianBlur(gray[v0:v1, u0:u1].astype(np.float32), (0, 0), PRESMOOTH_SIGMA)
    gx = np.zeros(gray.shape, np.float32)
    gy = np.zeros(gray.shape, np.float32)
    gx[v0:v1, u0:u1] = cv2.Sobel(smooth, cv2.CV_32F, 1, 0, ksize=1, scale=0.5)
    gy[v0:v1, u0:u1] = cv2.Sobel(smooth, cv2.CV_32F, 0, 1, ksize=1, scale=0.5)
    side = markers[:, :, 0].max(axis=1) - markers[:, :, 0].min(axis=1)
    grow = MARKER_GROW * 0.5 * (square - float(np.median(side)))  # board units
    out = np.asarray(pixels, dtype=float).copy()
    anchor_norm = None if camera is None else camera.normalized_from_pixels(anchor_px)
    for k, p0 in enumerate(out):
        lens, H = _window_frame(camera, p0, anchor_xy, anchor_px, anchor_norm, corner_xy[k],
                                square)
        if H is None:
            continue
        # local spacing: the image of one square's steps from the corner
        x, y = corner_xy[k]
        steps = np.array([[x + square, y], [x, y + square], [x - square, y], [x, y - square]])
        ends = cv2.perspectiveTransform(steps.reshape(-1, 1, 2), H).reshape(-1, 2)
        spacing = float(np.linalg.norm(ends - p0, axis=1).min())
        r = int(np.clip(round(0.5 * spacing), 2, MAX_HALF_WINDOW))
        cu, cv = int(round(p0[0])), int(round(p0[1]))
        m = r + MAX_SHIFT + 1  # the pixels any window within MAX_SHIFT of the start covers
        if cu - m < 0 or cv - m < 0 or cu + m >= width or cv + m >= height:
            continue
        vv, uu = np.mgrid[cv - m:cv + m + 1, cu - m:cu + m + 1]
        uv = np.column_stack([uu.ravel(), vv.ravel()]).astype(float)
        keep = np.ones(len(uv), bool)
        if mask_markers:
            near = np.abs(markers.mean(axis=1) - corner_xy[k]).max(axis=1) < 2 * square
            keep = marker_free(uu.shape, (cu - m, cv - m), H, markers[near], grow).ravel()
        Gx = gx[vv, uu].ravel().astype(float)
        Gy = gy[vv, uu].ravel().astype(float)
        if lens is not None:
            straight = straightened_gradients(smooth, (u0, v0), camera, lens, p0, (cu, cv), m)
            if straight is False:  # off the lens's domain
                continue
            if straight is None:  # hardly bent
                lens = None
            else:
                Gx, Gy = straight
        q = solve_xcorner(uv, Gx, Gy, keep, p0, r)
        if q is None:
            continue
        if lens is not None:
            q = lens_pixels(camera, lens[0] + lens[2] @ (q - p0))
            if not np.isfinite(q).all():
                continue
        out[k] = q
    return out
