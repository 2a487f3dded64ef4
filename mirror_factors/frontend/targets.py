"""Calibration targets seen through a mirror: chessboard, ChArUco and ArUco (OpenCV).

A mirror flips handedness, which breaks the usual detectors in two ways, handled here:

* chessboard corners come back in an order that may be mirrored or rotated with respect to
  the board. Every ordering the grid allows (4, or 8 for a square grid) is tried; the
  reflected PnP of the paper (negated image y, ``initializers.reflected_pnp``) has a
  solution with a small reprojection error only for orderings of the right handedness, which
  leaves the board's rotational symmetry (180 deg, or 90 deg for a square grid). The 180 deg
  one is settled by the colour of the first interior square when the board's colours break
  it (``cols + rows`` odd, not square); else each image's turn is a discrete ambiguity,
  written as the observation file's ``symmetries`` and settled by ``calibrate``'s
  initializer with the geometry of all the images, and the base frame is defined up to
  that rotation (a warning says so);
* mirrored ArUco markers do not decode, so ChArUco boards are detected in the horizontally
  flipped image and the corners mapped back; their ids give the correspondences. Their
  pixels are then refined over the part of each corner's window clear of the markers
  (``frontend.xcorners``): the markers' edges bias ``cornerSubPix``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import partial

import cv2
import numpy as np
from numpy.typing import NDArray

from initializers.reflected_pnp import reflected_candidates
from mirror_factors.core.cameras import Camera
from mirror_factors.errors import InputError
from mirror_factors.frontend.marker_edges import diagonals_meet, refine_marker_outline
from mirror_factors.frontend.xcorners import (
    STRAIGHT_BELOW,
    bilinear,
    lens_pixels,
    refine_xcorners,
)

FloatArray = NDArray[np.float64]
MAX_GRID = 200  # inner corners (or squares) per side; beyond, no detector finds the board


def reflected_fit_px(points: FloatArray, pixels: FloatArray,
                     camera: Camera) -> tuple[float, FloatArray | None]:
    """RMS pixel error of the best reflected PnP fit (inf when there is none), and the
    virtual camera centre ``-A^T b`` in the base frame.

    The fit is a pose followed by a reflection, ``p' = A p + b`` with det A = -1: for a
    non-planar target only a correspondence of mirror handedness reaches a small error. A
    planar target's mirrored correspondence also fits, seen from behind the plane, which
    the virtual centre tells.
    """
    xy = camera.normalized_from_pixels(pixels)
    if not np.all(np.isfinite(xy)):
        return float("inf"), None
    cand = reflected_candidates(points, xy)
    best, centre = float("inf"), None
    for A, b in zip(cand.A, cand.b, strict=True):
        uv = camera.pixels_from_points(points @ A.T + b)
        if np.all(np.isfinite(uv)):
            err = float(np.sqrt(np.mean(np.sum((uv - pixels) ** 2, axis=1))))
            if err < best:
                best, centre = err, -A.T @ b
    return best, centre


@dataclass(frozen=True)
class ChessboardTarget:
    """A chessboard of ``cols`` x ``rows`` inner corners, spacing ``square`` (any unit).

    Points ``P1..`` in row-major order (``cols`` per row), ``z = 0``: ``P1`` at the origin,
    ``P2`` along +x, ``P(cols+1)`` along +y. ``first_square`` is the colour of the interior
    square between P1, P2, P(cols+1) and P(cols+2) on the physical board; it fixes the
    board's 180 degree symmetry when ``cols + rows`` is odd.
    """

    cols: int
    rows: int
    square: float
    first_square: str = "black"

    def __post_init__(self) -> None:
        if not (3 <= self.cols <= MAX_GRID and 3 <= self.rows <= MAX_GRID):
            raise InputError(f"a chessboard has 3 to {MAX_GRID} inner corners per side, got "
                             f"{self.cols}x{self.rows}")
        if not (self.square > 0 and np.isfinite(self.square)):
            raise InputError(f"the square size must be a positive length, got {self.square}")
        if self.first_square not in ("black", "white"):
            raise InputError(f"the first square is black or white, not {self.first_square!r}")

    @property
    def ids(self) -> list[str]:
        return [f"P{i + 1}" for i in range(self.cols * self.rows)]

    def points(self) -> FloatArray:
        j, i = np.mgrid[0: self.rows, 0: self.cols]
        return np.column_stack([i.ravel() * self.square, j.ravel() * self.square,
                                np.zeros(i.size)])

    @property
    def colour_breaks_symmetry(self) -> bool:
        return (self.cols + self.rows) % 2 == 1 and self.cols != self.rows

    def orderings(self) -> list[NDArray[np.intp]]:
        """Index permutations of a detection onto P1.. that the grid's symmetry allows."""
        grid = np.arange(self.cols * self.rows).reshape(self.rows, self.cols)
        perms = [grid, grid[::-1], grid[:, ::-1], grid[::-1, ::-1]]
        if self.cols == self.rows:
            perms += [p.T for p in perms]
        return [p.ravel() for p in perms]

    def rotate180(self, order: NDArray[np.intp]) -> NDArray[np.intp]:
        return order.reshape(self.rows, self.cols)[::-1, ::-1].ravel()

    def symmetries(self) -> list[dict[str, str]]:
        """The relabellings (id -> id, see ``ObservationSet.symmetries``) under which the board
        looks the same: none when the colour of the first square breaks its symmetry, else
        the 180 deg turn, and the 90 deg ones of a square grid."""
        if self.colour_breaks_symmetry:
            return []
        grid = np.arange(self.cols * self.rows).reshape(self.rows, self.cols)
        turns = [grid[::-1, ::-1]]
        if self.cols == self.rows:
            turns += [np.rot90(grid, 1), np.rot90(grid, 3)]
        ids = self.ids
        return [{ids[i]: ids[k] for k, i in enumerate(turn.ravel())} for turn in turns]


