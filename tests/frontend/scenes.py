"""Rendered scenes shared by the frontend tests: a planar texture seen through a mirror
(a homography), a chessboard texture, a board facing the mirror."""

import cv2
import numpy as np

from mirror_factors.core.cameras import Camera
from mirror_factors.core.geometry import reflect_points
from mirror_factors.core.simulation import simulate
from mirror_factors.frontend.targets import (
    ChessboardTarget,
)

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


def facing_scene(pts, n_images, seed, rotation_deg=20.0, camera=CAM):
    """A board just behind the camera, its front facing the mirror (a display on a robot),
    every point seen through each mirror by ``camera``.

    The front is the board's -z side (P1 -> P2 right, P1 -> P(cols+1) down, seen from the
    front), so the camera-from-board rotation takes z_B to about -z_C.
    """
    import gtsam

    rng = np.random.default_rng(seed)
    R = gtsam.Rot3.Expmap(np.radians(10.0) * rng.uniform(-1, 1, 3)) * gtsam.Rot3.Rx(np.pi)
    centre = pts.mean(axis=0)
    t = np.array([rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), -0.05])
    cam_from_base = gtsam.Pose3(R, t - R.matrix() @ centre)
    return simulate(rng, n_images=n_images, pixel_sigma=0.0, camera=camera, points_in_base=pts,
                    rotation_deg=rotation_deg, mirror_distance=0.6, cam_from_base=cam_from_base)


def board_scene(cols, rows, square, n_images, seed):
    target = ChessboardTarget(cols, rows, square)
    return target, facing_scene(target.points(), n_images, seed)
