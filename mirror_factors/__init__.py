"""mirror-calib: mirror-based extrinsic camera calibration as GTSAM factors.

Hesch, Mourikis and Roumeliotis, "Mirror-Based Extrinsic Camera Calibration". The public
factors take a ``gtsam.Pose3`` cam_from_base (maps base coordinates into the camera frame),
one ``gtsam.OrientedPlane3`` mirror per image (camera frame) and, optionally, ``gtsam.Point3``
landmarks in the base frame.

Layers (each imports only the ones above it):

* ``mirror_factors.core``: factors, measurement model, kernels, geometry, cameras, batched
  linearisation, optimizer, SLAM helpers, the observations in memory and the simulator
  (gtsam, numpy, pycolmap only);
* ``initializers`` (top-level package): the analytical solution of the paper
  (:func:`analytic_solution`: cam_from_base and every mirror from no initial guess, the
  start a SLAM graph needs for its extrinsic);
* ``mirror_factors.io``: reading the user's files, writing outputs safely;
* ``mirror_factors.calibration``: observations, the standalone pipeline, results;
* ``mirror_factors.frontend``: detection and tracking of targets in images (OpenCV);
* ``mirror_factors.apps``: command line, report, simulation study, demo, datasets.

The names below are the public API; they are imported on first use, so that
``import mirror_factors`` stays cheap.
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

_EXPORTS = {
    "Camera": "mirror_factors.core.cameras",
    "CheiralityError": "mirror_factors.core.factors",
    "MirrorImageFactor": "mirror_factors.core.factors",
    "MirrorLandmarkFactor": "mirror_factors.core.factors",
    "MirrorProjectionFactor": "mirror_factors.core.factors",
    "VectorKernel": "mirror_factors.core.kernels",
    "reflected_projection": "mirror_factors.core.projection",
    "BatchedGraph": "mirror_factors.core.batch",
    "levenberg_marquardt": "mirror_factors.core.optimize",
    "default_params": "mirror_factors.core.optimize",
    "OptimizerResult": "mirror_factors.core.optimize",
    "Status": "mirror_factors.core.optimize",
    "add_mirror_image": "mirror_factors.core.slam",
    "initial_mirror": "mirror_factors.core.slam",
    "ExtrinsicProjectionFactor": "mirror_factors.core.slam",
    "plane_from_normal_distance": "mirror_factors.core.geometry",
    "normal_distance_from_plane": "mirror_factors.core.geometry",
    "pose_error": "mirror_factors.core.geometry",
    "camera_frame_covariance": "mirror_factors.core.geometry",
    "AddedImage": "mirror_factors.core.slam",
    "isam2_params": "mirror_factors.core.slam",
    "isam2_relinearize": "mirror_factors.core.slam",
    "analytic_solution": "initializers.analytic",
    "AnalyticSolution": "initializers.analytic",
    "read_camera": "mirror_factors.io.camera_files",
    "read_colmap_cameras": "mirror_factors.io.camera_files",
    "read_opencv_yaml": "mirror_factors.io.camera_files",
    "ObservationSet": "mirror_factors.core.observations",
    "ImageObservations": "mirror_factors.core.observations",
    "load_observations": "mirror_factors.calibration.observations",
    "parse_observations": "mirror_factors.calibration.observations",
    "write_observations": "mirror_factors.calibration.observations",
    "calibrate": "mirror_factors.calibration.pipeline",
    "initial_solution": "mirror_factors.calibration.pipeline",
    "CalibrationResult": "mirror_factors.calibration.pipeline",
    "InputError": "mirror_factors.errors",
    "DegenerateGeometryError": "mirror_factors.errors",
}

__version__ = "0.1.0"  # the package's version (pyproject.toml reads it from here)
__all__ = sorted([*_EXPORTS, "__version__"])


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'mirror_factors' has no attribute {name!r}")
    value = getattr(import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return __all__