SEARCH_SIZE = 1000  # px: the size large frames are searched at
REDUCE_ABOVE = 1280  # px: frames larger than this are searched at SEARCH_SIZE
MAX_HALF_WINDOW = 15  # px: the refinement's largest half-window
PRESMOOTH_SIGMA = 1.0  # px: Gaussian smoothing of the image the corners are refined in
_SUBPIX = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-4)


def refine_corners(gray: NDArray[np.uint8], corners: FloatArray, target: ChessboardTarget,
                   camera: Camera | None = None) -> FloatArray:
    """Corners (N, 2) refined at full resolution by ``cv2.cornerSubPix`` in the image smoothed
    by a 1 px Gaussian, the half-window half the smallest corner spacing (2 to 15 px); with a
    ``camera`` whose lens bends straight lines, in each corner's patch resampled so that the
    board's edges are straight there (:func:`straightened_subpix`).

    The window is as large as the squares allow (its edge reaches the neighbouring corners
    only at the grid's most foreshortened spacing): the larger the window, the more edge
    pixels average out noise, JPEG and blur (a blur of sigma up to a quarter of the window
    lies inside it). A symmetric smoothing does not move an X-corner's saddle; it takes off
    the pixel noise the gradients would pick up. Measured against rendered truth
    (``benchmarks/bench_captures.py``) this is unbiased (mean signed error under 0.01 px)
    where ``findChessboardCornersSB``'s own corners are biased by 0.01-0.06 px frame by frame
    and heavy-tailed on small squares (worst 0.5-0.8 px at 14 px squares, against 0.12-0.22
    px refined); on the bundled real frames the corners fit a homography after undistortion
    better than with a sixth of the spacing (0.17 against 0.22 px RMS).
    """
    grid = corners.reshape(target.rows, target.cols, 2)
    spacing = min(np.linalg.norm(np.diff(grid, axis=0), axis=-1).min(),
                  np.linalg.norm(np.diff(grid, axis=1), axis=-1).min())
    win = int(np.clip(round(0.5 * spacing), 2, MAX_HALF_WINDOW))
    smooth = cv2.GaussianBlur(gray.astype(np.float32), (0, 0), PRESMOOTH_SIGMA)
    if camera is not None:
        return straightened_subpix(smooth, corners, win, camera)
    out = cv2.cornerSubPix(smooth, corners.astype(np.float32).reshape(-1, 1, 2), (win, win),
                           (-1, -1), _SUBPIX)
    return np.asarray(out, dtype=float).reshape(-1, 2)


