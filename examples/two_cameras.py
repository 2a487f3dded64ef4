"""3. Two cameras with no common view on one rig, each calibrated to the same base.

Each camera sees the rig's fiducials only through a mirror; each is calibrated on its own,
and the camera-to-camera transform ``cam1_from_cam2 = cam1_from_base * cam2_from_base^-1``
follows with its covariance (the two calibrations are independent; first-order propagation
with GTSAM's own Jacobians): ``mirror_factors.calibration.rig``, what
``mirror-calib calibrate CAM1.json CAM2.json -o RIG.json`` runs. Kumar et al. need 5 mirror
views per camera for their linear solution; this is shown with 5, and with 3, the minimum
of Hesch et al.

    python examples/two_cameras.py
"""

from __future__ import annotations

import gtsam
import numpy as np

from mirror_factors import pose_error
from mirror_factors.calibration.rig import calibrate_rig, relative_pose
from mirror_factors.core.simulation import TRIANGLE, simulate


def main(images: tuple[int, ...] = (3, 5, 30), seed: int = 4, verbose: bool = True
         ) -> dict[int, dict[str, float]]:
    fiducials = TRIANGLE + np.array([0.0, 0.0, 0.05])
    # Camera 1 looks forward, camera 2 backward: no overlap.
    cam1_from_base = gtsam.Pose3(gtsam.Rot3.Ypr(0.1, 0.05, -0.02), [-0.10, -0.05, -0.08])
    cam2_from_base = gtsam.Pose3(gtsam.Rot3.Ypr(np.pi - 0.1, -0.05, 0.03), [0.12, -0.06, -0.09])
    truth = cam1_from_base.compose(cam2_from_base.inverse())
    out = {}
    for n in images:
        sets = []
        for c, truth_c in enumerate((cam1_from_base, cam2_from_base)):
            sc = simulate(np.random.default_rng(100 * seed + 10 * n + c), n_images=n,
                          pixel_sigma=0.5, points_in_base=fiducials, cam_from_base=truth_c)
            sets.append(sc.observation_set())
        rig = calibrate_rig(["cam1", "cam2"], sets, seed=seed)
        a, b = rig.results
        rel, cov = relative_pose(a.cam_from_base, a.covariance, b.cam_from_base, b.covariance)
        e = pose_error(rel, truth)
        sd = np.sqrt(np.diag(cov))
        out[n] = {"rot_deg": float(np.degrees(np.linalg.norm(e[:3]))),
                  "trans_m": float(np.linalg.norm(e[3:])),
                  "sigma3_rot_deg": float(np.degrees(3 * np.linalg.norm(sd[:3]))),
                  "sigma3_trans_m": float(3 * np.linalg.norm(sd[3:])),
                  "nees": float(e @ np.linalg.solve(cov, e))}
        if verbose:
            t = rel.translation()
            print(f"{n:3d} mirror images per camera: cam1_from_cam2 t = [{t[0]:.4f}, "
                  f"{t[1]:.4f}, {t[2]:.4f}] m, error {out[n]['rot_deg']:.3f} deg, "
                  f"{100 * out[n]['trans_m']:.2f} cm; 3-sigma {out[n]['sigma3_rot_deg']:.3f} "
                  f"deg, {100 * out[n]['sigma3_trans_m']:.2f} cm")
    return out


if __name__ == "__main__":
    main()
