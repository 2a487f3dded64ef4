"""The command line end to end: simulate, calibrate, demo, and every bad input."""

import json
import subprocess
import sys

import numpy as np
import pytest

from mirror_factors.apps.cli import main
from mirror_factors.core.geometry import rotation_angle_deg


def run(*args):
    return subprocess.run([sys.executable, "-m", "mirror_factors.apps.cli", *args],
                          capture_output=True, text=True)


def test_help_and_version():
    r = run("--version")
    assert r.returncode == 0 and "mirror-calib" in r.stdout
    assert run("--help").returncode == 0


def test_calibrate_imports_only_what_it_uses(tmp_path):
    obs, truth, res = tmp_path / "obs.json", tmp_path / "truth.json", tmp_path / "res.json"
    assert main(["simulate", "-o", str(obs), "--truth", str(truth), "--images", "20"]) == 0
    code = ("import sys; from mirror_factors.apps.cli import main; "
            f"code = main(['calibrate', {str(obs)!r}, '-o', {str(res)!r}]); "
            "print(code, ' '.join(sorted(sys.modules)))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    status, *loaded = r.stdout.split("\n")[-2].split()
    assert status == "0", r.stderr
    # start-up cost with nothing in return: scipy (its k-means), plots, progress bars off a
    # terminal, numpy.ma (np.median's NaN check), importlib.metadata (versions)
    unused = ("scipy", "matplotlib", "tqdm", "numpy.ma", "importlib.metadata", "plotly",
              "rosbags", "playwright")
    assert not [m for m in loaded if m.split(".")[0] in unused or m in unused]


def test_simulate_then_calibrate_with_outliers(tmp_path):
    obs, truth, res = tmp_path / "obs.json", tmp_path / "truth.json", tmp_path / "res.json"
    assert main(["simulate", "-o", str(obs), "--truth", str(truth), "--images", "60",
                 "--outliers", "0.03", "--seed", "3"]) == 0
    assert main(["calibrate", str(obs), "-o", str(res)]) == 0
    r, t = json.loads(res.read_text()), json.loads(truth.read_text())
    R = np.array(r["cam_from_base"]["rotation"])
    assert rotation_angle_deg(R, np.array(t["cam_from_base"]["rotation"])) < 1.0
    dt = np.array(r["cam_from_base"]["translation"]) - t["cam_from_base"]["translation"]
    assert np.linalg.norm(dt) < 0.02
    found = {tuple(o) for o in r["outliers"]}
    planted = {tuple(o) for o in t["outliers"]}
    assert planted <= found  # every gross outlier is caught
    assert len(found - planted) <= 2  # false alarms at 99.9 % are rare
    assert r["reprojection_rms_px"] < 1.5
    assert len(r["mirrors"]) == 60 and r["mirrors"][0]["distance"] > 0
    assert np.array(r["covariance"]).shape == (6, 6)
    assert "urdf_origin" in r["transforms"]


def test_init_only(tmp_path):
    obs, truth, res = tmp_path / "obs.json", tmp_path / "truth.json", tmp_path / "res.json"
    main(["simulate", "-o", str(obs), "--truth", str(truth), "--images", "20"])
    assert main(["calibrate", str(obs), "-o", str(res), "--init-only"]) == 0
    r = json.loads(res.read_text())
    assert r["initial"] == r["cam_from_base"] and r["iterations"] == 0


def test_demo_on_real_data(tmp_path):
    assert main(["demo", "-o", str(tmp_path / "demo")]) == 0
    r70 = json.loads((tmp_path / "demo" / "result_70.json").read_text())
    r3 = json.loads((tmp_path / "demo" / "result_3.json").read_text())
    # The reference MLE of Takahashi et al. reaches 0.640 px (70 points) and 0.694 px (3).
    assert r70["reprojection_mean_px"] <= 0.6405
    assert r3["reprojection_mean_px"] <= 0.6945
    assert main(["demo", "-o", str(tmp_path / "demo")]) == 2  # no silent overwrite


GOOD = {
    "camera": {"model": "PINHOLE", "width": 640, "height": 480, "params": [500, 500, 320, 240]},
    "points": {"P1": [0, 0, 0], "P2": [0.2, 0, 0], "P3": [0, 0.2, 0]},
    "pixel_sigma": 1.0,
    "images": [{"name": "a", "observations": {"P1": [1, 2], "P2": [3, 4], "P3": [5, 6]}}],
}


def _bad(**change):
    d = json.loads(json.dumps(GOOD))
    for k, v in change.items():
        d[k] = v
    return d


@pytest.mark.parametrize("content, message", [
    ("{not json", "invalid JSON"),
    (json.dumps(_bad(camera={"model": "XYZ", "width": 1, "height": 1, "params": []})),
     "not supported"),
    (json.dumps(_bad(points={"P1": [0, 0]})), "points.P1"),
    (json.dumps(_bad(pixel_sigma=-1)), "pixel_sigma"),
    (json.dumps(_bad(images=[{"name": "a", "observations": {"Q": [1, 2]}}])),
     "unknown point id 'Q'"),
    (json.dumps(_bad(images=[{"name": "a", "observations": {"P1": [float("nan"), 2]}}])),
     "observations.P1"),
    (json.dumps(_bad(images=[])), "empty"),
    (json.dumps(GOOD), "at least 3 usable images"),
    # found by the fuzz suite (benchmarks/fuzz_long.py --examples 1000)
    (json.dumps(_bad(units=[])), "units must be one of"),
    (json.dumps(_bad(points={"P\n1": [0, 0]})), "points.P\\x0a1"),
    ('{"camera": 1, "camera": 2}', "appears twice"),
    (json.dumps(_bad(pixel_sgima=1.0)), "unknown field 'pixel_sgima'"),
    ("[" * 100000, "nested too deeply"),
])
def test_bad_input_is_one_line_exit_2_no_output(tmp_path, content, message):
    obs, res = tmp_path / "obs.json", tmp_path / "res.json"
    obs.write_text(content)
    r = run("calibrate", str(obs), "-o", str(res))
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], r.stderr
    assert "Traceback" not in r.stderr
    assert not res.exists() and not list(tmp_path.glob(".res.json*"))