def straightened_subpix(smooth: NDArray[np.float32], corners: FloatArray, win: int,
                        camera: Camera) -> FloatArray:
    """``cv2.cornerSubPix`` (half-window ``win``) of each corner (N, 2) in a patch of
    ``smooth`` resampled through ``camera``'s lens so that straight lines on the board are
    straight in it, the result mapped back to raw pixels.

    Over a lens-curved edge the window's gradients pull the corner towards the edge's
    tangents, on its convex side: on a strong barrel lens (OPENCV k1 = -0.35, f = 640 px)
    0.01-0.02 px outwards beyond 200 px from the centre with a 15 px half-window, a bias
    repeated in every view that ``calibrate``'s intrinsics check reads as intrinsics that do
    not fit. A smaller window would take it off but lose the window's averaging of noise and
    blur. The patch is the corner's neighbourhood in undistorted coordinates, mapped by the
    inverse of the lens's local Jacobian at the corner back to raw pixel scale: ``W(p) =
    D(x0 + J^-1 (p - c))`` (``D`` the lens from the normalised plane, ``x0`` the corner
    there, ``J`` the derivative of ``D`` at ``x0``, ``c`` the starting corner), so ``W`` is
    the identity to first order at the corner and its samples fall within a small fraction
    of a pixel of the original pixel centres near it; the same window then sees the same
    pixels' gradients, edges straightened. A corner whose patch the lens does not map (off
    its domain) or hardly bends (under ``STRAIGHT_BELOW`` px) is refined as it is.
    """
    c = np.asarray(corners, dtype=float).reshape(-1, 2)
    plain = np.asarray(cv2.cornerSubPix(smooth, c.astype(np.float32).reshape(-1, 1, 2),
                                        (win, win), (-1, -1), _SUBPIX),
                       dtype=float).reshape(-1, 2)
    half = win + 3  # the window, the gradients' pixel and room for the corner to move
    x0 = camera.normalized_from_pixels(c)
    eps = 1e-4
    lens = partial(lens_pixels, camera)  # normalised points (..., 2) -> raw pixels
    jx = (lens(x0 + [eps, 0.0]) - lens(x0 - [eps, 0.0])) / (2 * eps)  # (N, 2): dD/dx
    jy = (lens(x0 + [0.0, eps]) - lens(x0 - [0.0, eps])) / (2 * eps)
    jac = np.stack([jx, jy], axis=-1)  # (N, 2, 2): column k = dD/dx_k
    det = jac[:, 0, 0] * jac[:, 1, 1] - jac[:, 0, 1] * jac[:, 1, 0]
    with np.errstate(all="ignore"):  # a corner off the lens's domain: NaN, refined as it is
        inv = np.stack([np.stack([jac[:, 1, 1], -jac[:, 0, 1]], axis=-1),
                        np.stack([-jac[:, 1, 0], jac[:, 0, 0]], axis=-1)], axis=1) \
            / np.where(np.abs(det) > 1e-12, det, np.nan)[:, None, None]
    base = np.round(c)
    o = np.arange(-half, half + 1, dtype=float)
    oy, ox = np.meshgrid(o, o, indexing="ij")
    grid = np.stack([ox, oy], axis=-1)  # (S, S, 2) offsets from base
    rel = base[:, None, None, :] + grid[None] - c[:, None, None, :]  # p - c, (N, S, S, 2)
    with np.errstate(all="ignore"):
        warped = lens(x0[:, None, None, :] + np.einsum("nij,nabj->nabi", inv, rel))
    bend = np.abs(warped - base[:, None, None, :] - grid[None]).max(axis=(1, 2, 3))
    out = plain.copy()
    for k in np.flatnonzero(np.isfinite(bend) & (bend >= STRAIGHT_BELOW)):
        patch = bilinear(smooth, warped[k, ..., 0], warped[k, ..., 1]).astype(np.float32)
        start = (c[k] - base[k] + half).astype(np.float32).reshape(1, 1, 2)
        q = np.asarray(cv2.cornerSubPix(patch, start, (win, win), (-1, -1), _SUBPIX),
                       dtype=float).reshape(2)
        p = base[k] + q - half
        back = lens(x0[k] + inv[k] @ (p - c[k]))
        if np.isfinite(back).all():
            out[k] = back
    return out


SADDLE_REACH = 0.3  # of the way from a corner to its four squares' centres: where they are sampled
SADDLE_MIN = 0.3  # a corner's saddle contrast, of the grid's median, below which it is no corner


