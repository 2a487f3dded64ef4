"""The result file and the human summary of a calibration."""

from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any

import gtsam
import numpy as np

from mirror_factors.errors import InputError
from mirror_factors.observations import ObservationSet
from mirror_factors.pipeline import CalibrationResult, mirror_entries, versions


def pose_entry(pose: gtsam.Pose3) -> dict[str, Any]:
    """``rotation`` (3x3), ``quaternion_xyzw``, ``translation``: p_C = R p_B + t."""
    q = pose.rotation().toQuaternion()
    return {"rotation": pose.rotation().matrix().tolist(),
            "quaternion_xyzw": [q.x(), q.y(), q.z(), q.w()],
            "translation": pose.translation().tolist()}


def robotics_entries(cam_from_base: gtsam.Pose3, parent: str = "base",
                     child: str = "camera_optical_frame") -> dict[str, Any]:
    """The 4x4 matrix, and base -> camera as ROS and URDF want it.

    ROS and URDF give the child's pose in the parent frame, i.e. ``base_from_cam`` (the
    inverse of cam_from_base); the child is the optical frame (z forward, x right, y down).
    """
    base_from_cam = cam_from_base.inverse()
    xyz = base_from_cam.translation()
    roll, pitch, yaw = base_from_cam.rotation().rpy()
    q = base_from_cam.rotation().toQuaternion()
    x, y, z = (f"{v:.9g}" for v in xyz)
    return {
        "cam_from_base_matrix": cam_from_base.matrix().tolist(),
        "base_from_cam_matrix": base_from_cam.matrix().tolist(),
        "ros1_static_transform_publisher": (
            f"rosrun tf2_ros static_transform_publisher {x} {y} {z} {yaw:.9g} {pitch:.9g} "
            f"{roll:.9g} {parent} {child}"),
        "ros2_static_transform_publisher": (
            f"ros2 run tf2_ros static_transform_publisher --x {x} --y {y} --z {z} "
            f"--qx {q.x():.9g} --qy {q.y():.9g} --qz {q.z():.9g} --qw {q.w():.9g} "
            f"--frame-id {parent} --child-frame-id {child}"),
        "urdf_origin": f'<origin xyz="{x} {y} {z}" rpy="{roll:.9g} {pitch:.9g} {yaw:.9g}"/>',
    }


def result_dict(result: CalibrationResult, obs: ObservationSet) -> dict[str, Any]:
    cov = result.covariance
    out: dict[str, Any] = {"cam_from_base": pose_entry(result.cam_from_base)}
    if cov is not None:
        sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
        out["covariance"] = cov.tolist()
        out["sigma3"] = {"rotation_deg": np.degrees(3 * sd[:3]).tolist(),
                         "translation": (3 * sd[3:]).tolist()}
    else:
        out["covariance"] = None
        out["sigma3"] = None
    out["initial"] = pose_entry(result.initial)
    out["mirrors"] = mirror_entries(result, obs)
    out["points"] = {pid: {"position": p.tolist(), "covariance": c.tolist()}
                     for pid, (p, c) in result.points.items()}
    out["outliers"] = [[img, pid] for img, pid in result.outliers]
    out["warnings"] = list(result.warnings)
    out["reprojection_rms_px"] = result.reprojection_rms_px
    out["reprojection_mean_px"] = result.reprojection_mean_px
    out["pixel_sigma"] = obs.pixel_sigma
    out["pixel_sigma_estimated"] = result.pixel_sigma_estimated
    out["iterations"] = result.iterations
    out["seconds"] = result.seconds
    out["transforms"] = robotics_entries(result.cam_from_base)
    out["versions"] = versions()
    out["initializer"] = result.diagnostics.get("initializer", {})
    out["timing_s"] = {k.removeprefix("seconds_"): v for k, v in result.diagnostics.items()
                       if k.startswith("seconds_")}
    return out


def _finite_json(obj: Any) -> Any:
    """NaN/inf are not JSON: write them as null."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite_json(v) for v in obj]
    return obj


def write_json_atomic(path: str | Path, data: Any, force: bool = False) -> None:
    """Write JSON to ``path`` via a temporary file in the same folder, then rename.

    Refuses to replace an existing file unless ``force``.
    """
    path = Path(path)
    if path.exists() and not force:
        raise InputError(f"{path} exists; pass --force to overwrite it")
    if path.exists() and path.is_dir():
        raise InputError(f"{path} is a directory")
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise InputError(f"{folder}: no such directory")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=folder)
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(_finite_json(data), f, indent=2)
            f.write("\n")
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def summary(result: CalibrationResult, obs: ObservationSet, init_only: bool = False) -> str:
    pose = result.cam_from_base
    q = pose.rotation().toQuaternion()
    t = pose.translation()
    lines = [
        "cam_from_base (p_C = R p_B + t)" + ("  [analytical only]" if init_only else ""),
        f"  translation      [{t[0]: .6g}, {t[1]: .6g}, {t[2]: .6g}]",
        f"  quaternion xyzw  [{q.x(): .6f}, {q.y(): .6f}, {q.z(): .6f}, {q.w(): .6f}]",
    ]
    if result.covariance is not None:
        sd = np.sqrt(np.maximum(np.diag(result.covariance), 0.0))
        r3, t3 = np.degrees(3 * sd[:3]), 3 * sd[3:]
        lines.append(f"  3-sigma rotation [{r3[0]:.4f}, {r3[1]:.4f}, {r3[2]:.4f}] deg")
        lines.append(f"  3-sigma transl.  [{t3[0]:.4g}, {t3[1]:.4g}, {t3[2]:.4g}]")
    used = sum(result.used)
    lines.append(f"images used {used}/{len(obs.images)}, outliers {len(result.outliers)}, "
                 f"reprojection RMS {result.reprojection_rms_px:.3f} px "
                 f"(mean {result.reprojection_mean_px:.3f} px; a posteriori sigma "
                 f"{result.pixel_sigma_estimated:.3f} px), LM iterations "
                 f"{result.iterations}, {result.seconds:.2f} s")
    for pid, (p, _) in result.points.items():
        lines.append(f"point {pid} reconstructed at [{p[0]:.6g}, {p[1]:.6g}, {p[2]:.6g}]")
    lines.extend(f"warning: {w}" for w in result.warnings)
    return "\n".join(lines)
