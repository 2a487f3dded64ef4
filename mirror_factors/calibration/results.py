"""The result file (as a dict) and the human summary of a calibration."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gtsam
import numpy as np

from mirror_factors.calibration.pipeline import CalibrationResult
from mirror_factors.core.geometry import normal_distance_from_plane
from mirror_factors.core.observations import UNITS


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


def mirror_entries(result: CalibrationResult) -> list[dict[str, Any]]:
    """One entry per image: its mirror ``{x : normal . x = distance}`` (camera frame), used."""
    out = []
    for name, plane, used in zip(result.data.image_names, result.estimate.mirrors,
                                 result.data.used, strict=True):
        if plane is None:
            out.append({"image": name, "normal": None, "distance": None, "used": False})
            continue
        n, d = normal_distance_from_plane(plane)
        out.append({"image": name, "normal": n.tolist(), "distance": d, "used": used})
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
def result_dict(result: CalibrationResult) -> dict[str, Any]:
    """The result file's content (JSON types)."""
    cov = result.covariance
    est, unc, data, sig = result.estimate, result.uncertainty, result.data, result.sigmas
    out: dict[str, Any] = {}
    q = result.quality
    out["quality"] = "initial_only" if q is None else q.verdict
    out["quality_reasons"] = [] if q is None else [r.text for r in q.reasons]
    out["weak_directions"] = [] if q is None else list(q.weak)
    out["weak_direction_records"] = [] if q is None else [w.to_dict(data.units)
                                                          for w in q.weak_records]
    out["cam_from_base"] = pose_entry(est.cam_from_base)
    if cov is not None:
        sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
        out["covariance"] = cov.tolist()
        out["sigma3"] = {"rotation_deg": np.degrees(3 * sd[:3]).tolist(),
                         "translation": (3 * sd[3:]).tolist()}
    else:
        out["covariance"] = None
        out["sigma3"] = None
    if est.camera is not None:
        cc = unc.camera
        out["camera"] = est.camera.to_dict()
        out["camera"]["refined"] = list(unc.refined_parameters)
        out["camera"]["held"] = list(unc.held_parameters)
        out["camera_covariance"] = None if cc is None else cc.tolist()
        out["camera_sigma3"] = None if cc is None else (
            3 * np.sqrt(np.maximum(np.diag(cc), 0.0))).tolist()
        out["camera_given"] = est.camera_given.to_dict()
    out["initial"] = pose_entry(est.initial)
    out["mirrors"] = mirror_entries(result)
    out["points"] = {pid: {"position": p.tolist(), "covariance": unc.points[pid].tolist()}
                     for pid, p in est.points.items()}
    out["outliers"] = [[img, pid] for img, pid in data.outliers]
    out["warnings"] = list(data.warnings)
    out["reprojection_rms_px"] = data.reprojection_rms_px
    out["reprojection_mean_px"] = data.reprojection_mean_px
    out["pixel_sigma"] = "auto" if sig.stated is None else sig.stated
    out["pixel_sigma_used"] = sig.used
    out["pixel_sigma_robust"] = sig.robust
    out["pixel_sigma_estimated"] = sig.a_posteriori
    out["residual_dof"] = sig.dof
    out["outlier_gate"] = None if sig.gate is None else sig.gate.to_dict()
    out["iterations"] = result.timing.iterations
    out["seconds"] = result.timing.seconds
    to_m, note = metres_per_unit(data.units, est.cam_from_base)
    out["units"] = data.units
    out["transforms"] = robotics_entries(est.cam_from_base, to_metres=to_m)
    out["transforms"]["units"] = "m" if to_m is not None else None
    if note:
        out["warnings"].append(note)
    out["versions"] = versions()
    out["initializer"] = initializer_entry(result)
    out["timing_s"] = {"initializer": result.timing.initializer,
                       "refinement": result.timing.refinement}
    return out