def saddle_grid(gray: NDArray[np.uint8], corners: FloatArray, size: tuple[int, int]) -> bool:
    """Whether every corner of a detected grid of ``size`` (cols, rows) is an X-junction of
    the board: its two diagonally opposite squares alike and both unlike the other two, by
    at least ``SADDLE_MIN`` of the grid's median contrast, with the colours alternating from
    corner to corner as a chessboard's do.

    ``findChessboardCornersSB`` can return a grid with a row skipped and the outer corners of
    the last squares (L-junctions against the white margin) taken for a row of inner corners;
    that grid still fits a homography loosely and its labels are wrong. The squares are
    sampled ``SADDLE_REACH`` of the way towards their centres along the grid's own local
    spacing (bilinear, in the image smoothed by 1 px), so perspective, lens distortion and
    blur leave a true corner's pattern in place.
    """
    cols, rows = size
    g = corners.reshape(rows, cols, 2).astype(np.float64)
    a = np.gradient(g, axis=1)  # one spacing along a row (a board has 3+ corners a side)
    b = np.gradient(g, axis=0)  # along a column
    offsets = [(1, 1), (-1, -1), (1, -1), (-1, 1)]
    pts = np.stack([g + SADDLE_REACH * (i * a + j * b) for i, j in offsets])  # (4, R, C, 2)
    h, w = gray.shape
    lo = np.clip(np.floor(pts.reshape(-1, 2).min(axis=0)) - 8, 0, [w - 1, h - 1]).astype(int)
    hi = np.clip(np.ceil(pts.reshape(-1, 2).max(axis=0)) + 9, 1, [w, h]).astype(int)
    crop = gray[lo[1]:hi[1], lo[0]:hi[0]].astype(np.float32)  # the grid's box only
    smooth = cv2.GaussianBlur(crop, (0, 0), PRESMOOTH_SIGMA)
    flat = (pts.reshape(1, -1, 2) - lo).astype(np.float32)
    v = cv2.remap(smooth, flat[..., 0], flat[..., 1], cv2.INTER_LINEAR,
                  borderMode=cv2.BORDER_REPLICATE).reshape(4, rows, cols).astype(np.float64)
    # diagonal pair (+,+)/(-,-) against (+,-)/(-,+): all four differences of one sign
    diffs = np.stack([v[0] - v[2], v[0] - v[3], v[1] - v[2], v[1] - v[3]])
    parity = np.where((np.add.outer(np.arange(rows), np.arange(cols)) % 2) == 0, 1.0, -1.0)
    signed = diffs * parity
    if np.median(signed.min(axis=0)) < 0:  # the first corner's pair is the dark one
        signed = -signed
    score = signed.min(axis=0)
    contrast = float(np.median(score))
    return contrast > 0 and bool(np.all(score > SADDLE_MIN * contrast))


def whole_board(gray: NDArray[np.uint8], corners: FloatArray, size: tuple[int, int]) -> bool:
    """Whether a detected grid of ``size`` (cols, rows) inner corners is a whole board: the
    ring of squares just beyond its outer squares (1.5 spacings out from the outer corners)
    is inside the image and does not go on alternating dark and light on any side, as it
    would where the board continues (a part of a larger board, or one cut by the mirror's
    or the image's edge)."""
    cols, rows = size
    g = corners.reshape(rows, cols, 2)
    sides = [g[0] + 1.5 * (g[0] - g[1]), g[-1] + 1.5 * (g[-1] - g[-2]),
             g[:, 0] + 1.5 * (g[:, 0] - g[:, 1]), g[:, -1] + 1.5 * (g[:, -1] - g[:, -2])]
    h, w = gray.shape
    # the board's own contrast: the squares between its first two rows of corners
    first = (g[0, :-1] + g[0, 1:] + g[1, :-1] + g[1, 1:]) / 4.0
    vals = gray[np.round(first[:, 1]).astype(int), np.round(first[:, 0]).astype(int)]
    contrast = np.abs(np.diff(vals.astype(float))).mean()
    for ring in sides:
        # square centres of the ring: halfway between consecutive extrapolated corners
        centres = (ring[:-1] + ring[1:]) / 2.0
        if not np.all((centres >= 1) & (centres < [w - 1, h - 1])):
            return False
        v = gray[np.round(centres[:, 1]).astype(int),
                 np.round(centres[:, 0]).astype(int)].astype(float)
        if len(v) > 1 and np.abs(np.diff(v)).mean() > 0.5 * contrast:
            return False
    return True


GLANCE_SCALE = 0.3  # the glance after a failed search: a copy at this fraction of its size
GLANCE_MIN = 320  # px: the glance's copy is not reduced below this (longest side)
GLANCE_CLAHE_CLIP = 2.0  # contrast limit of the glance's local histogram equalisation


