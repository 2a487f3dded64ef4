"""The result file (as a dict) and the human summary of a calibration."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gtsam
import numpy as np

from mirror_factors.calibration.observations import UNITS, ObservationSet
from mirror_factors.calibration.pipeline import CalibrationResult
from mirror_factors.core.geometry import normal_distance_from_plane


def pose_entry(pose: gtsam.Pose3) -> dict[str, Any]:
    """``rotation`` (3x3), ``quaternion_xyzw``, ``translation``: p_C = R p_B + t."""
    q = pose.rotation().toQuaternion()
    return {"rotation": pose.rotation().matrix().tolist(),
            "quaternion_xyzw": [q.x(), q.y(), q.z(), q.w()],
            "translation": pose.translation().tolist()}


PLAUSIBLE_METRES = (0.005, 20.0)  # camera-to-base distances a robot or rig has


def metres_per_unit(units: str | None, cam_from_base: gtsam.Pose3) -> tuple[float | None, str]:
    """The factor from the points' unit to metres, and a warning ("" if none): a stated unit
    converts; without one the numbers are taken as metres only when the camera-to-base
    distance is plausible in metres, else None (no ROS / URDF output)."""
    if units is not None:
        return UNITS[units], ""
    dist = float(np.linalg.norm(cam_from_base.inverse().translation()))
    lo, hi = PLAUSIBLE_METRES
    if lo <= dist <= hi:
        return 1.0, ("no units stated: the ROS and URDF outputs take the points as metres "
                     "(state \"units\" in the observation file)")
    return None, (f"no units stated and the camera is {dist:.4g} units from the base origin, "
                  "not plausibly metres: ROS and URDF outputs left out (state \"units\": "
                  "m, cm, mm or in)")


def robotics_entries(cam_from_base: gtsam.Pose3, parent: str = "base",
                     child: str = "camera_optical_frame", to_metres: float | None = 1.0
                     ) -> dict[str, Any]:
    """The 4x4 matrix, and base -> camera as ROS and URDF want it, in metres (REP 103).

    ROS and URDF give the child's pose in the parent frame, i.e. ``base_from_cam`` (the
    inverse of cam_from_base); the child is the optical frame (z forward, x right, y down).
    ``to_metres`` converts the points' unit (None: no ROS / URDF entries).
    """
    base_from_cam = cam_from_base.inverse()
    if to_metres is None:
        return {"cam_from_base_matrix": cam_from_base.matrix().tolist(),
                "base_from_cam_matrix": base_from_cam.matrix().tolist()}
    xyz = base_from_cam.translation() * to_metres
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


def mirror_entries(result: CalibrationResult, obs: ObservationSet) -> list[dict[str, Any]]:
    """One entry per image: its mirror ``{x : normal . x = distance}`` (camera frame), used."""
    out = []
    for img, plane, used in zip(obs.images, result.mirrors, result.used, strict=True):
        if plane is None:
            out.append({"image": img.name, "normal": None, "distance": None, "used": False})
            continue
        n, d = normal_distance_from_plane(plane)
        out.append({"image": img.name, "normal": n.tolist(), "distance": d, "used": used})
    return out


def installed_version(module: Any, distribution: str) -> str:
    """The installed version of ``distribution``, whose package ``module`` is imported.

    Read from the name of its ``{name}-{version}.dist-info`` folder beside the package (the
    PyPA layout of installed projects) when there is exactly one; otherwise, as for
    installs that do not follow it, from ``importlib.metadata``, whose import alone costs
    about 13 ms of every command's start-up; "unknown" for a package that no installer
    recorded (GTSAM built from source and put on the path).
    """
    name = distribution.replace("-", "_")
    where = getattr(module, "__file__", None)  # None for a namespace package
    found = [] if where is None else list(
        Path(where).resolve().parent.parent.glob(f"{name}-*.dist-info"))
    if len(found) == 1:
        return found[0].name[len(name) + 1:-len(".dist-info")]
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(distribution)
    except PackageNotFoundError:
        return "unknown"


def versions() -> dict[str, str]:
    """The versions of this package and of GTSAM, recorded in every result."""
    from mirror_factors import __version__

    return {"mirror_calib": __version__, "gtsam": installed_version(gtsam, "gtsam")}
def result_dict(result: CalibrationResult, obs: ObservationSet) -> dict[str, Any]:
    cov = result.covariance
    out: dict[str, Any] = {}
    q = result.quality
    out["quality"] = "initial_only" if q is None else q.verdict
    out["quality_reasons"] = [] if q is None else list(q.reasons)
    out["weak_directions"] = [] if q is None else list(q.weak)
    out["cam_from_base"] = pose_entry(result.cam_from_base)
    if cov is not None:
        sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
        out["covariance"] = cov.tolist()
        out["sigma3"] = {"rotation_deg": np.degrees(3 * sd[:3]).tolist(),
                         "translation": (3 * sd[3:]).tolist()}
    else:
        out["covariance"] = None
        out["sigma3"] = None
    if result.camera is not None:
        cc = result.camera_covariance
        out["camera"] = result.camera.to_dict()
        out["camera"]["refined"] = list(result.refined_parameters)
        out["camera_covariance"] = None if cc is None else cc.tolist()
        out["camera_sigma3"] = None if cc is None else (
            3 * np.sqrt(np.maximum(np.diag(cc), 0.0))).tolist()
        out["camera_given"] = obs.camera.to_dict()
    out["initial"] = pose_entry(result.initial)
    out["mirrors"] = mirror_entries(result, obs)
    out["points"] = {pid: {"position": p.tolist(), "covariance": c.tolist()}
                     for pid, (p, c) in result.points.items()}
    out["outliers"] = [[img, pid] for img, pid in result.outliers]
    out["warnings"] = list(result.warnings)
    out["reprojection_rms_px"] = result.reprojection_rms_px
    out["reprojection_mean_px"] = result.reprojection_mean_px
    out["pixel_sigma"] = "auto" if obs.pixel_sigma is None else obs.pixel_sigma
    out["pixel_sigma_used"] = result.pixel_sigma_used
    out["pixel_sigma_robust"] = result.pixel_sigma_robust
    out["pixel_sigma_estimated"] = result.pixel_sigma_estimated
    out["iterations"] = result.iterations
    out["seconds"] = result.seconds
    to_m, note = metres_per_unit(obs.units, result.cam_from_base)
    out["units"] = obs.units
    out["transforms"] = robotics_entries(result.cam_from_base, to_metres=to_m)
    out["transforms"]["units"] = "m" if to_m is not None else None
    if note:
        out["warnings"].append(note)
    out["versions"] = versions()
    out["initializer"] = result.diagnostics.get("initializer", {})
    out["timing_s"] = {k.removeprefix("seconds_"): v for k, v in result.diagnostics.items()
                       if k.startswith("seconds_")}
    return out


def summary(result: CalibrationResult, obs: ObservationSet, init_only: bool = False) -> str:
    pose = result.cam_from_base
    q = pose.rotation().toQuaternion()
    t = pose.translation()
    verdict = result.quality
    lines = []
    if verdict is not None:
        lines.append(f"quality: {verdict.verdict.upper()}" + (
            "" if verdict.verdict == "good" else " - do not use without checking:"))
        lines += [f"  - {r}" for r in verdict.reasons]
    lines += [
        "cam_from_base (p_C = R p_B + t)" + ("  [analytical only]" if init_only else ""),
        f"  translation      [{t[0]: .6g}, {t[1]: .6g}, {t[2]: .6g}]"
        + (f" {obs.units}" if obs.units else " (units not stated)"),
        f"  quaternion xyzw  [{q.x(): .6f}, {q.y(): .6f}, {q.z(): .6f}, {q.w(): .6f}]",
    ]
    if result.covariance is not None:
        sd = np.sqrt(np.maximum(np.diag(result.covariance), 0.0))
        r3, t3 = np.degrees(3 * sd[:3]), 3 * sd[3:]
        lines.append(f"  3-sigma rotation [{r3[0]:.4f}, {r3[1]:.4f}, {r3[2]:.4f}] deg")
        lines.append(f"  3-sigma transl.  [{t3[0]:.4g}, {t3[1]:.4g}, {t3[2]:.4g}]"
                     + (f" {obs.units}" if obs.units else " (units not stated)"))
    if result.camera is not None:
        names = str(result.camera.params_info).split(", ")
        sd = (np.sqrt(np.maximum(np.diag(result.camera_covariance), 0.0))
              if result.camera_covariance is not None else np.full(len(names), np.nan))
        lines.append(f"intrinsics refined ({result.camera.model}; 3-sigma):")
        lines.append("  " + ", ".join(
            f"{n} {v:.6g}" + (f" +-{3 * s:.2g}" if s > 0 else "")
            for n, v, s in zip(names, result.camera.params, sd, strict=True)))
    used = sum(result.used)
    repeats = int(result.diagnostics.get("repeats", 0))
    unused = len(obs.images) - used - repeats
    why = ", ".join(part for part in (
        f"{repeats} repeat an earlier mirror pose" if repeats else "",
        f"{unused} not usable" if unused else "") if part)
    sigma = (f"; a posteriori sigma {result.pixel_sigma_estimated:.3f} px"
             if np.isfinite(result.pixel_sigma_estimated) else "")
    lines.append(f"images used {used}/{len(obs.images)}" + (f" ({why})" if why else "")
                 + f", outliers {len(result.outliers)}, "
                 f"reprojection RMS {result.reprojection_rms_px:.3f} px "
                 f"(mean {result.reprojection_mean_px:.3f} px{sigma}), LM iterations "
                 f"{result.iterations}, {result.seconds:.2f} s")
    for pid, (p, _) in result.points.items():
        lines.append(f"point {pid} reconstructed at [{p[0]:.6g}, {p[1]:.6g}, {p[2]:.6g}]")
    if verdict is not None:
        lines.extend(verdict.weak)
    lines.extend(f"warning: {w}" for w in result.warnings)
    return "\n".join(lines)
