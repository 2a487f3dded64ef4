"""Realistic mirror captures of known truth: a chessboard, a ChArUco board or a plate of ArUco
fiducials in the base frame (:class:`Board`, :func:`charuco_board`, :func:`aruco_plate`) seen
through a planar mirror, rendered through a COLMAP lens model, with the defects of real photos.

Rendering is exact inverse mapping: every pixel's rays are unprojected through the lens
(``Camera.normalized_from_pixels``, pycolmap), hit the mirror plane (inside its frame or
not), are reflected onto the board plane, and take the board's reflectance there. Pixels
whose four corners see one region of constant colour (a square, the margin, the mirror's
frame) take the mean of the corner values; the others (every edge) are supersampled with
``supersample`` x ``supersample`` jittered rays each, so edges are area-averaged without the
bias of a regular grid. Pixel centres are at integer coordinates (OpenCV's convention, the
one ``detect`` reports in), so the true corner pixels are ``Camera.pixels_from_points`` of
the reflected corners.

Then, in linear light: the lens's blur (Gaussian), defocus (a disk), motion (a line),
vignetting, shot and read noise; gamma, 8-bit quantisation and JPEG. Frames and units:
``cam_from_base`` is a 4x4 matrix ``p_C = R p_B + t`` (metres), each mirror is the paper's
``{x : normal . x = distance}`` in the camera frame {C}; board points are ``P1..`` of
:class:`~mirror_factors.frontend.targets.ChessboardTarget` (z = 0, row-major), a ChArUco
board's ``C0..`` of :class:`~mirror_factors.frontend.targets.CharucoTarget`, a plate's
marker centres ``F1..``. Markers are drawn by ``cv2.aruco`` onto texels of the board plane
and go through the same mapping and defects.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace

import cv2
import numpy as np
from numpy.typing import NDArray

from mirror_factors.core.cameras import Camera
from mirror_factors.core.geometry import reflect_points
from mirror_factors.core.simulation import mirror_normal
from mirror_factors.frontend.targets import ChessboardTarget

FloatArray = NDArray[np.float64]
# region codes of a ray (pixel corners of one pixel in one region and cell: not supersampled)
_ROOM, _FRAME, _MIRROR_ROOM, _SURROUND, _MARGIN, _SQUARES = range(6)


@dataclass(frozen=True)
class Board:
    """A chessboard of ``cols`` x ``rows`` inner corners, ``square`` metres.

    ``kind``: ``"printed"`` (paper on a backing, lit by the room: black 0.04, white 0.8 of
    the light, an illumination gradient) or ``"display"`` (emissive: black 0.03, white 0.9,
    uniform, a black bezel around its margin). ``margin``: the white border around the
    squares, in squares. The first interior square (between P1, P2, P(cols+1)) is
    ``first_square``.
    """

    cols: int
    rows: int
    square: float
    kind: str = "printed"
    margin: float = 0.7
    first_square: str = "black"

    @property
    def target(self) -> ChessboardTarget:
        return ChessboardTarget(self.cols, self.rows, self.square, self.first_square)

    @property
    def ids(self) -> list[str]:
        """The point ids ``detect`` writes, in the order of :meth:`points`."""
        return self.target.ids

    def points(self) -> FloatArray:
        """Board-frame points (N, 3), metres: the inner corners ``P1..``."""
        return self.target.points()

    @property
    def levels(self) -> tuple[float, float, float]:
        """Linear (black, white, surround) values: the surround is the backing of a printed
        board or a display's bezel."""
        return _levels(self.kind)

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """Board-frame (x0, x1, y0, y1) of the white margin's outer edge (m)."""
        s, m = self.square, self.margin * self.square
        return (-s - m, self.cols * s + m, -s - m, self.rows * s + m)


def _levels(kind: str) -> tuple[float, float, float]:
    return (0.04, 0.8, 0.25) if kind == "printed" else (0.03, 0.9, 0.02)