def search_image(gray: NDArray[np.uint8]) -> tuple[NDArray[np.uint8], float]:
    """The image the first search runs on and its scale to ``gray``: frames larger than
    ``REDUCE_ABOVE`` px reduced to ``SEARCH_SIZE`` px, others as they are (scale 1)."""
    if max(gray.shape) <= REDUCE_ABOVE:
        return gray, 1.0
    scale = SEARCH_SIZE / max(gray.shape)
    return cv2.resize(gray, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA), scale


def one_corner_less(gray: NDArray[np.uint8], target: ChessboardTarget,
                    seen: list[tuple[int, int]] | None) -> bool:
    """Whether ``gray`` shows a whole board of one inner corner less a side than ``target``
    (:func:`whole_board`): the squares counted instead of the inner corners. Its size is
    appended to ``seen``."""
    smaller = (target.cols - 1, target.rows - 1)
    if min(smaller) < 3:
        return False
    found, corners = cv2.findChessboardCornersSB(gray, smaller)
    if not (found and whole_board(gray, np.asarray(corners, dtype=float).reshape(-1, 2),
                                  smaller)):
        return False
    if seen is not None:
        seen.append(smaller)
    return True


def glance(search: NDArray[np.uint8], target: ChessboardTarget,
           seen: list[tuple[int, int]] | None = None) -> bool:
    """After ``findChessboardCornersSB`` failed on ``search`` (the image at the search's
    resolution): whether the slower searches are worth running, judged by a quick search of
    a copy reduced to 0.3 of that size (not below 320 px): about a tenth of the pixels.

    A whole board of one corner less a side (the squares counted instead of the inner
    corners; :func:`whole_board`) is looked for first; found, its size goes to ``seen`` and
    the answer is no. Else the board itself, in the copy with its local contrast equalised
    (CLAHE): the slower searches run only where that copy shows it (a dark, low-contrast or
    motion-blurred board that the first search missed, say; without the equalisation the
    glance lost such frames that the fallbacks find), so a frame
    without a board, or with a part of one cut by the mirror's edge, is given up at the cost
    of the first search and two quick ones, about that of a frame that succeeds, where the
    fallbacks cost 3-30x more (``benchmarks/bench_detect_failures.py``; its ``--validate``
    counts the detections on every rendered capture and bundled frame, altered too, with
    and without this glance).
    """
    scale = max(GLANCE_SCALE, min(1.0, GLANCE_MIN / max(search.shape)))
    small = search
    if scale < 1.0:
        small = cv2.resize(search, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    if one_corner_less(small, target, seen):
        return False
    # local contrast equalised: a dark, low-contrast or motion-blurred board (which only the
    # fallbacks found at full size) is found in the reduced copy too
    equalised = cv2.createCLAHE(GLANCE_CLAHE_CLIP, (8, 8)).apply(small)
    return bool(cv2.findChessboardCornersSB(equalised, (target.cols, target.rows))[0])


def find_chessboard(gray: NDArray[np.uint8], target: ChessboardTarget,
                    seen: list[tuple[int, int]] | None = None,
                    fail_fast: bool = True, check_grid: bool = True,
                    camera: Camera | None = None) -> FloatArray | None:
    """Inner corners (N, 2) in OpenCV's order, sub-pixel, or None.

    ``findChessboardCornersSB`` (frames larger than ``REDUCE_ABOVE`` px are searched at
    ``SEARCH_SIZE`` px), then its exhaustive search, then both at full resolution (the
    exhaustive search and the classic detector); every frame's corners are then refined at
    full resolution (:func:`refine_corners`: the accuracy flag's slower search is not
    needed).

    Where the first search fails, :func:`glance` decides whether the slower ones run (a
    whole board of one corner less a side goes to ``seen``; ``detect`` stops after three
    such frames). ``fail_fast=False`` runs every fallback on every frame the first search
    fails on (the behaviour before the glance, kept to measure against). A grid whose
    corners are not all X-junctions (:func:`saddle_grid`) is given up; ``check_grid=False``
    returns it (to measure the check against). ``camera``: the lens the corners are
    refined through (:func:`refine_corners`; None: in the raw image).
    """
    size = (target.cols, target.rows)
    search, scale = search_image(gray)
    ok, corners = cv2.findChessboardCornersSB(search, size)
    if not ok:
        if fail_fast:
            if not glance(search, target, seen):
                return None
        elif one_corner_less(search, target, seen):
            return None
        ok, corners = cv2.findChessboardCornersSB(search, size, flags=cv2.CALIB_CB_EXHAUSTIVE)
    if ok:
        if search is not gray:  # pixel centres: (u + 0.5) / scale - 0.5 in the full frame
            corners = (np.asarray(corners, dtype=float).reshape(-1, 2) + 0.5) / scale - 0.5
    else:
        if search is not gray:
            ok, corners = cv2.findChessboardCornersSB(gray, size,
                                                      flags=cv2.CALIB_CB_EXHAUSTIVE)
        if not ok:
            ok, corners = cv2.findChessboardCorners(
                gray, size, flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
            if not ok:
                return None
    refined = refine_corners(gray, np.asarray(corners, dtype=float).reshape(-1, 2), target,
                             camera)
    # a grid that is not all X-junctions is given up rather than written with wrong labels
    return refined if not check_grid or saddle_grid(gray, refined, size) else None


def first_square_colour(gray: NDArray[np.uint8], ordered: FloatArray,
                        target: ChessboardTarget) -> str:
    """Colour of the interior square at P1, against its neighbour along the row."""
    g = ordered.reshape(target.rows, target.cols, 2)

    def mean_in(quad: FloatArray) -> float:
        centre = quad.mean(axis=0)
        shrunk = (centre + 0.5 * (quad - centre)).astype(np.float32)
        mask = np.zeros(gray.shape, np.uint8)
        cv2.fillConvexPoly(mask, np.round(shrunk[[0, 1, 3, 2]]).astype(np.int32), 1)
        return float(cv2.mean(gray, mask)[0])

    first = mean_in(np.array([g[0, 0], g[0, 1], g[1, 0], g[1, 1]]))
    second = mean_in(np.array([g[0, 1], g[0, 2], g[1, 1], g[1, 2]]))
    return "black" if first < second else "white"


@dataclass
class BoardView:
    """One image's chessboard: corners (N, 2) and the mirror-consistent orderings."""

    name: str
    path: str
    corners: FloatArray
    orderings: list[NDArray[np.intp]]
    errors: list[float]
    colours: list[str] = field(default_factory=list)


def board_view(name: str, path: str, gray: NDArray[np.uint8], target: ChessboardTarget,
               camera: Camera, seen: list[tuple[int, int]] | None = None) -> BoardView | None:
    """Detect; keep the orderings whose reflected PnP fits (within 3x the best + 1 px) with
    the (virtual) camera in front of the board, on its -z side (P1 -> P2 to the right and
    P1 -> P(cols+1) downwards as seen from the front). ``seen``: see
    :func:`find_chessboard`."""
    corners = find_chessboard(gray, target, seen, camera=camera)
    if corners is None:
        return None
    pts = target.points()
    scored = []
    for order in target.orderings():
        # order[k] is the detection index of board point k
        err, centre = reflected_fit_px(pts, corners[order], camera)
        if centre is not None and centre[2] < 0:
            scored.append((err, order))
    if not scored:
        return None
    best = min(s for s, _ in scored)
    if not np.isfinite(best):
        return None
    keep = [(s, o) for s, o in scored if s <= 3.0 * best + 1.0]
    colours = [first_square_colour(gray, corners[o], target) for _, o in keep]
    return BoardView(name, path, corners, [o for _, o in keep], [s for s, _ in keep], colours)


def settle_orderings(views: list[BoardView], target: ChessboardTarget,
                     warnings: list[str]) -> list[tuple[BoardView, NDArray[np.intp]]]:
    """The views kept, each with one ordering: by colour when the board allows it (a view
    with no ordering of the right colour is left out, with a warning). A board whose colours
    do not break its symmetry keeps each view's first ordering: which of its turns an image
    shows is a discrete ambiguity of that image, written as the observation file's
    ``symmetries`` (:meth:`ChessboardTarget.symmetries`) for ``calibrate``'s initializer to
    settle with the geometry of all the images (``initializers.labels``)."""
    if target.colour_breaks_symmetry:
        kept = []
        for v in views:
            match = [o for o, c in zip(v.orderings, v.colours, strict=True)
                     if c == target.first_square]
            if match:
                kept.append((v, match[0]))
            else:
                warnings.append(f"image '{v.name}': no ordering puts a {target.first_square} "
                                "square at P1; skipped")
        return kept
    turn = "90 and 180" if target.cols == target.rows else "180"
    warnings.append(f"the board is symmetric under {turn} deg turns (its colours do not "
                    "break them): each image's labels are known up to those turns, and "
                    "calibrate chooses them by the geometry; the base frame is defined up to "
                    "such a turn, fixed by the labelling most images have as written")
    return [(v, v.orderings[0]) for v in views]


@dataclass(frozen=True)
class CharucoTarget:
    """A ChArUco board: ``cols`` x ``rows`` squares of ``square``, markers of ``marker``."""

    cols: int
    rows: int
    square: float
    marker: float
    dictionary: str = "DICT_5X5_100"

    def __post_init__(self) -> None:
        if not (3 <= self.cols <= MAX_GRID and 3 <= self.rows <= MAX_GRID):
            raise InputError(f"a ChArUco board has 3 to {MAX_GRID} squares per side, got "
                             f"{self.cols}x{self.rows}")
        if not (np.isfinite(self.square) and 0 < self.marker < self.square):
            raise InputError("the marker size must be positive and smaller than the square size")
        dictionary = aruco_dictionary(self.dictionary)
        markers = (self.cols * self.rows) // 2
        if markers > dictionary.bytesList.shape[0]:
            raise InputError(f"a {self.cols}x{self.rows} ChArUco board needs {markers} markers; "
                             f"{self.dictionary} has {dictionary.bytesList.shape[0]}")

    def board(self):
        return cv2.aruco.CharucoBoard((self.cols, self.rows), self.square, self.marker,
                                      aruco_dictionary(self.dictionary))

    def points(self) -> FloatArray:
        return np.asarray(self.board().getChessboardCorners(), dtype=float).reshape(-1, 3)

    @property
    def ids(self) -> list[str]:
        return [f"C{i}" for i in range(len(self.points()))]


def find_charuco_mirrored(gray: NDArray[np.uint8], target: CharucoTarget,
                          refine: bool = True, camera: Camera | None = None
                          ) -> tuple[NDArray[np.intp], FloatArray] | None:
    """ChArUco corner ids (k,) and raw pixels (k, 2) of a board seen in a mirror.

    The markers are decoded in the horizontally flipped image (a mirror view flipped is a
    direct view); pixel columns are mapped back with ``u -> (width - 1) - u``. With
    ``refine`` (the default) OpenCV's corners are refined over the marker-free pixels of
    each corner's window (:func:`refine_charuco_corners`; with ``camera``, in windows
    straightened through its lens).
    """
    detector = cv2.aruco.CharucoDetector(target.board())
    flipped = cv2.flip(gray, 1)
    corners, ids, marker_corners, marker_ids = detector.detectBoard(flipped)
    if ids is None or len(ids) < 4:
        return None
    right = gray.shape[1] - 1
    px = np.asarray(corners, dtype=float).reshape(-1, 2)
    px[:, 0] = right - px[:, 0]
    ids = np.asarray(ids, dtype=np.intp).ravel()
    if refine and marker_ids is not None:
        marker_px = np.asarray(marker_corners, dtype=float).reshape(-1, 4, 2)
        marker_px[:, :, 0] = right - marker_px[:, :, 0]
        px = refine_charuco_corners(gray, target, ids, px, np.ravel(marker_ids), marker_px,
                                    camera)
    return ids, px


def refine_charuco_corners(gray: NDArray[np.uint8], target: CharucoTarget,
                           ids: NDArray[np.intp], pixels: FloatArray,
                           marker_ids: NDArray[np.intp], marker_px: FloatArray,
                           camera: Camera | None = None) -> FloatArray:
    """ChArUco corners ``ids`` (k,) at ``pixels`` (k, 2) refined by
    :func:`~mirror_factors.frontend.xcorners.refine_xcorners` over the pixels outside the
    markers (each corner's window located on the board by a homography fitted, around it,
    to the corners and to the centres (the corners' means) of the decoded markers, whose
    corners ``marker_px`` (m, 4, 2) are raw pixels of the unflipped image, ids
    ``marker_ids`` (m,); markers of other boards' ids are not anchors).

    OpenCV's own refinement (``cornerSubPix`` in a window that takes in the markers' edges)
    is 2.5x less accurate than a chessboard's; against rendered truth
    (``benchmarks/bench_captures.py --only ChArUco --trials 10``: 1280x720, 7x5 squares of
    about 73 px) the corner error goes from 0.067 px mean / 0.375 px worst to 0.024 / 0.085,
    NEES 6.5 -> 5.2 (noiseless renders: 0.060 -> 0.017 px mean). A corner left without a
    local homography keeps OpenCV's estimate.
    """
    board = target.board()
    corner_xy = target.points()[:, :2]
    objects = np.asarray(board.getObjPoints(), dtype=float)[:, :, :2]  # (K, 4, 2)
    row = {int(m): k for k, m in enumerate(np.ravel(board.getIds()))}
    known = [j for j, m in enumerate(marker_ids) if int(m) in row]
    # the markers' centres: a marker's decoded corners are off by up to 1-2 px under blur
    # (its dark border spreads), evenly on every side, which leaves its centre in place
    anchor_xy = np.concatenate([corner_xy[ids]]
                               + [objects[row[int(marker_ids[j])]].mean(axis=0, keepdims=True)
                                  for j in known])
    anchor_px = np.concatenate([pixels] + [marker_px[j].mean(axis=0, keepdims=True)
                                           for j in known])
    return refine_xcorners(gray, pixels, corner_xy[ids], objects, target.square, anchor_xy,
                           anchor_px, camera=camera)


def aruco_dictionary(name: str):
    """The predefined ArUco dictionary ``name`` (e.g. ``DICT_4X4_50``)."""
    if not name.startswith("DICT_") or not hasattr(cv2.aruco, name):
        raise InputError(f"unknown ArUco dictionary {name!r}")
    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))