def test_existing_result_is_not_overwritten(tmp_path):
    obs, truth, res = tmp_path / "obs.json", tmp_path / "truth.json", tmp_path / "res.json"
    main(["simulate", "-o", str(obs), "--truth", str(truth), "--images", "10"])
    res.write_text("precious")
    r = run("calibrate", str(obs), "-o", str(res))
    assert r.returncode == 2 and "--force" in r.stderr and res.read_text() == "precious"
    r = run("simulate", "-o", str(obs), "--truth", str(truth))
    assert r.returncode == 2
    assert run("calibrate", str(obs), "-o", str(obs), "--force").returncode == 2
    assert run("calibrate").returncode == 2


@pytest.mark.skipif(sys.platform == "win32", reason="pseudo-terminals are POSIX")
def test_calibrate_shows_progress_on_a_terminal_and_nothing_off_one(tmp_path):
    """Stages and LM iterations with their cost on a terminal (stderr a pty); silent when
    stderr is a pipe."""
    import os
    import pty

    obs, res = tmp_path / "obs.json", tmp_path / "res.json"
    assert run("simulate", "-o", str(obs), "--truth", str(tmp_path / "truth.json"),
               "--images", "300").returncode == 0
    cmd = [sys.executable, "-m", "mirror_factors.apps.cli", "calibrate", str(obs), "-o",
           str(res)]
    master, slave = pty.openpty()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=slave)
    os.close(slave)
    chunks = []
    while True:
        try:
            data = os.read(master, 4096)
        except OSError:  # the child closed the terminal
            break
        if not data:
            break
        chunks.append(data)
    os.close(master)
    assert proc.wait(timeout=120) == 0
    shown = b"".join(chunks).decode(errors="replace")
    assert "analytical solution (300 images)" in shown
    assert "robust stage: iteration 1, cost" in shown
    res.unlink()
    quiet = run("calibrate", str(obs), "-o", str(res))
    assert quiet.returncode == 0 and "iteration" not in quiet.stderr
