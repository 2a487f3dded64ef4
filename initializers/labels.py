"""Symmetric targets: each image's labelling as a discrete ambiguity, like P3P's solutions.

A target that looks the same after a rigid motion ``S`` of its points (a chessboard whose
colours do not break its 180 deg turn) cannot tell, in one image, which of its labellings is
meant: every one fits the image equally well. The observation file lists those relabellings
(``ObservationSet.symmetries``, id -> id); here each becomes a rigid motion
``q = R_S p + t_S`` of the base-frame points, under which an image's candidate ``{A, b}``
(``p' = A p + b``, the labels as given) is the candidate ``{A R_S^T, b - A R_S^T t_S}`` of
the relabelled points. The initializer carries them all and the geometry of several images
chooses (:mod:`initializers.analytic`); :func:`relabelled` writes the choice back.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from mirror_factors.core.observations import ImageObservations, ObservationSet
from mirror_factors.errors import InputError

FloatArray = NDArray[np.float64]
RIGID_TOLERANCE = 1e-3  # RMS misfit of a symmetry, relative to the points' RMS radius


@dataclass(frozen=True)
class Motions:
    """The identity and each symmetry as ``q = R p + t``: ``R`` (G, 3, 3), ``t`` (G, 3)."""

    R: FloatArray
    t: FloatArray

    def __len__(self) -> int:
        return len(self.R)


def rigid_fit(P: FloatArray, Q: FloatArray) -> tuple[FloatArray, FloatArray, float]:
    """The proper rigid motion ``Q ~ P R^T + t`` of least squares (Kabsch) for points (n, 3),
    and its RMS misfit."""
    cp, cq = P.mean(axis=0), Q.mean(axis=0)
    U, _, Vt = np.linalg.svd((Q - cq).T @ (P - cp))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt)) or 1.0])
    R = U @ D @ Vt
    t = cq - R @ cp
    return R, t, float(np.sqrt(np.mean(np.sum((P @ R.T + t - Q) ** 2, axis=1))))


def symmetry_motions(obs: ObservationSet) -> Motions:
    """The identity and every symmetry of ``obs`` as rigid motions of its known points, in
    the frame of ``obs.points_in_base``; :class:`InputError` where one is not rigid."""
    known = [k for k, v in obs.points_in_base.items() if v is not None]
    P = np.array([obs.points_in_base[k] for k in known]).reshape(-1, 3)
    scale = float(np.sqrt(np.mean(np.sum((P - P.mean(axis=0)) ** 2, axis=1)))) or 1.0
    Rs, ts = [np.eye(3)], [np.zeros(3)]
    for k, sym in enumerate(obs.symmetries):
        Q = np.array([obs.points_in_base[sym.get(pid, pid)] for pid in known])
        R, t, misfit = rigid_fit(P, Q)
        if misfit > RIGID_TOLERANCE * scale:
            raise InputError(f"symmetries[{k}]: not a rigid turn of the points (the nearest "
                             f"misses them by {misfit / scale:.2g} of their radius, RMS): the "
                             "target does not look the same after this relabelling")
        Rs.append(R)
        ts.append(t)
    return Motions(np.array(Rs), np.array(ts))


def relabelled(obs: ObservationSet, labels: dict[str, int]) -> ObservationSet:
    """``obs`` with each named image's point ids mapped by ``obs.symmetries[k - 1]`` (``k`` =
    ``labels[name]``; 0 or absent: as given)."""
    if not any(labels.values()):
        return obs
    images = []
    for img in obs.images:
        k = labels.get(img.name, 0)
        if k:
            sym = obs.symmetries[k - 1]
            img = ImageObservations(img.name, [sym.get(p, p) for p in img.point_ids],
                                    img.pixels, img.path)
        images.append(img)
    return replace(obs, images=images)
