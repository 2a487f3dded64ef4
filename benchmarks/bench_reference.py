"""Side by side in one run: the public reference bundle adjustment and `mirror-calib calibrate`.

    git clone https://github.com/AbdirayimovS/takahashi2012cvpr /tmp/takahashi2012cvpr
    pip install scipy                      # the reference's own dependency (not ours)
    python benchmarks/bench_reference.py --reference /tmp/takahashi2012cvpr/python

The reference is the Python port of Takahashi, Nobuhara and Matsuyama's code (``tnm.py``:
``tnm_ba``, SciPy ``least_squares`` over rotation, translation and every mirror's normal
and distance). It is imported from the given folder, never copied into this project.

On the same simulated data (``mirror-calib simulate``: N images of 3 points, 1 px noise):
- the reference BA alone, started from the true pose and mirrors, timed inside its process
  (its imports excluded, which favours it);
- ``mirror-calib calibrate`` end to end, from no initial guess, as a fresh process (start-up,
  load, initializer, robust and maximum-likelihood refinement, covariance, self-check,
  write);
- the bare import floor of any such process (``import gtsam, numpy, cv2, pycolmap``).
Each is the median of ``--repeats`` runs; the errors against the truth show both solve the
same problem. Child processes get Python's bytecode cache (``PYTHONDONTWRITEBYTECODE`` is
dropped for them), as an installed package has.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

_REFERENCE_RUN = r"""
import json, sys, time
import numpy as np
sys.path.insert(0, sys.argv[1])
from tnm import tnm_ba
d = json.load(open(sys.argv[2]))
args = [np.array(d[k], dtype=float) for k in ("Xp", "q", "K", "R", "T", "n", "d")]
t = time.perf_counter()
R, T, n, dd, rep = tnm_ba(*args)
print(json.dumps({"seconds": time.perf_counter() - t, "R": R.tolist(), "T": T.tolist(),
                  "rep": rep}))
"""


def _wall(cmd: list[str], env: dict[str, str]) -> float:
    t = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True, env=env)
    return time.perf_counter() - t


def _rotation_error_deg(Ra: np.ndarray, Rb: np.ndarray) -> float:
    c = (np.trace(Ra @ Rb.T) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def _reference_inputs(obs: dict, truth: dict) -> dict:
    """The reference's inputs: ``Xp`` (N, 3), ``q`` (M, N, 2), ``K``, and the truth as its
    start: ``R``, ``T``, mirrors ``n`` (M, 3) facing the camera and ``d`` (its plane
    ``n.x + d = 0``, the same plane as this project's ``n'.x = d`` with ``n' = -n``)."""
    ids = list(obs["points"])
    Xp = [obs["points"][k] for k in ids]
    q = [[img["observations"][k] for k in ids] for img in obs["images"]]
    model, params = obs["camera"]["model"], obs["camera"]["params"]
    if model not in ("SIMPLE_PINHOLE", "PINHOLE"):
        raise SystemExit(f"the reference takes a pinhole K; the simulated camera is {model}")
    fx, fy, cx, cy = (params[0], *params) if model == "SIMPLE_PINHOLE" else params
    K = [[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]]
    pose = truth["cam_from_base"]
    n = -np.array([m["normal"] for m in truth["mirrors"]])
    d = np.array([m["distance"] for m in truth["mirrors"]])
    return {"Xp": Xp, "q": q, "K": K, "R": pose["rotation"],
            "T": pose["translation"], "n": n.tolist(), "d": d.tolist()}


def main() -> None:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--reference", type=Path, required=True,
                   help="the folder holding the reference's tnm.py")
    p.add_argument("--images", type=int, nargs="+", default=[200])
    p.add_argument("--repeats", type=int, default=3)
    a = p.parse_args()
    if not (a.reference / "tnm.py").is_file():
        p.error(f"{a.reference}: no tnm.py (clone the reference, see the module docstring)")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    cli = [sys.executable, "-m", "mirror_factors.apps.cli"]
    floor_cmd = [sys.executable, "-c", "import gtsam, numpy, cv2, pycolmap"]
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        script = d / "reference_run.py"
        script.write_text(_REFERENCE_RUN)
        for N in a.images:
            obs_p, truth_p, res_p, ref_p = (d / f"{x}_{N}.json" for x in "otrq")
            subprocess.run(cli + ["simulate", "-o", str(obs_p), "--truth", str(truth_p),
                                  "--images", str(N)], check=True, capture_output=True,
                           env=env)
            obs, truth = json.loads(obs_p.read_text()), json.loads(truth_p.read_text())
            ref_p.write_text(json.dumps(_reference_inputs(obs, truth)))
            R_true = np.array(truth["cam_from_base"]["rotation"])
            t_true = np.array(truth["cam_from_base"]["translation"])
            ours, floors, refs = [], [], []
            for _ in range(a.repeats):
                res_p.unlink(missing_ok=True)
                ours.append(_wall(cli + ["calibrate", str(obs_p), "-o", str(res_p)], env))
                floors.append(_wall(floor_cmd, env))
                out = subprocess.run([sys.executable, str(script), str(a.reference),
                                      str(ref_p)], check=True, capture_output=True, text=True,
                                     env=env)
                ref = json.loads(out.stdout.strip().splitlines()[-1])
                refs.append(ref["seconds"])
            res = json.loads(res_p.read_text())["cam_from_base"]
            t_ours, t_floor, t_ref = (float(np.median(x)) for x in (ours, floors, refs))
            print(f"{N} images x 3 points ({a.repeats} runs, medians):")
            print(f"  reference BA (tnm_ba, from the truth)  {t_ref:7.2f} s   rotation error "
                  f"{_rotation_error_deg(np.array(ref['R']), R_true):.4f} deg, translation "
                  f"error {np.linalg.norm(np.array(ref['T']).ravel() - t_true):.3g}")
            print(f"  mirror-calib calibrate, whole command  {t_ours:7.2f} s   rotation error "
                  f"{_rotation_error_deg(np.array(res['rotation']), R_true):.4f} deg, "
                  f"translation error "
                  f"{np.linalg.norm(np.array(res['translation']) - t_true):.3g}")
            print(f"  bare import floor                      {t_floor:7.2f} s")
            print(f"  speed-up {t_ref / t_ours:5.1f}x; above the floor {t_ours - t_floor:.2f} s")


if __name__ == "__main__":
    main()
