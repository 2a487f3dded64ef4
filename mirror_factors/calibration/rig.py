"""Several cameras on one body, each calibrated to the same base through its own mirror views,
and every pairwise transform with its propagated uncertainty (cameras need no common view).

Each camera's observations are independent of the others' (the base points are known
constants), so the calibrations are solved separately and their covariances are independent:
for ``to_from_from = to_from_base * from_from_base^-1`` the covariance is
``H_to S_to H_to^T + H_from S_from H_from^T`` with GTSAM's ``compose`` / ``inverse``
Jacobians, in the result file's ``[d_theta; d_t]`` convention (the ``to`` camera's frame).
Outputs in the formats rigs are read in: a Kalibr camchain, a COLMAP rig configuration and a
ROS tf tree (metres).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gtsam
import numpy as np
from numpy.typing import NDArray

from mirror_factors.calibration.observations import ObservationSet
from mirror_factors.calibration.pipeline import CalibrationResult, calibrate
from mirror_factors.calibration.results import metres_per_unit, pose_entry, result_dict
from mirror_factors.core.cameras import Camera
from mirror_factors.core.geometry import tangent_to_camera_frame
from mirror_factors.errors import InputError

FloatArray = NDArray[np.float64]


@dataclass
class RigCalibration:
    """The cameras' ``names``, observation sets and calibrations, in the order given."""

    names: list[str]
    observations: list[ObservationSet]
    results: list[CalibrationResult]


def check_shared_points(names: list[str], sets: list[ObservationSet]) -> None:
    """Points of the same id must be the same base point in every camera's file."""
    seen: dict[str, tuple[str, FloatArray]] = {}
    units = {obs.units for obs in sets}
    if len(units) > 1:
        raise InputError("the cameras' observation files state different units: "
                         + ", ".join(f"{n}: {o.units}" for n, o in zip(names, sets, strict=True)))
    for name, obs in zip(names, sets, strict=True):
        for pid, p in obs.points_in_base.items():
            if p is None:
                continue
            if pid in seen:
                other, q = seen[pid]
                scale = max(float(np.abs(q).max()), 1.0)
                if np.abs(p - q).max() > 1e-9 * scale:
                    raise InputError(f"point '{pid}' is {p.tolist()} in {name} but "
                                     f"{q.tolist()} in {other}: one base frame, one position")
            else:
                seen[pid] = (name, p)


def calibrate_rig(names: list[str], sets: list[ObservationSet], **kwargs: Any
                  ) -> RigCalibration:
    """Calibrate every camera (``kwargs`` go to :func:`calibrate`)."""
    if len(set(names)) != len(names):
        raise InputError(f"camera names must differ, got {', '.join(names)}")
    check_shared_points(names, sets)
    for name, obs in zip(names, sets, strict=True):
        if obs.symmetries:  # each camera would settle its own turn of the target
            raise InputError(
                f"camera {name}: the target looks the same under {len(obs.symmetries)} "
                "relabelling(s) (the file's symmetries), so each camera would fix its own turn "
                "of the base frame and the relative transforms could be off by that turn: use "
                "a target whose colours or markers fix its orientation (a chessboard with COLS "
                "+ ROWS odd and not square, ChArUco, fiducials)")
    results = []
    for name, obs in zip(names, sets, strict=True):
        try:
            results.append(calibrate(obs, **kwargs))
        except InputError as e:
            raise InputError(f"camera {name}: {e}") from None
    return RigCalibration(list(names), list(sets), results)


