"""A verdict on every calibration, and which mirror motion would constrain a weak direction.

``good`` or ``suspect``, with reasons. Suspect when (thresholds measured in the notes of
issue 10 and stated in the README):

* the fit is worse than the noise allows: the chi-square of the residuals at the pixel sigma
  in use fails its upper 1e-4 quantile over the residual degrees of freedom (a stated sigma
  too small, wrong intrinsics, mislabelled points);
* the stated pixel sigma was well below what the residuals show and had to be replaced;
* an estimated ("auto") sigma above 2 px: no point detector is that poor, so the model does
  not fit (labels, intrinsics, a moving base);
* more than 10 % of the observations are outliers, or more than 20 % of the images were
  left out;
* fewer than 4 usable images (the problem is too nonlinear for the covariance to hold);
* more than 1 % (and at least 3) of the inlier observations lie outside the camera's image
  by more than 3 sigma + 1 px: the camera file is for another resolution (checked in the
  pipeline's assessment, with the focal-length Wald test).

Weak directions come from the reported covariance (not from noisy per-image normals): when
the largest 1-sigma of the attitude (or position) is more than 3x the smallest and above
0.1 deg (or 1 % of the camera-to-base distance), the axis is named in the camera frame, and
the mirror normal that would add the most Fisher information along it, among normals
within 45 deg of the mean one, is given as advice.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import gtsam
import numpy as np
from numpy.typing import NDArray

from initializers.triplets import triplet_jacobians

FloatArray = NDArray[np.float64]
CHI2_TAIL_Z = 3.719  # standard normal quantile of 1 - 1e-4
MAX_AUTO_SIGMA_PX = 2.0
MAX_OUTLIER_FRACTION = 0.10
MAX_DROPPED_FRACTION = 0.20
MIN_IMAGES = 4  # measured NEES: 8.4 at 3 images (6 % beyond 99.9 %), 6.7 at 4, 6.3 at 5
WEAK_RATIO = 3.0


@dataclass
class Quality:
    """``verdict`` (``good`` / ``suspect``), its ``reasons``, and ``weak`` direction lines."""

    verdict: str = "good"
    reasons: list[str] = field(default_factory=list)
    weak: list[str] = field(default_factory=list)

    def suspect(self, reason: str) -> None:
        self.verdict = "suspect"
        self.reasons.append(reason)


def chi2_survival(x: float, dof: int) -> float:
    """P(chi-square(dof) > x), in closed form (Poisson sums; erfc for odd dof)."""
    h = 0.5 * x
    if dof % 2 == 0:
        term, total = 1.0, 1.0
        for i in range(1, dof // 2):
            term *= h / i
            total += term
        return math.exp(-h) * total
    total = math.erfc(math.sqrt(h))
    term = math.sqrt(h) / math.gamma(1.5)
    for i in range(1, (dof - 1) // 2 + 1):
        if i > 1:
            term *= h / (i - 0.5)
        total += math.exp(-h) * term
    return total


def median(x: FloatArray) -> float:
    """The median of the finite values ``x`` (any shape); NaN if there are none.

    ``np.median`` would load ``numpy.ma`` for its NaN check: 8 ms of every calibration's
    start-up, for one statistic."""
    x = np.asarray(x, dtype=float).ravel()
    x = x[np.isfinite(x)]
    if not len(x):
        return float("nan")
    k = len(x) // 2
    if len(x) % 2:
        return float(np.partition(x, k)[k])
    part = np.partition(x, (k - 1, k))
    return float(0.5 * (part[k - 1] + part[k]))


def chi2_upper(dof: int, tail: float = 1e-4) -> float:
    """The ``1 - tail`` quantile of chi-square(dof): exact (bisection) up to 200 dof, the
    Wilson-Hilferty approximation beyond (within 0.1 % there)."""
    if dof > 200:
        k = 2.0 / (9.0 * dof)
        return dof * (1.0 - k + CHI2_TAIL_Z * math.sqrt(k)) ** 3
    lo, hi = 0.0, 10.0 * dof + 100.0
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if chi2_survival(mid, dof) > tail else (lo, mid)
    return 0.5 * (lo + hi)


_AXES = {"x (right)": 0, "y (down)": 1, "z (forward)": 2}


def axis_name(v: FloatArray) -> str:
    """A camera-frame direction: its nearest axis when within 25 deg, else its components."""
    v = v / np.linalg.norm(v)
    i = int(np.argmax(np.abs(v)))
    if abs(v[i]) > math.cos(math.radians(25.0)):
        return f"the camera {list(_AXES)[i]} axis"
    return "[" + ", ".join(f"{c:+.2f}" for c in v) + "] (camera frame)"


def _best_normal(direction: FloatArray, rotation: bool, cam_from_base: gtsam.Pose3,
                 normals: FloatArray, distances: FloatArray, points: FloatArray
                 ) -> FloatArray | None:
    """Among normals within 45 deg of the mean mirror normal, the one whose image (at the
    mean distance) adds the most information along ``direction`` (camera frame, [d_theta;
    d_t]), its own mirror marginalised; None when no candidate gives a valid view."""
    mean = normals.mean(axis=0)
    mean /= np.linalg.norm(mean)
    helper = np.array([1.0, 0, 0]) if abs(mean[0]) < 0.9 else np.array([0, 1.0, 0])
    u = np.cross(mean, helper)
    u /= np.linalg.norm(u)
    w = np.cross(mean, u)
    cands = [mean]
    for tilt in (15.0, 30.0, 45.0):
        for phi in np.linspace(0, 2 * math.pi, 12, endpoint=False):
            t = math.radians(tilt)
            cands.append(math.cos(t) * mean + math.sin(t) * (math.cos(phi) * u
                                                              + math.sin(phi) * w))
    n = np.array(cands)
    C = len(n)
    R = np.repeat(cam_from_base.rotation().matrix()[None], C, axis=0)
    t = np.repeat(cam_from_base.translation()[None], C, axis=0)
    d = np.full((C, 1), median(distances))
    r, Hp, Hm, _ = triplet_jacobians(R, t, n[:, None, :], d, np.broadcast_to(
        points, (C, 1) + points.shape).copy())
    ok = np.isfinite(r).all(axis=(1, 2))
    if not ok.any():
        return None
    Hp, Hm = Hp[:, 0], Hm[:, 0]
    I_pp = np.einsum("cri,crk->cik", Hp, Hp)
    I_pm = np.einsum("cri,crk->cik", Hp, Hm)
    I_mm = np.einsum("cri,crk->cik", Hm, Hm)
    info = I_pp - I_pm @ np.linalg.pinv(I_mm, hermitian=True) @ np.swapaxes(I_pm, -1, -2)
    v = np.zeros(6)
    if rotation:
        v[:3] = direction
    else:
        v[3:] = direction
    gain = np.where(ok, np.einsum("i,cij,j->c", v, info, v), -np.inf)
    return n[int(np.argmax(gain))]


def weak_directions(covariance: FloatArray, cam_from_base: gtsam.Pose3, normals: FloatArray,
                    distances: FloatArray, points: FloatArray) -> list[str]:
    """Lines naming the poorly constrained attitude axis / position direction, with advice."""
    lines = []
    scale = max(float(np.linalg.norm(cam_from_base.inverse().translation())), 1e-12)
    for rotation, block, floor in ((True, covariance[:3, :3], math.radians(0.1)),
                                   (False, covariance[3:, 3:], 0.01 * scale)):
        vals, vecs = np.linalg.eigh(0.5 * (block + block.T))
        sd = np.sqrt(np.maximum(vals, 0.0))
        if sd[-1] <= floor or sd[-1] < WEAK_RATIO * max(sd[0], 1e-300):
            continue
        v = vecs[:, -1]
        size = f"{math.degrees(sd[-1]):.2g} deg" if rotation else f"{sd[-1]:.3g}"
        what = "attitude about" if rotation else "position along"
        line = (f"weak direction: the {what} {axis_name(v)} is known to {size} (1 sigma), "
                f"{sd[-1] / max(sd[0], 1e-300):.0f}x worse than the best-known one")
        best = _best_normal(v, rotation, cam_from_base, normals, distances, points)
        if best is not None:
            mean = normals.mean(axis=0)
            mean /= np.linalg.norm(mean)
            tilt = math.degrees(math.acos(np.clip(best @ mean, -1.0, 1.0)))
            if tilt > 1.0:
                about = np.cross(mean, best)
                normal = ", ".join(f"{c:+.2f}" for c in best)
                line += (f"; to constrain it, add mirror poses tilted by about {tilt:.0f} deg "
                         f"about {axis_name(about)} (normal [{normal}])")
            else:
                line += "; more mirror poses facing the camera would constrain it most"
        lines.append(line)
    return lines