@dataclass(frozen=True)
class TexturedBoard:
    """A printed plane whose reflectance is a black and white ``texture`` (H, W) bool (True:
    white), texel (i, j) covering board-frame x in [j, j+1) * ``texel``, y in [i, i+1) *
    ``texel`` (metres; the texture's rows run along +y), with the ``ids`` and board-frame
    ``corners`` (N, 3) of its points and a white ``margin`` (m) around it. Made by
    :func:`charuco_board` or :func:`aruco_plate`; ``detect_args``: what ``detect`` is told
    of it (the fiducials file's content for a plate)."""

    texture: NDArray[np.bool_]
    texel: float
    point_ids: tuple[str, ...]
    corners: FloatArray
    margin: float
    detect_args: tuple[str, ...] = ()
    fiducials: dict | None = None
    kind: str = "printed"

    @property
    def ids(self) -> list[str]:
        return list(self.point_ids)

    def points(self) -> FloatArray:
        return np.asarray(self.corners, dtype=float)

    @property
    def levels(self) -> tuple[float, float, float]:
        return _levels(self.kind)

    @property
    def square(self) -> float:
        """The feature scale (m: the ChArUco square, the marker side) the staging keeps the
        points' margin to the image border in."""
        return self.margin

    @property
    def extent(self) -> tuple[float, float, float, float]:
        h, w = self.texture.shape
        m = self.margin
        return (-m, w * self.texel + m, -m, h * self.texel + m)


def _marker_texels(dictionary: str) -> int:
    """Modules across one marker of ``dictionary`` (its bits and a one-module black border)."""
    from mirror_factors.frontend.targets import aruco_dictionary

    return int(aruco_dictionary(dictionary).markerSize) + 2


def charuco_board(cols: int, rows: int, square: float, marker: float,
                  dictionary: str = "DICT_5X5_100", per_module: int = 4) -> TexturedBoard:
    """A ChArUco board as ``detect --charuco COLSxROWS --square S --marker M`` knows it
    (OpenCV's layout, :class:`~mirror_factors.frontend.targets.CharucoTarget`), drawn by
    ``cv2.aruco`` at ``per_module`` texels per marker module; ``marker / square`` must make
    the marker a whole number of modules of the square's texels (e.g. 0.7 for 7-module
    markers: 10 modules a square)."""
    from mirror_factors.frontend.targets import CharucoTarget

    target = CharucoTarget(cols, rows, square, marker, dictionary)
    modules = _marker_texels(dictionary)
    texel = marker / (modules * per_module)
    sq = square / texel
    if abs(sq - round(sq)) > 1e-6 or (round(sq) - modules * per_module) % 2:
        raise ValueError(f"marker {marker} / square {square} does not put the markers on "
                         "whole texels")
    sq = int(round(sq))
    image = target.board().generateImage((cols * sq, rows * sq), marginSize=0, borderBits=1)
    args = ("--charuco", f"{cols}x{rows}", "--square", f"{square:g}", "--marker",
            f"{marker:g}", "--dictionary", dictionary)
    return TexturedBoard(image > 127, texel, tuple(target.ids), target.points(), square,
                         args)