def relative_pose(to_from_base: gtsam.Pose3, cov_to: FloatArray, from_from_base: gtsam.Pose3,
                  cov_from: FloatArray) -> tuple[gtsam.Pose3, FloatArray]:
    """``to_from_from`` and its 6x6 covariance, from two independent calibrations whose
    covariances are in the ``[d_theta; d_t]`` camera-frame convention."""
    H_inv = np.zeros((6, 6), order="F")
    base_from_from = from_from_base.inverse(H_inv)
    H_to, H_b = np.zeros((6, 6), order="F"), np.zeros((6, 6), order="F")
    rel = to_from_base.compose(base_from_from, H_to, H_b)

    def to_gtsam(pose: gtsam.Pose3, cov: FloatArray) -> FloatArray:
        J_inv = np.linalg.inv(tangent_to_camera_frame(pose))
        return J_inv @ cov @ J_inv.T

    A = H_b @ H_inv
    cov_g = H_to @ to_gtsam(to_from_base, cov_to) @ H_to.T + A @ to_gtsam(
        from_from_base, cov_from) @ A.T
    J = tangent_to_camera_frame(rel)
    return rel, J @ cov_g @ J.T


def relatives(rig: RigCalibration) -> list[dict[str, Any]]:
    """Every ordered pair (from, to), i < j: ``to_from_from`` with its covariance."""
    out = []
    for i in range(len(rig.names)):
        for j in range(i + 1, len(rig.names)):
            a, b = rig.results[i], rig.results[j]
            if a.covariance is None or b.covariance is None:
                continue
            rel, cov = relative_pose(b.cam_from_base, b.covariance, a.cam_from_base,
                                     a.covariance)
            sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
            out.append({"from": rig.names[i], "to": rig.names[j], **pose_entry(rel),
                        "covariance": cov.tolist(),
                        "sigma3": {"rotation_deg": np.degrees(3 * sd[:3]).tolist(),
                                   "translation": (3 * sd[3:]).tolist()}})
    return out


def _kalibr_camera(camera: Camera) -> dict[str, Any] | None:
    """Kalibr's camera_model / intrinsics / distortion for a COLMAP model, where it has one."""
    p = list(camera.params)
    if camera.model.startswith("SIMPLE_") and camera.model != "SIMPLE_FISHEYE":
        p = [p[0], p[0], *p[1:]]
    models = {"SIMPLE_PINHOLE": ("pinhole", "none", 0), "PINHOLE": ("pinhole", "none", 0),
              "OPENCV": ("pinhole", "radtan", 4), "OPENCV_FISHEYE": ("pinhole", "equidistant", 4),
              "FOV": ("pinhole", "fov", 1)}
    if camera.model == "EUCM":
        return {"camera_model": "eucm", "intrinsics": [p[4], p[5], *p[:4]],
                "distortion_model": "none", "distortion_coeffs": []}
    if camera.model not in models:
        return None
    model, dist, n = models[camera.model]
    return {"camera_model": model, "intrinsics": p[:4], "distortion_model": dist,
            "distortion_coeffs": p[4:4 + n]}


def kalibr_camchain(rig: RigCalibration, to_metres: float) -> tuple[str, list[str]]:
    """A Kalibr camchain YAML (``T_cn_cnm1``: camera n from camera n-1, metres) and the
    cameras Kalibr has no model for."""
    import yaml

    chain: dict[str, Any] = {}
    missing = []
    for n, (name, obs, res) in enumerate(zip(rig.names, rig.observations, rig.results,
                                             strict=True)):
        camera = res.estimate.camera or obs.camera
        entry: dict[str, Any] = {"rostopic": f"/{name}/image_raw",
                                 "resolution": [camera.width, camera.height]}
        intr = _kalibr_camera(camera)
        if intr is None:
            missing.append(f"{name} ({camera.model})")
            entry["colmap_camera"] = camera.to_dict()
        else:
            entry.update(intr)
        if n:
            rel = res.cam_from_base * rig.results[n - 1].cam_from_base.inverse()
            T = rel.matrix()
            T[:3, 3] *= to_metres
            entry["T_cn_cnm1"] = T.tolist()
        chain[f"cam{n}"] = entry
    return yaml.safe_dump(chain, sort_keys=False), missing


