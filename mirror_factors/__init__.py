"""mirror-calib: mirror-based extrinsic camera calibration as GTSAM factors.

Hesch, Mourikis and Roumeliotis, "Mirror-Based Extrinsic Camera Calibration". The public
factors take a ``gtsam.Pose3`` cam_from_base (maps base coordinates into the camera frame),
one ``gtsam.OrientedPlane3`` mirror per image (camera frame) and, optionally, ``gtsam.Point3``
landmarks in the base frame.
"""

from importlib.metadata import PackageNotFoundError, version

from mirror_factors.cameras import Camera, read_colmap_cameras, read_opencv_yaml
from mirror_factors.factors import (
    CheiralityError,
    MirrorImageFactor,
    MirrorLandmarkFactor,
    MirrorProjectionFactor,
)

try:
    __version__ = version("mirror-calib")
except PackageNotFoundError:  # running from a source tree that was not installed
    __version__ = "0.0.0+unknown"

__all__ = [
    "Camera",
    "CheiralityError",
    "MirrorImageFactor",
    "MirrorLandmarkFactor",
    "MirrorProjectionFactor",
    "__version__",
    "read_colmap_cameras",
    "read_opencv_yaml",
]