def aruco_plate(marker_ids: tuple[int, ...], centres: FloatArray, marker: float,
                size: tuple[float, float], dictionary: str = "DICT_4X4_50",
                per_module: int = 4) -> TexturedBoard:
    """A white plate of ``size`` (m) with ArUco markers of side ``marker`` centred at the
    board-frame ``centres`` (k, 2) (snapped to the texel grid): the fiducials ``F1..`` of
    ``detect --fiducials`` (``fiducials``: that file's content, the markers' centres)."""
    from mirror_factors.frontend.targets import aruco_dictionary

    modules = _marker_texels(dictionary)
    texel = marker / (modules * per_module)
    side = modules * per_module
    h, w = int(round(size[1] / texel)), int(round(size[0] / texel))
    texture = np.ones((h, w), bool)
    d = aruco_dictionary(dictionary)
    points = []
    for mid, (cx, cy) in zip(marker_ids, np.asarray(centres, dtype=float), strict=True):
        c0, r0 = int(round(cx / texel - side / 2)), int(round(cy / texel - side / 2))
        if not (0 <= c0 and c0 + side <= w and 0 <= r0 and r0 + side <= h):
            raise ValueError(f"marker {mid} at {cx, cy} is off the plate")
        texture[r0:r0 + side, c0:c0 + side] = cv2.aruco.generateImageMarker(
            d, int(mid), side, borderBits=1) > 127
        points.append([(c0 + side / 2) * texel, (r0 + side / 2) * texel, 0.0])
    ids = tuple(f"F{k + 1}" for k in range(len(points)))
    fid = {"points": {pid: p for pid, p in zip(ids, points, strict=True)},
           "aruco": {"dictionary": dictionary,
                     "markers": {pid: int(m) for pid, m in zip(ids, marker_ids, strict=True)}}}
    return TexturedBoard(texture, texel, ids, np.array(points), marker, (), fid)


AnyBoard = Board | TexturedBoard


@dataclass(frozen=True)
class Defects:
    """What makes a render look like a photo. Pixel quantities at the image's scale.

    ``blur_px``: the lens and demosaicking (Gaussian sigma); ``defocus_px``: radius of the
    defocus disk; ``motion_px``: length of a straight motion streak (a video sets it from
    the mirror's motion), at ``motion_deg`` from the image's x axis; ``full_well``: electrons
    at white (shot noise; 0: none), ``read_noise``: electrons; ``vignetting``: fraction of
    light lost at the image corners; ``jpeg``: quality 1-100 (0: lossless PNG); ``gamma``.
    """

    blur_px: float = 0.6
    defocus_px: float = 0.0
    motion_px: float = 0.0
    motion_deg: float = 0.0
    full_well: float = 4000.0
    read_noise: float = 4.0
    vignetting: float = 0.3
    jpeg: int = 90
    gamma: float = 2.2
    exposure: float = 0.9


@dataclass
class RenderedView:
    """One frame: ``image`` (H, W) uint8 (as decoded after JPEG), the true pixels (N, 2) of
    ``P1..`` (NaN where not seen), ``seen`` (N,): in the image and reflected by the mirror
    inside its frame; the mirror ``normal`` (3,) and ``distance`` (m) in {C}."""

    image: NDArray[np.uint8]
    corners_px: FloatArray
    seen: NDArray[np.bool_]
    normal: FloatArray
    distance: float


@dataclass
class RenderedCapture:
    """A rendered capture set: the camera it was rendered with, the board, ``cam_from_base``
    (4, 4), the views, and the defects used."""

    camera: Camera
    board: AnyBoard
    cam_from_base: FloatArray
    views: list[RenderedView]
    defects: Defects
    notes: list[str] = field(default_factory=list)

    @property
    def points_in_base(self) -> FloatArray:
        return self.board.points()