def colmap_rig_config(rig: RigCalibration, to_metres: float) -> list[dict[str, Any]]:
    """A COLMAP rig configuration (``pycolmap.read_rig_config``): COLMAP's rig frame is its
    reference sensor, here the first camera; ``cam_from_rig`` of the others in metres,
    rotations as [w, x, y, z]."""
    cams = []
    ref = rig.results[0].cam_from_base
    for n, (name, res) in enumerate(zip(rig.names, rig.results, strict=True)):
        if n == 0:
            cams.append({"image_prefix": f"{name}/", "ref_sensor": True})
            continue
        rel = res.cam_from_base * ref.inverse()
        q = rel.rotation().toQuaternion()
        cams.append({"image_prefix": f"{name}/",
                     "cam_from_rig_rotation": [q.w(), q.x(), q.y(), q.z()],
                     "cam_from_rig_translation": (rel.translation() * to_metres).tolist()})
    return [{"cameras": cams}]


def ros_tf_tree(rig: RigCalibration, to_metres: float, parent: str = "base") -> list[str]:
    """One ROS 2 static transform per camera, base to its optical frame, metres."""
    out = []
    for name, res in zip(rig.names, rig.results, strict=True):
        base_from_cam = res.cam_from_base.inverse()
        x, y, z = (f"{v * to_metres:.9g}" for v in base_from_cam.translation())
        q = base_from_cam.rotation().toQuaternion()
        out.append(f"ros2 run tf2_ros static_transform_publisher --x {x} --y {y} --z {z} "
                   f"--qx {q.x():.9g} --qy {q.y():.9g} --qz {q.z():.9g} --qw {q.w():.9g} "
                   f"--frame-id {parent} --child-frame-id {name}_optical_frame")
    return out


def rig_dict(rig: RigCalibration) -> dict[str, Any]:
    """The rig result file: per-camera results, pairwise transforms, rig-format outputs."""
    cameras = []
    for name, res in zip(rig.names, rig.results, strict=True):
        cameras.append({"name": name, **result_dict(res)})
    verdicts = [c["quality"] for c in cameras]
    out: dict[str, Any] = {
        "quality": "suspect" if "suspect" in verdicts else verdicts[0],
        "quality_reasons": [f"{c['name']}: {r}" for c in cameras for r in c["quality_reasons"]],
        "units": rig.observations[0].units,
        "cameras": cameras,
        "relative": relatives(rig),
    }
    to_m, note = metres_per_unit(rig.observations[0].units, rig.results[0].cam_from_base)
    out["warnings"] = [note] if note else []
    if to_m is not None:
        text, missing = kalibr_camchain(rig, to_m)
        out["kalibr_camchain_yaml"] = text
        if missing:
            out["warnings"].append("Kalibr has no model for " + ", ".join(missing)
                                   + ": their COLMAP camera is in the camchain instead")
        out["colmap_rig_config"] = colmap_rig_config(rig, to_m)
        out["ros2_static_transforms"] = ros_tf_tree(rig, to_m)
    return out



def rig_summary(rig: RigCalibration, data: dict[str, Any]) -> str:
    """The human summary: each camera's, then every pairwise transform with its 3-sigma."""
    from mirror_factors.calibration.results import summary

    lines = [f"rig of {len(rig.names)} cameras: quality {data['quality'].upper()}"]
    for name, res in zip(rig.names, rig.results, strict=True):
        lines += ["", f"== {name} ==", summary(res)]
    lines.append("")
    unit = f" {data['units']}" if data["units"] else ""
    for r in data["relative"]:
        t = r["translation"]
        s3 = r["sigma3"]
        lines.append(f"{r['to']}_from_{r['from']}: translation [{t[0]:.6g}, {t[1]:.6g}, "
                     f"{t[2]:.6g}]{unit} (3-sigma "
                     f"[{', '.join(f'{v:.3g}' for v in s3['translation'])}]), rotation 3-sigma "
                     f"[{', '.join(f'{v:.3f}' for v in s3['rotation_deg'])}] deg")
    lines += [f"warning: {w}" for w in data["warnings"]]
    return "\n".join(lines)
