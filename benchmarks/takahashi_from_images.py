"""The real data set from its five JPEGs alone: detect, calibrate, report, and compare.

    python benchmarks/takahashi_from_images.py [--out DIR] [--force] [--update-docs]

Writes into ``out/takahashi2012`` (ignored by git) unless told otherwise; ``--update-docs``
rewrites the tracked ``docs/takahashi2012`` (the report the README links to).

Detects the 10 x 7 chessboard through the mirror in ``input{1..5}.jpg`` (none of the data
set's corner files is read for that), calibrates, writes the report, then calibrates from
the hand-checked corner files and prints how closely the two agree, against the 3-sigma
bounds.
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

import numpy as np

from mirror_factors.apps.cli import main as cli
from mirror_factors.apps.datasets import takahashi2012, takahashi2012_dir
from mirror_factors.core.geometry import rotation_angle_deg


def main() -> None:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default=None, metavar="DIR",
                   help="output folder (default out/takahashi2012)")
    p.add_argument("--update-docs", action="store_true",
                   help="write into the tracked docs/takahashi2012 (replacing it)")
    p.add_argument("--force", action="store_true", help="replace an existing --out folder")
    a = p.parse_args()
    if a.update_docs and a.out is not None:
        p.error("--update-docs writes docs/takahashi2012: give it or --out, not both")
    out = Path("docs/takahashi2012" if a.update_docs else a.out or "out/takahashi2012")
    if out.exists() and any(out.iterdir()):
        if not (a.force or a.update_docs):
            p.error(f"{out} exists and is not empty: pass --force to replace it")
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    data = takahashi2012(70)
    (out / "camera.json").write_text(json.dumps({"camera": data["camera"]}, indent=1))
    (out / "observations_corner_files.json").write_text(json.dumps(data, indent=1))
    images = [str(takahashi2012_dir() / f"input{k}.jpg") for k in range(1, 6)]
    assert cli(["detect", *images, "--camera", str(out / "camera.json"), "--chessboard",
                "10x7", "--square", "27.5", "-o", str(out / "observations_detected.json")]) == 0
    for name in ("detected", "corner_files"):
        assert cli(["calibrate", str(out / f"observations_{name}.json"), "-o",
                    str(out / f"result_{name}.json")]) in (0, 3)  # 3: suspect, written
    assert cli(["report", str(out / "result_detected.json"),
                str(out / "observations_detected.json"), "-o", str(out / "report")]) == 0
    det = json.loads((out / "observations_detected.json").read_text())
    ref = json.loads((out / "observations_corner_files.json").read_text())
    diffs = np.concatenate([
        np.linalg.norm(np.array([i["observations"][k] for k in i["observations"]])
                       - np.array([r["observations"][k] for k in i["observations"]]), axis=1)
        for i, r in zip(det["images"], ref["images"], strict=True)])
    r_det = json.loads((out / "result_detected.json").read_text())
    r_ref = json.loads((out / "result_corner_files.json").read_text())
    ang = rotation_angle_deg(np.array(r_det["cam_from_base"]["rotation"]),
                             np.array(r_ref["cam_from_base"]["rotation"]))
    dt = np.array(r_det["cam_from_base"]["translation"]) - r_ref["cam_from_base"]["translation"]
    lines = [
        "# Takahashi et al. (CVPR 2012) from the images alone",
        "",
        f"Detected corners against the hand-checked corner files: mean {diffs.mean():.3f} px, "
        f"max {diffs.max():.3f} px over {diffs.size} corners.",
        "",
        "| | from the JPEGs (detect) | from the corner files |",
        "|---|---|---|",
        "| translation (mm) | " + ", ".join(f"{v:.2f}" for v in
                                              r_det["cam_from_base"]["translation"])
        + " | " + ", ".join(f"{v:.2f}" for v in r_ref["cam_from_base"]["translation"]) + " |",
        "| 3-sigma translation (mm) | " + ", ".join(f"{v:.2f}" for v in
                                                    r_det["sigma3"]["translation"])
        + " | " + ", ".join(f"{v:.2f}" for v in r_ref["sigma3"]["translation"]) + " |",
        "| 3-sigma rotation (deg) | " + ", ".join(f"{v:.3f}" for v in
                                                  r_det["sigma3"]["rotation_deg"])
        + " | " + ", ".join(f"{v:.3f}" for v in r_ref["sigma3"]["rotation_deg"]) + " |",
        f"| reprojection mean (px) | {r_det['reprojection_mean_px']:.3f} | "
        f"{r_ref['reprojection_mean_px']:.3f} |",
        f"| outliers | {len(r_det['outliers'])} | {len(r_ref['outliers'])} |",
        f"| verdict | {r_det['quality']} | {r_ref['quality']} |",
        "",
        f"The two calibrations differ by {ang:.3f} deg in rotation and by "
        f"[{', '.join(f'{v:.2f}' for v in dt)}] mm ({np.linalg.norm(dt):.2f} mm) in "
        "translation.",
        "",
        f"The detected observations use pixel_sigma \"auto\" (the `detect` default; estimated "
        f"{r_det['pixel_sigma_used']:.3f} px), the corner files 1.0 px. Both runs are suspect: "
        "`camera.txt` has no distortion and the images reject it (see below). "
        "[Report of the detected run](report/report.md).",
    ]
    lines += ["", "## Intrinsics from the mirror views", ""] + _intrinsics(out, images, data,
                                                                        r_ref)
    (out / "README.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def _compare(result: dict, ref: dict, given: list[float]) -> list[str]:
    cam = result["camera"]
    s3 = cam_s3 = result["camera_sigma3"]
    names = ["fx", "fy", "cx", "cy"]
    rows = [f"| {n} | {v:.1f} +- {e:.1f} | {g:.1f} | {abs(v - g) / max(e, 1e-12):.2f} |"
            for n, v, e, g in zip(names, cam["params"][:4], cam_s3[:4], given, strict=True)]
    ang = rotation_angle_deg(np.array(result["cam_from_base"]["rotation"]),
                             np.array(ref["cam_from_base"]["rotation"]))
    dt = np.array(result["cam_from_base"]["translation"]) - ref["cam_from_base"]["translation"]
    s3 = result["sigma3"]
    ratio = np.abs(dt) / np.array(s3["translation"])
    return [f"Verdict: {result['quality']}" + (
                f" ({'; '.join(result['quality_reasons'])})" if result["quality_reasons"]
                else "") + ".", "",
            "| parameter | refined (3-sigma) | camera.txt | difference / 3-sigma |",
            "|---|---|---|---|", *rows, "",
            f"Against the extrinsic from camera.txt (corner files): {ang:.3f} deg (3-sigma "
            f"{', '.join(f'{v:.2f}' for v in s3['rotation_deg'])} deg), translation "
            f"[{', '.join(f'{v:.2f}' for v in dt)}] mm, i.e. "
            f"[{', '.join(f'{v:.2f}' for v in ratio)}] of its 3-sigma "
            f"[{', '.join(f'{v:.1f}' for v in s3['translation'])}] mm; model "
            f"{cam['model']}, reprojection mean {result['reprojection_mean_px']:.3f} px.", ""]


def _intrinsics(out: Path, images: list[str], data: dict, ref: dict) -> list[str]:
    """detect without intrinsics (Zhang's start, refined by calibrate), and calibrate from
    a focal length 20 % too long with the intrinsics refined (SIMPLE_RADIAL)."""
    given = [data["camera"]["params"][i] for i in range(4)]
    assert cli(["detect", *images, "--chessboard", "10x7", "--square", "27.5", "-o",
                str(out / "observations_no_camera.json")]) == 0
    assert cli(["calibrate", str(out / "observations_no_camera.json"), "-o",
                str(out / "result_no_camera.json")]) in (0, 3)
    off = json.loads(json.dumps(data))
    f, _, cx, cy = given[0], given[1], given[2], given[3]
    off["camera"] = {"model": "SIMPLE_RADIAL", "width": data["camera"]["width"],
                     "height": data["camera"]["height"],
                     "params": [1.2 * 0.5 * (given[0] + given[1]), cx, cy, 0.0]}
    (out / "observations_focal_20.json").write_text(json.dumps(off, indent=1))
    assert cli(["calibrate", str(out / "observations_focal_20.json"), "-o",
                str(out / "result_focal_20.json"), "--refine-intrinsics"]) in (0, 3)
    del f
    no_cam = json.loads((out / "result_no_camera.json").read_text())
    f20 = json.loads((out / "result_focal_20.json").read_text())
    simple = [f20["camera"]["params"][0], f20["camera"]["params"][0],
              *f20["camera"]["params"][1:3]]
    f20["camera"]["params"] = simple
    s = f20["camera_sigma3"]
    f20["camera_sigma3"] = [s[0], s[0], s[1], s[2]]
    return (["From the JPEGs with no intrinsics (`detect` without `--camera`: Zhang's method "
             "on the mirrored board, then `calibrate` refines focal, principal point and "
             "distortion):", ""] + _compare(no_cam, ref, given)
            + ["From the corner files with the focal length 20 % too long (SIMPLE_RADIAL, "
               "`calibrate --refine-intrinsics`):", ""] + _compare(f20, ref, given))


if __name__ == "__main__":
    main()