class Renderer:
    """Renders views of one board through one camera; the rays of the pixel corners are
    unprojected once and cached."""

    def __init__(self, camera: Camera, board: AnyBoard, cam_from_base: FloatArray,
                 supersample: int = 8, seed: int = 0) -> None:
        self.camera, self.board = camera, board
        self.T = np.asarray(cam_from_base, dtype=float)
        self.supersample = supersample
        self.rng = np.random.default_rng(seed)
        w, h = camera.width, camera.height
        u, v = np.meshgrid(np.arange(w + 1) - 0.5, np.arange(h + 1) - 0.5)
        self.corner_px = np.column_stack([u.ravel(), v.ravel()])
        self.corner_rays = camera.normalized_from_pixels(self.corner_px)
        # smooth room fields (linear light), seen outside the mirror and in it
        self.room = self._field(0.15, 0.5)
        self.mirror_room = self._field(0.1, 0.45)
        self.gradient = self.rng.uniform(-0.25, 0.25, 2)

    def _field(self, lo: float, hi: float) -> FloatArray:
        coarse = self.rng.uniform(lo, hi, (6, 8)).astype(np.float32)
        return cv2.resize(coarse, (self.camera.width + 1, self.camera.height + 1),
                          interpolation=cv2.INTER_CUBIC).astype(float)

    # ------------------------------------------------------------------ ray tracing
    def trace(self, rays: FloatArray, px: FloatArray, normal: FloatArray, distance: float,
              mirror: tuple[FloatArray, FloatArray, FloatArray, float, float, float]
              ) -> tuple[NDArray[np.int64], FloatArray]:
        """Cell codes (N,) and linear values (N,) of rays (N, 2) (normalised coordinates)
        from pixels ``px`` (N, 2); ``mirror``: (centre, e1, e2, half-width, half-height,
        frame width) in {C}, metres."""
        x, y = rays[:, 0], rays[:, 1]
        nx, ny, nz = normal
        code = np.full(len(rays), _ROOM, np.int64)
        value = self._sample(self.room, px)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = distance / (x * nx + y * ny + nz)
            ok = t > 0  # False for NaN rays too
        centre, e1, e2, hw, hh, fw = mirror
        qx, qy, qz = t * x - centre[0], t * y - centre[1], t - centre[2]
        a = np.abs(qx * e1[0] + qy * e1[1] + qz * e1[2])
        b = np.abs(qx * e2[0] + qy * e2[1] + qz * e2[2])
        inside = ok & (a < hw) & (b < hh)
        frame = ok & ~inside & (a < hw + fw) & (b < hh + fw)
        code[frame], value[frame] = _FRAME, 0.06
        idx = np.flatnonzero(inside)
        code[idx] = _MIRROR_ROOM
        value[idx] = 0.9 * self._sample(self.mirror_room, px[idx])
        # the reflected ray from the mirror point onto the board plane (z_B = 0)
        R, tb = self.T[:3, :3], self.T[:3, 3]
        # component-wise: numpy's (N, 3) @ (3,) is slow
        xi, yi, ti = x[idx], y[idx], t[idx]
        k = 2.0 * (xi * nx + yi * ny + nz)
        dx, dy, dz = xi - k * nx, yi - k * ny, 1.0 - k * nz
        z = R[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            s = ((tb[0] - ti * xi) * z[0] + (tb[1] - ti * yi) * z[1] + (tb[2] - ti) * z[2]) \
                / (dx * z[0] + dy * z[1] + dz * z[2])
            on = s > 0
        ti, s = ti[on], s[on]
        hx, hy, hz = (ti * xi[on] + s * dx[on] - tb[0], ti * yi[on] + s * dy[on] - tb[1],
                      ti + s * dz[on] - tb[2])
        xy = np.column_stack([hx * R[0, 0] + hy * R[1, 0] + hz * R[2, 0],
                              hx * R[0, 1] + hy * R[1, 1] + hz * R[2, 1]])  # board frame
        bc, bv = self._board(xy[:, 0], xy[:, 1])
        sel = idx[on]
        keep = bc != _ROOM
        code[sel[keep]] = bc[keep]
        value[sel[keep]] = 0.9 * bv[keep]
        return code, value

    def _sample(self, img: FloatArray, px: FloatArray) -> FloatArray:
        c = np.clip(np.round(px[:, 0] + 0.5).astype(int), 0, img.shape[1] - 1)
        r = np.clip(np.round(px[:, 1] + 0.5).astype(int), 0, img.shape[0] - 1)
        return img[r, c]

    def _board(self, x: FloatArray, y: FloatArray) -> tuple[NDArray[np.int64], FloatArray]:
        """Codes (with the square's index) and linear values on the board plane."""
        b = self.board
        black, white, surround = b.levels
        x0, x1, y0, y1 = b.extent
        margin = (x >= x0) & (x < x1) & (y >= y0) & (y < y1)
        if isinstance(b, TexturedBoard):
            h, w = b.texture.shape
            j, i = np.floor(x / b.texel).astype(np.int64), np.floor(y / b.texel).astype(np.int64)
            squares = (i >= 0) & (i < h) & (j >= 0) & (j < w)
            light = b.texture[np.clip(i, 0, h - 1), np.clip(j, 0, w - 1)]
            # a region code per colour: the texture's features span pixels, so a pixel whose
            # corners see one colour is taken as uniform
            i, j = light.astype(np.int64), np.zeros_like(i)
            dark = ~light
        else:
            s = b.square
            i, j = np.floor(x / s).astype(np.int64) + 1, np.floor(y / s).astype(np.int64) + 1
            squares = (i >= 0) & (i <= b.cols) & (j >= 0) & (j <= b.rows)
            dark = ((i + j) % 2 == 0) == (b.first_square == "black")
        value = np.where(squares, np.where(dark, black, white), white)
        if b.kind == "printed":
            w = x1 - x0
            value = value * (1.0 + self.gradient[0] * (x - x0) / w
                             + self.gradient[1] * (y - y0) / w)
        rim = 0.25 * (x1 - x0)  # the backing / bezel around the board
        around = ~margin & (x >= x0 - rim) & (x < x1 + rim) & (y >= y0 - rim) & (y < y1 + rim)
        code = np.where(squares, _SQUARES + 8 * (i * 1024 + j), np.where(margin, _MARGIN,
                        np.where(around, _SURROUND, _ROOM)))
        value = np.where(margin, value, surround)
        return code, value

    # ------------------------------------------------------------------ images
    def render(self, normal: FloatArray, distance: float,
               mirror: tuple[FloatArray, FloatArray, FloatArray, float, float, float],
               defects: Defects) -> NDArray[np.uint8]:
        """One frame (H, W) uint8 for the mirror ``{x : normal . x = distance}``."""
        w, h = self.camera.width, self.camera.height
        code, value = self.trace(self.corner_rays, self.corner_px, normal, distance, mirror)
        code, value = code.reshape(h + 1, w + 1), value.reshape(h + 1, w + 1)
        quad = [(slice(0, h), slice(0, w)), (slice(0, h), slice(1, w + 1)),
                (slice(1, h + 1), slice(0, w)), (slice(1, h + 1), slice(1, w + 1))]
        img = sum(value[q] for q in quad) / 4.0
        mixed = np.zeros((h, w), bool)
        for q in quad[1:]:
            mixed |= code[q] != code[quad[0]]
        rows, cols = np.nonzero(mixed)
        n = self.supersample
        if rows.size:
            g = (np.arange(n) + 0.5) / n - 0.5
            gu, gv = np.meshgrid(g, g)
            offsets = np.column_stack([gu.ravel(), gv.ravel()])
            chunk = max(1, 2_000_000 // (n * n))
            for k in range(0, rows.size, chunk):
                rr, cc = rows[k:k + chunk], cols[k:k + chunk]
                jitter = self.rng.uniform(-0.5 / n, 0.5 / n, (rr.size, n * n, 2))
                px = (np.column_stack([cc, rr])[:, None, :] + offsets[None] + jitter
                      ).reshape(-1, 2)
                _, vals = self.trace(self.camera.normalized_from_pixels(px), px, normal,
                                     distance, mirror)
                img[rr, cc] = vals.reshape(rr.size, n * n).mean(axis=1)
        return self._photo(img, defects)

    def _photo(self, linear: FloatArray, defects: Defects) -> NDArray[np.uint8]:
        img = linear.astype(np.float32) * defects.exposure
        if defects.blur_px > 0:
            img = cv2.GaussianBlur(img, (0, 0), defects.blur_px)
        if defects.defocus_px > 0:
            img = cv2.filter2D(img, -1, disk_kernel(defects.defocus_px))
        if defects.motion_px > 0:
            img = cv2.filter2D(img, -1, line_kernel(defects.motion_px, defects.motion_deg))
        h, w = img.shape
        v, u = np.mgrid[0:h, 0:w]
        r2 = ((u - (w - 1) / 2) ** 2 + (v - (h - 1) / 2) ** 2) / ((w / 2) ** 2 + (h / 2) ** 2)
        img = img * (1.0 - defects.vignetting * r2).astype(np.float32)
        if defects.full_well > 0:
            e = self.rng.poisson(np.clip(img, 0, None) * defects.full_well).astype(np.float32)
            e += self.rng.normal(0.0, defects.read_noise, e.shape).astype(np.float32)
            img = e / defects.full_well
        out = np.round(255.0 * np.clip(img, 0, 1) ** (1.0 / defects.gamma)).astype(np.uint8)
        if defects.jpeg:
            ok, buf = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, int(defects.jpeg)])
            out = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)
        return out


