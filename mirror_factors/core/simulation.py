"""Synthetic mirror calibrations: the paper's standard case (Section 4) and its variations.

Standard case: 3 points on the corners of a 20 x 20 x 20*sqrt(2) cm right triangle, 200
images, mirror about 0.5 m from the camera rotated up to +-30 deg about two axes, 1 px noise.
Units are metres. Each trial draws a new cam_from_base (any rotation; the points within a
few tens of centimetres of the camera, behind its image plane or beside it, where a robot's
body is) and new mirror poses; images whose reflections fall outside the image are redrawn.
In the core layer (it needs nothing else), so that the tests of every layer can use it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import gtsam
import numpy as np
from gtsam.symbol_shorthand import L, M, X
from numpy.typing import NDArray

from mirror_factors.core.cameras import Camera
from mirror_factors.core.geometry import (
    normal_distance_from_plane,
    plane_from_normal_distance,
    reflect_points,
    transform_points,
)
from mirror_factors.core.observations import ObservationSet

TRIANGLE = np.array([[0.0, 0.0, 0.0], [0.2, 0.0, 0.0], [0.0, 0.2, 0.0]])
DEFAULT_CAMERA = Camera("PINHOLE", 1024, 768, (600.0, 600.0, 512.0, 384.0))
STRONG_DISTORTION_CAMERA = Camera(
    "OPENCV", 1024, 768, (600.0, 600.0, 512.0, 384.0, -0.28, 0.07, 0.0008, -0.0006))

# One camera of every supported COLMAP model, with typical parameters (tests, benchmarks).
_EXAMPLES = [
    Camera("SIMPLE_PINHOLE", 1024, 768, (600.0, 512.0, 384.0)),
    Camera("PINHOLE", 1024, 768, (610.0, 590.0, 500.0, 390.0)),
    Camera("SIMPLE_RADIAL", 1024, 768, (600.0, 512.0, 384.0, -0.1)),
    Camera("RADIAL", 1024, 768, (600.0, 512.0, 384.0, -0.2, 0.05)),
    Camera("OPENCV", 1024, 768, (600.0, 590.0, 512.0, 384.0, -0.28, 0.07, 0.0008, -0.0006)),
    Camera("OPENCV_FISHEYE", 1024, 768, (400.0, 410.0, 512.0, 384.0, 0.05, -0.01, 0.002, 0.0)),
    Camera("SIMPLE_RADIAL_FISHEYE", 1024, 768, (400.0, 512.0, 384.0, 0.04)),
    Camera("RADIAL_FISHEYE", 1024, 768, (400.0, 512.0, 384.0, 0.04, -0.01)),
    # models GTSAM has no calibration for: projected by pycolmap
    Camera("FULL_OPENCV", 1024, 768, (600.0, 590.0, 512.0, 384.0, -0.3, 0.1, 0.0008, -0.0006,
                                      0.77, 0.05, 0.01, 0.6)),
    Camera("FOV", 1024, 768, (600.0, 590.0, 512.0, 384.0, 0.9)),
    Camera("SIMPLE_DIVISION", 1024, 768, (600.0, 512.0, 384.0, -0.1)),
    Camera("DIVISION", 1024, 768, (600.0, 590.0, 512.0, 384.0, -0.15)),
    Camera("SIMPLE_FISHEYE", 1024, 768, (400.0, 512.0, 384.0)),
    Camera("FISHEYE", 1024, 768, (400.0, 410.0, 512.0, 384.0)),
    Camera("EUCM", 1024, 768, (400.0, 410.0, 512.0, 384.0, 0.6, 1.1)),
    Camera("THIN_PRISM_FISHEYE", 1024, 768, (400.0, 410.0, 512.0, 384.0, 0.05, -0.01, 0.001,
                                             0.0005, 0.002, 0.0, 0.0005, -0.0003)),
    Camera("RAD_TAN_THIN_PRISM_FISHEYE", 1024, 768, (400.0, 410.0, 512.0, 384.0, 0.05, -0.01,
                                                     0.002, 0.0, 0.0, 0.0, 0.0005, -0.0003,
                                                     0.0002, 0.0001, -0.0001, 0.0002)),
]
MODEL_EXAMPLES: dict[str, Camera] = {c.model: c for c in _EXAMPLES}


@dataclass
class Scenario:
    """A simulated data set with its ground truth."""

    camera: Camera
    points_in_base: dict[str, NDArray[np.float64]]
    cam_from_base: gtsam.Pose3
    mirrors: list[gtsam.OrientedPlane3]
    observations: list[dict[str, NDArray[np.float64]]]
    pixel_sigma: float
    outliers: list[tuple[int, str]] = field(default_factory=list)
    unknown: tuple[str, ...] = ()

    def observation_set(self) -> ObservationSet:
        """The observations (units m); ``unknown`` points have no base-frame position.
        Noiseless data still needs a weight: the pixel sigma is 1 px then."""
        return ObservationSet.from_arrays(
            self.camera,
            {k: (None if k in self.unknown else v) for k, v in self.points_in_base.items()},
            [(f"sim_{j:04d}", list(obs), np.array(list(obs.values())).reshape(-1, 2))
             for j, obs in enumerate(self.observations)],
            pixel_sigma=self.pixel_sigma if self.pixel_sigma > 0 else 1.0, units="m")

    def values(self) -> gtsam.Values:
        """The true values under the pipeline's keys: ``X(0)``, ``M(j)``, and ``L(i)`` for
        the i-th unknown point."""
        values = gtsam.Values()
        values.insert(X(0), self.cam_from_base)
        for j, plane in enumerate(self.mirrors):
            values.insert(M(j), plane)
        unknown = [k for k in self.points_in_base if k in self.unknown]
        for i, k in enumerate(unknown):
            values.insert(L(i), self.points_in_base[k])
        return values

    def truth_dict(self) -> dict[str, Any]:
        R = self.cam_from_base.rotation().matrix()
        mirrors = []
        for plane in self.mirrors:
            n, d = normal_distance_from_plane(plane)
            mirrors.append({"normal": n.tolist(), "distance": d})
        return {
            "cam_from_base": {"rotation": R.tolist(),
                              "translation": self.cam_from_base.translation().tolist()},
            "mirrors": mirrors,
            "points": {k: v.tolist() for k, v in self.points_in_base.items()},
            "outliers": [[f"sim_{j:04d}", k] for j, k in self.outliers],
        }


def triangle_and_ball(extra: int, rng: np.random.Generator) -> NDArray[np.float64]:
    """The paper's triangle and ``extra`` (>= 0) more known body points drawn uniformly in a
    ball of 0.2 m radius about its centroid: (3 + extra, 3), metres."""
    if extra == 0:
        return TRIANGLE.copy()
    ball = rng.normal(size=(extra, 3))
    ball *= 0.2 * rng.uniform(0, 1, (extra, 1)) ** (1 / 3) / np.linalg.norm(
        ball, axis=1, keepdims=True)
    return np.vstack([TRIANGLE, TRIANGLE.mean(axis=0) + ball])


def perturbed(pose: gtsam.Pose3, rng: np.random.Generator, degrees: float,
              distance: float) -> gtsam.Pose3:
    """``pose`` turned by ``degrees`` about a random axis (on the left, camera frame) and
    moved by ``distance`` in a random direction: a rough guess of known error."""
    axis = rng.normal(size=3)
    axis *= np.radians(degrees) / np.linalg.norm(axis)
    shift = rng.normal(size=3)
    shift *= distance / np.linalg.norm(shift)
    return gtsam.Pose3(gtsam.Rot3.Expmap(axis) * pose.rotation(), pose.translation() + shift)


def random_rotation(rng: np.random.Generator) -> gtsam.Rot3:
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    return gtsam.Rot3.Quaternion(*q)  # w, x, y, z


def mirror_normal(alpha: float, beta: float) -> NDArray[np.float64]:
    """Unit normal (camera to mirror) of a mirror rotated by alpha about x, beta about y."""
    ca, sa, cb, sb = np.cos(alpha), np.sin(alpha), np.cos(beta), np.sin(beta)
    return np.array([sb, -sa * cb, ca * cb])


def simulate(
    rng: np.random.Generator,
    n_images: int = 200,
    pixel_sigma: float = 1.0,
    mirror_distance: float = 0.5,
    rotation_deg: float = 30.0,
    points_in_base: NDArray[np.float64] | None = None,
    camera: Camera = DEFAULT_CAMERA,
    outlier_fraction: float = 0.0,
    cam_from_base: gtsam.Pose3 | None = None,
    n_unknown: int = 0,
    max_tries: int = 200,
    tilt_axes: str = "xy",
) -> Scenario:
    """Draw one data set. ``points_in_base`` (P, 3) defaults to the paper's triangle.

    ``tilt_axes``: the camera axes the mirror is rotated about, ``"xy"`` (the paper's), or
    ``"x"`` / ``"y"`` alone (normals in one plane: a weak attitude about that axis).

    ``n_unknown`` more body points ``U1..`` are drawn within 20 cm of the known points'
    centroid (uniform in a ball of 0.2 m radius) and written as null.
    """
    pts = TRIANGLE if points_in_base is None else np.asarray(points_in_base, dtype=float)
    ids = [f"P{i + 1}" for i in range(len(pts))]
    if n_unknown:
        centre = pts.mean(axis=0)
        extra = []
        while len(extra) < n_unknown:
            q = rng.uniform(-0.2, 0.2, 3)
            if np.linalg.norm(q) <= 0.2:
                extra.append(centre + q)
        pts = np.vstack([pts, extra])
        ids += [f"U{i + 1}" for i in range(n_unknown)]
    if cam_from_base is None:
        R = random_rotation(rng)
        centroid = pts.mean(axis=0)
        # Body points near the camera: laterally within 0.2 d, 0.1 d to 0.3 d behind it.
        c = mirror_distance * np.array([rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2),
                                        rng.uniform(-0.3, -0.1)])
        cam_from_base = gtsam.Pose3(R, c - R.matrix() @ centroid)
    p_cam = transform_points(cam_from_base, pts)
    theta = np.radians(rotation_deg)
    mirrors: list[gtsam.OrientedPlane3] = []
    observations: list[dict[str, NDArray[np.float64]]] = []
    for _ in range(n_images):
        for _try in range(max_tries):
            alpha, beta = rng.uniform(-theta, theta), rng.uniform(-theta, theta)
            n = mirror_normal(alpha if "x" in tilt_axes else 0.0,
                              beta if "y" in tilt_axes else 0.0)
            d = mirror_distance * rng.uniform(0.9, 1.1)
            if np.any(p_cam @ n >= d):  # a point behind the mirror
                continue
            uv = camera.pixels_from_points(reflect_points(p_cam, n, d))
            if camera.in_image(uv).all():
                break
        else:
            raise RuntimeError("could not place a mirror that shows every point; widen the "
                               "camera or reduce the rotation range")
        mirrors.append(plane_from_normal_distance(n, d))
        noisy = uv + rng.normal(scale=pixel_sigma, size=uv.shape)
        observations.append(dict(zip(ids, noisy, strict=True)))
    outliers: list[tuple[int, str]] = []
    if outlier_fraction > 0.0:
        all_obs = [(j, k) for j, obs in enumerate(observations) for k in obs]
        n_out = int(round(outlier_fraction * len(all_obs)))
        for idx in rng.choice(len(all_obs), size=n_out, replace=False):
            j, k = all_obs[idx]
            # A gross error: 20 to 100 px in a random direction.
            phi, r = rng.uniform(0, 2 * np.pi), rng.uniform(20.0, 100.0)
            observations[j][k] = observations[j][k] + r * np.array([np.cos(phi), np.sin(phi)])
            outliers.append((int(j), k))
        outliers.sort()
    unknown = tuple(i for i in ids if i.startswith("U"))
    return Scenario(camera, dict(zip(ids, pts, strict=True)), cam_from_base, mirrors,
                    observations, pixel_sigma, outliers, unknown)