def aruco_detector(dictionary: str):
    """An ArUco detector whose corners are refined by line fits to the marker's contour
    (``cornerSubPix`` is biased on a square's outer corners: 0.2-0.6 px on rendered markers,
    against 0.02-0.15 px). The fiducials' centres start from these corners and refine the
    outline further (:func:`find_aruco_centres_mirrored`)."""
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_CONTOUR
    return cv2.aruco.ArucoDetector(aruco_dictionary(dictionary), params)


def find_aruco_centres_mirrored(gray: NDArray[np.uint8], detector,
                                marker_ids: dict[str, int], camera: Camera | None = None
                                ) -> dict[str, FloatArray]:
    """Raw pixel centres (2,) of the listed ArUco markers (point id -> marker id) seen in a
    mirror.

    Decoded by ``detector`` (:func:`aruco_detector`) in the horizontally flipped image; its
    corners only seed :func:`~mirror_factors.frontend.marker_edges.refine_marker_outline`,
    which fits lines to sub-pixel points of the marker's four outer edges in ``camera``'s
    normalised image plane (without ``camera``: a pinhole of the image's size, i.e. the raw
    pixels). A centre is the intersection of the refined outline's diagonals (the image of
    the square's centre under the homography a plane's image is in that plane), projected
    back through the lens. On the rendered fiducial plate of ``benchmarks/bench_captures.py``
    (markers 36-79 px across, OPENCV lens, blur, noise, JPEG; seeds 0-9) the centres ``detect``
    writes are 0.021 px from the truth on average (0.060 px at worst; on a 640x480 plate of
    markers 17-33 px, seeds 0-5: 0.030 / 0.112 px), against 0.099 (0.54)
    px from the contour-refined corners' diagonals (corners 1.1 px inside the true ones, with
    0.12 px of scatter). A marker whose outline cannot be refined (an edge within a few
    pixels of the image's border, or of too little contrast) keeps the detector's contour
    corners, intersected in the same plane: dropping it would leave its point to a KLT track
    in ``track_aruco``, which can be one followed from another mirror pose.
    """
    corners, ids, _ = detector.detectMarkers(cv2.flip(gray, 1))
    if ids is None:
        return {}
    h, w = gray.shape[:2]
    lens = camera if camera is not None else Camera("PINHOLE", w, h, (w, w, w / 2, h / 2))
    modules = int(detector.getDictionary().markerSize) \
        + 2 * int(detector.getDetectorParameters().markerBorderBits)
    by_marker = {int(i): np.asarray(c, dtype=float).reshape(4, 2)
                 for i, c in zip(np.ravel(ids), corners, strict=True)}
    out = {}
    for pid, mid in marker_ids.items():
        c = by_marker.get(int(mid))
        if c is None:
            continue
        c = np.column_stack([(w - 1) - c[:, 0], c[:, 1]])  # back into the unflipped image
        outline = refine_marker_outline(gray, c, lens, modules)
        if outline is None:  # an edge too near the image's border or too faint to fit
            xy = lens.normalized_from_pixels(c)
            outline = xy if np.isfinite(xy).all() else None
        centre = None if outline is None else diagonals_meet(outline)
        if centre is None:
            continue
        px = lens.pixels_from_points(np.array([[centre[0], centre[1], 1.0]]))[0]
        if np.isfinite(px).all():
            out[pid] = px
    return out