def disk_kernel(radius: float) -> NDArray[np.float32]:
    """A defocus disk of ``radius`` px, area-weighted at its rim, centred, sum 1."""
    r = int(np.ceil(radius)) + 1
    n = 8
    g = (np.arange(-r * n, (r + 1) * n) + 0.5) / n - 0.5
    yy, xx = np.meshgrid(g, g, indexing="ij")
    fine = ((xx ** 2 + yy ** 2) <= radius ** 2).astype(np.float32)
    k = fine.reshape(2 * r + 1, n, 2 * r + 1, n).mean(axis=(1, 3))
    return k / k.sum()


def line_kernel(length: float, degrees: float) -> NDArray[np.float32]:
    """A straight motion streak of ``length`` px at ``degrees``, centred, sum 1."""
    r = int(np.ceil(length / 2)) + 1
    k = np.zeros((2 * r + 1, 2 * r + 1), np.float32)
    c, s = np.cos(np.radians(degrees)), np.sin(np.radians(degrees))
    for t in np.linspace(-length / 2, length / 2, max(2, int(8 * length))):
        x, y = r + t * c, r + t * s
        x0, y0 = int(np.floor(x)), int(np.floor(y))
        fx, fy = x - x0, y - y0
        k[y0, x0] += (1 - fx) * (1 - fy)
        k[y0, x0 + 1] += fx * (1 - fy)
        k[y0 + 1, x0] += (1 - fx) * fy
        k[y0 + 1, x0 + 1] += fx * fy
    return k / k.sum()


