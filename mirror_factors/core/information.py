"""Fisher information of one mirror view on cam_from_base, its mirror marginalised.

The design question behind a weak direction (which mirror pose to add) is answered by the
information a view would add: the Jacobians of :func:`~mirror_factors.core.projection.
reflected_projection` in normalised image coordinates at unit noise, the mirror's three
parameters eliminated (Schur complement, so the mirror's parametrisation does not matter);
the candidate normals such advice chooses among (:func:`normals_around` the mean normal).
"""

from __future__ import annotations

import math

import gtsam
import numpy as np
from numpy.typing import NDArray

from mirror_factors.core.projection import (
    BatchProjector,
    normalized_projector,
    reflected_projection,
)

FloatArray = NDArray[np.float64]
_NORMALIZED = normalized_projector()


def view_information(cam_from_base: gtsam.Pose3, normals: FloatArray,
                     distance: float | FloatArray, points_in_base: FloatArray,
                     focal: tuple[float, float] | None = None
                     ) -> tuple[FloatArray, NDArray[np.bool_]]:
    """The information (C, 6, 6) on cam_from_base, error ``[d_theta; d_t]`` on the left (the
    camera frame: ``R <- Exp(d_theta) R``, ``t <- t + d_t``), of the view of
    ``points_in_base`` (P, 3) through each mirror ``{x : n . x = distance}`` with the unit
    normals (C, 3) (camera to mirror) and one distance or one per mirror (C,), in normalised
    coordinates at unit noise (``focal``: ``(fx, fy) / sigma``, in pixels at ``sigma`` px
    instead); and whether every point is seen (C,) (the information is zero-filled where
    not)."""
    n = np.asarray(normals, dtype=float)
    C = len(n)
    T = np.repeat(cam_from_base.matrix()[None, None], C, axis=0)  # (C, 1, 4, 4)
    d = np.broadcast_to(np.asarray(distance, dtype=float).reshape(-1, 1), (C, 1))
    planes = np.concatenate([-n, d], axis=1)[:, None]
    # a tangent basis of each plane normal -n: any orthonormal one (eliminated below)
    other = np.eye(3)[np.argmin(np.abs(n), axis=1)]
    b1 = np.cross(n, other)
    b1 /= np.linalg.norm(b1, axis=1, keepdims=True)
    basis = -np.stack([b1, np.cross(n, b1)], axis=-1)[:, None]  # (C, 1, 3, 2)
    pts = np.broadcast_to(points_in_base, (C, 1) + np.shape(points_in_base))
    project = _NORMALIZED if focal is None else BatchProjector(
        gtsam.Cal3_S2(float(focal[0]), float(focal[1]), 0.0, 0.0, 0.0))
    _, valid, H = reflected_projection(T, planes, pts, project, basis=basis)
    ok = valid.all(axis=(1, 2))
    Rt = cam_from_base.rotation().matrix().T
    Hp = np.concatenate([H["pose"][..., :3] @ Rt, H["pose"][..., 3:] @ Rt], axis=-1)
    Hp = Hp.reshape(C, -1, 6)  # right [w; v] carried to the camera frame: d_theta = R w
    Hm = H["plane"].reshape(C, -1, 3)
    I_pp = np.einsum("cri,crk->cik", Hp, Hp)
    I_pm = np.einsum("cri,crk->cik", Hp, Hm)
    I_mm = np.einsum("cri,crk->cik", Hm, Hm)
    info = I_pp - I_pm @ np.linalg.pinv(I_mm, hermitian=True) @ np.swapaxes(I_pm, -1, -2)
    return np.where(ok[:, None, None], info, 0.0), ok


def mean_normal(normals: FloatArray) -> FloatArray:
    """The unit mean (3,) of unit normals (C, 3)."""
    mean = np.asarray(normals, dtype=float).mean(axis=0)
    mean /= np.linalg.norm(mean)
    return mean


def tangent_basis(normal: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Unit vectors ``u``, ``w`` (3,) that complete the unit ``normal`` (3,) to an orthonormal
    frame (or (m, 3) each for normals (m, 3)): ``u = normal x e_x`` normalised (``e_y``
    where the normal is within 26 deg of ``e_x``), ``w = normal x u``; azimuths about the
    normal are measured from ``u`` towards ``w``."""
    n = np.asarray(normal, dtype=float)
    helper = np.where(np.abs(n[..., :1]) < 0.9, [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    u = np.cross(n, helper)
    u /= np.linalg.norm(u) if u.ndim == 1 else np.linalg.norm(u, axis=-1, keepdims=True)
    return u, np.cross(n, u)


def normals_around(center: FloatArray, tilts_deg: tuple[float, ...] = (15.0, 30.0, 45.0),
                   directions: int = 12) -> FloatArray:
    """Candidate mirror normals about a unit ``center`` (3,): the center itself, then for each
    tilt of ``tilts_deg`` the normals tilted from it by that angle at ``directions`` equally
    spaced azimuths (:func:`tangent_basis`, from ``u``); (1 + len(tilts_deg) * directions, 3),
    unit."""
    u, w = tangent_basis(center)
    out = [center]
    for tilt in tilts_deg:
        for phi in np.linspace(0, 2 * math.pi, directions, endpoint=False):
            t = math.radians(tilt)
            out.append(math.cos(t) * center + math.sin(t) * (math.cos(phi) * u
                                                               + math.sin(phi) * w))
    return np.array(out)