def initializer_entry(result: CalibrationResult) -> dict[str, Any]:
    """The analytical solution's diagnostics (but the per-image residuals) and the
    hypothesis kept."""
    d = result.initializer.diagnostics
    return {"usable_images": d.usable_images, "triplets_tried": d.triplets_tried,
            "cluster_size": d.cluster_size, "mirror_spread_deg": d.mirror_spread_deg,
            "rejected": dict(d.rejected), "labels": dict(d.labels),
            "ransac_gate_px": d.ransac_gate_px, "residual_scale_px": d.residual_scale_px,
            "hypotheses": result.initializer.hypotheses,
            "hypothesis_chosen": result.initializer.hypothesis_chosen}


def summary(result: CalibrationResult) -> str:
    """The human summary of a calibration (the analytical solution alone when it has no
    verdict)."""
    pose = result.cam_from_base
    q = pose.rotation().toQuaternion()
    t = pose.translation()
    verdict = result.quality
    units = result.data.units
    lines = []
    if verdict is not None:
        lines.append(f"quality: {verdict.verdict.upper()}" + (
            "" if verdict.verdict == "good" else " - do not use without checking:"))
        lines += [f"  - {r.text}" for r in verdict.reasons]
    lines += [
        "cam_from_base (p_C = R p_B + t)" + ("  [analytical only]" if verdict is None else ""),
        f"  translation      [{t[0]: .6g}, {t[1]: .6g}, {t[2]: .6g}]"
        + (f" {units}" if units else " (units not stated)"),
        f"  quaternion xyzw  [{q.x(): .6f}, {q.y(): .6f}, {q.z(): .6f}, {q.w(): .6f}]",
    ]
    if result.covariance is not None:
        sd = np.sqrt(np.maximum(np.diag(result.covariance), 0.0))
        r3, t3 = np.degrees(3 * sd[:3]), 3 * sd[3:]
        lines.append(f"  3-sigma rotation [{r3[0]:.4f}, {r3[1]:.4f}, {r3[2]:.4f}] deg")
        lines.append(f"  3-sigma transl.  [{t3[0]:.4g}, {t3[1]:.4g}, {t3[2]:.4g}]"
                     + (f" {result.data.units}" if result.data.units else " (units not stated)"))
    camera, cc = result.estimate.camera, result.uncertainty.camera
    if camera is not None:
        names = str(camera.params_info).split(", ")
        sd = (np.sqrt(np.maximum(np.diag(cc), 0.0)) if cc is not None
              else np.full(len(names), np.nan))
        lines.append(f"intrinsics refined ({camera.model}; 3-sigma):")
        lines.append("  " + ", ".join(
            f"{n} {v:.6g}" + (f" +-{3 * s:.2g}" if s > 0 else "")
            for n, v, s in zip(names, camera.params, sd, strict=True)))
    data = result.data
    used = sum(data.used)
    unused = len(data.used) - used - data.repeats
    why = ", ".join(part for part in (
        f"{data.repeats} repeat an earlier mirror pose" if data.repeats else "",
        f"{unused} not usable" if unused else "") if part)
    sigma = (f"; a posteriori sigma {result.sigmas.a_posteriori:.3f} px"
             if np.isfinite(result.sigmas.a_posteriori) else "")
    lines.append(f"images used {used}/{len(data.used)}" + (f" ({why})" if why else "")
                 + f", outliers {len(data.outliers)}, "
                 f"reprojection RMS {data.reprojection_rms_px:.3f} px "
                 f"(mean {data.reprojection_mean_px:.3f} px{sigma}), LM iterations "
                 f"{result.timing.iterations}, {result.timing.seconds:.2f} s")
    for pid, p in result.estimate.points.items():
        lines.append(f"point {pid} reconstructed at [{p[0]:.6g}, {p[1]:.6g}, {p[2]:.6g}]")
    if verdict is not None:
        lines.extend(verdict.weak)
    lines.extend(f"warning: {w}" for w in data.warnings)
    return "\n".join(lines)