# ---------------------------------------------------------------------- scenes
def _rot(axis: FloatArray) -> FloatArray:
    """Rotation matrix of the rotation vector ``axis`` (Rodrigues)."""
    R, _ = cv2.Rodrigues(np.asarray(axis, dtype=float).reshape(3, 1))
    return R


def facing_board_pose(rng: np.random.Generator, board: AnyBoard) -> FloatArray:
    """``cam_from_base`` (4, 4) of a board beside and just behind the camera, its front (the
    -z side) towards the mirror, turned up to 10 deg from facing the camera's axis."""
    R = _rot(np.radians(10.0) * rng.uniform(-1, 1, 3)) @ _rot([np.pi, 0.0, 0.0])
    x0, x1, y0, y1 = board.extent
    centre = np.array([(x0 + x1) / 2, (y0 + y1) / 2, 0.0])
    side = 0.5 * (x1 - x0)
    t = np.array([rng.uniform(-side, side), rng.uniform(-side, side), rng.uniform(-0.1, 0.0)])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t - R @ centre
    return T


def true_corners(camera: Camera, points_in_cam: FloatArray, normal: FloatArray,
                 distance: float) -> FloatArray:
    """Pixels (N, 2) of camera-frame points (N, 3) reflected in ``{x : n . x = d}``."""
    return camera.pixels_from_points(reflect_points(points_in_cam, normal, distance))


