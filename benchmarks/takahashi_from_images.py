"""The real data set from its five JPEGs alone: detect, calibrate, report, and compare.

    python benchmarks/takahashi_from_images.py [--out docs/takahashi2012]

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
    p = argparse.ArgumentParser()
    p.add_argument("--out", default="docs/takahashi2012")
    a = p.parse_args()
    out = Path(a.out)
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    data = takahashi2012(70)
    (out / "camera.json").write_text(json.dumps({"camera": data["camera"]}, indent=1))
    (out / "observations_corner_files.json").write_text(json.dumps(data, indent=1))
    images = [str(takahashi2012_dir() / f"input{k}.jpg") for k in range(1, 6)]
    assert cli(["detect", *images, "--camera", str(out / "camera.json"), "--chessboard",
                "10x7", "--square", "27.5", "-o", str(out / "observations_detected.json")]) == 0
    for name in ("detected", "corner_files"):
        assert cli(["calibrate", str(out / f"observations_{name}.json"), "-o",
                    str(out / f"result_{name}.json")]) == 0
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
        "",
        f"The two calibrations differ by {ang:.3f} deg in rotation and by "
        f"[{', '.join(f'{v:.2f}' for v in dt)}] mm ({np.linalg.norm(dt):.2f} mm) in "
        "translation.",
        "",
        "The detected observations use pixel_sigma 0.5 px (the `detect` default); the corner "
        "files 1.0 px. [Report of the detected run](report/report.md).",
    ]
    (out / "README.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