@dataclass(frozen=True)
class Scene:
    """How a capture set is staged. ``board_fraction``: the board's width as a fraction of
    the image's (sets the mirror distance); ``tilt_deg``: the largest mirror tilt about x and
    y; ``placement``: ``"anywhere"``, or ``"edge"`` (the board's outer corners within 1.5
    squares of an image border in every view); ``cut``: fraction of the views whose mirror
    edge crosses the board (partial views; the others see it whole); ``video``: consecutive
    frames of a mirror moving smoothly (motion blur from its motion)."""

    board_fraction: float = 0.4
    tilt_deg: float = 20.0
    placement: str = "anywhere"
    cut: float = 0.0
    video: bool = False
    mirror_size: tuple[float, float] = (0.6, 0.45)  # m, a hand-held mirror's glass
    frame_width: float = 0.02  # m


def _mirror_frame(points_in_cam: FloatArray, normal: FloatArray, distance: float,
                  size: tuple[float, float], frame: float, shift: FloatArray
                  ) -> tuple[FloatArray, FloatArray, FloatArray, float, float, float]:
    """The mirror's rectangle: centred where the ray to the board's virtual centre crosses
    the mirror, moved by ``shift`` (2,) in its plane (m)."""
    virtual = reflect_points(points_in_cam.mean(axis=0), normal, distance)[0]
    centre = virtual * distance / (virtual @ normal)
    e1 = np.array([1.0, 0, 0]) - normal[0] * normal
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(normal, e1)
    centre = centre + shift[0] * e1 + shift[1] * e2
    return centre, e1, e2, size[0] / 2, size[1] / 2, frame


def _in_mirror(points_in_cam: FloatArray, normal: FloatArray, distance: float,
               mirror: tuple[FloatArray, FloatArray, FloatArray, float, float, float]
               ) -> NDArray[np.bool_]:
    """Which points' reflections reach the camera through the mirror's glass."""
    virtual = reflect_points(points_in_cam, normal, distance)
    q = virtual * (distance / (virtual @ normal))[:, None] - mirror[0]
    return (np.abs(q @ mirror[1]) < mirror[3]) & (np.abs(q @ mirror[2]) < mirror[4])


def _video_views(camera: Camera, p_cam: FloatArray, renderer: Renderer, defects: Defects,
                 frame_width: float, theta: float, d0: float, n_views: int, max_tries: int,
                 rng: np.random.Generator, accept: Callable[..., bool], notes: list[str]
                 ) -> list[RenderedView]:
    """Consecutive frames of a mirror moved along a smooth path (motion blur from the
    corners' motion between frames)."""
    views: list[RenderedView] = []
    phase = rng.uniform(0, 2 * np.pi, 4)
    period = max(n_views, 10)
    k = 0
    prev = None
    while len(views) < n_views and k < max_tries:
        tt = 2 * np.pi * k / period
        a = theta * 0.8 * np.sin(tt + phase[0])
        b = theta * 0.8 * np.sin(0.7 * tt + phase[1])
        d = d0 * (1 + 0.1 * np.sin(0.5 * tt + phase[2]))
        n = mirror_normal(a, b)
        k += 1
        uv = true_corners(camera, p_cam, n, d)
        if not accept(uv, np.ones(len(uv), bool), False):
            prev = None
            continue
        mirror = _mirror_frame(p_cam, n, d, (4.0, 4.0), frame_width, np.zeros(2))
        if prev is not None:
            step = np.nanmean(uv - prev, axis=0)  # px per frame: the exposure is half
            shown = replace(defects, motion_px=0.5 * float(np.hypot(*step)),
                            motion_deg=float(np.degrees(np.arctan2(step[1], step[0]))))
        else:
            shown = defects
        prev = uv
        views.append(RenderedView(renderer.render(n, d, mirror, shown), uv,
                                  np.ones(len(uv), bool), n, float(d)))
    if len(views) < n_views:
        notes.append(f"only {len(views)} of {n_views} video frames show the board")
    return views


def _still_views(camera: Camera, p_cam: FloatArray, renderer: Renderer, defects: Defects,
                 scene: Scene, theta: float, d0: float, board_width: float, n_views: int,
                 max_tries: int, rng: np.random.Generator, accept: Callable[..., bool],
                 notes: list[str]) -> list[RenderedView]:
    """Independent mirror poses; the last ``scene.cut`` of them with the glass moved until
    its edge crosses the board."""
    views: list[RenderedView] = []
    n_cut = int(round(scene.cut * n_views))
    for v in range(n_views):
        cut = v >= n_views - n_cut
        for _ in range(max_tries):
            a, b = rng.uniform(-theta, theta, 2)
            d = d0 * rng.uniform(0.85, 1.15)
            n = mirror_normal(a, b)
            uv = true_corners(camera, p_cam, n, d)
            shift = np.zeros(2)
            size = scene.mirror_size if cut else (4.0, 4.0)
            if cut:  # the glass moved along one of its axes until its edge crosses the board
                axis = int(rng.integers(2))
                footprint = 0.25 * board_width  # the board's half-width on the glass, about
                shift[axis] = rng.choice([-1.0, 1.0]) * (
                    size[axis] / 2 + footprint * rng.uniform(-0.6, 0.6))
            mirror = _mirror_frame(p_cam, n, d, size, scene.frame_width, shift)
            seen = _in_mirror(p_cam, n, d, mirror)
            if accept(uv, seen, cut):
                break
        else:
            notes.append(f"view {v}: no mirror pose met the staging after {max_tries} tries")
            continue
        uv_seen = np.where(seen[:, None], uv, np.nan)
        views.append(RenderedView(renderer.render(n, d, mirror, defects), uv_seen, seen, n,
                                  float(d)))
    return views


def render_capture(camera: Camera, board: AnyBoard, n_views: int, seed: int,
                   defects: Defects = Defects(), scene: Scene = Scene(),
                   supersample: int = 8, max_tries: int = 4000) -> RenderedCapture:
    """A capture set of ``n_views`` frames (a video: consecutive frames), seeded.

    Views are drawn (mirror tilts uniform in +-``tilt_deg`` about x and y, distance +-15 %)
    until the board's corners are all in the image with a square's margin (``"edge"``: and
    within 1.5 squares of a border), and, for a cut view, the mirror's edge crosses the board
    so that 20-80 % of its corners are seen. A video moves the mirror along a smooth path
    through such poses; a frame of it may show the board only in part.
    """
    rng = np.random.default_rng(seed)
    T = facing_board_pose(rng, board)
    pts = board.points()
    p_cam = pts @ T[:3, :3].T + T[:3, 3]
    x0, x1, _, _ = board.extent
    f = camera.focal_lengths[0]
    # the virtual board is ~2 d away: its width in px is f * width / (2 d)
    d0 = f * (x1 - x0) / (2.0 * scene.board_fraction * camera.width)
    renderer = Renderer(camera, board, T, supersample, seed=seed + 1)
    sq_px = f * board.square / (2 * d0)
    notes: list[str] = []

    def accept(uv: FloatArray, seen: NDArray[np.bool_], cut: bool) -> bool:
        if not np.isfinite(uv).all():
            return False
        border = np.minimum(np.minimum(uv[:, 0], camera.width - 1 - uv[:, 0]),
                            np.minimum(uv[:, 1], camera.height - 1 - uv[:, 1]))
        if border.min() < 0.8 * sq_px + 2:
            return False
        if scene.placement == "edge" and border.min() > 1.5 * sq_px + 2:
            return False
        frac = seen.mean()
        return 0.2 <= frac <= 0.8 if cut else bool(seen.all())

    theta = np.radians(scene.tilt_deg)
    if scene.video:
        views = _video_views(camera, p_cam, renderer, defects, scene.frame_width, theta, d0,
                             n_views, max_tries, rng, accept, notes)
    else:
        views = _still_views(camera, p_cam, renderer, defects, scene, theta, d0, x1 - x0,
                             n_views, max_tries, rng, accept, notes)
    return RenderedCapture(camera, board, T, views, defects, notes)
