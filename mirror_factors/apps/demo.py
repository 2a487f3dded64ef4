"""The demo: the bundled real data set (:mod:`~mirror_factors.apps.datasets`) calibrated with
all 70 chessboard corners and with 3 of them, every input and result written to a folder."""

from __future__ import annotations

from pathlib import Path

from mirror_factors.apps.datasets import takahashi2012
from mirror_factors.calibration.observations import parse_observations
from mirror_factors.calibration.pipeline import calibrate
from mirror_factors.calibration.results import result_dict, summary
from mirror_factors.errors import InputError
from mirror_factors.io.output import check_output, write_json_atomic, write_text_atomic

DEMO_FILES = ("observations_70.json", "result_70.json", "observations_3.json",
              "result_3.json", "summary.txt")


def run_demo(root: Path, robust: str = "auto", seed: int = 0, force: bool = False) -> str:
    """Calibrate the bundled data (70 and 3 points per image) into the folder ``root``
    (created; no file in it replaced without ``force``); returns the summary text, which is
    also written to ``root/summary.txt``."""
    root = Path(root)
    if root.exists() and not root.is_dir():
        raise InputError(f"{root} exists and is not a directory")
    try:
        root.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(f"{root}: cannot create ({e.strerror})") from None
    for name in DEMO_FILES:
        check_output(root / name, force)
    text = ["Takahashi, Nobuhara, Matsuyama (CVPR 2012): chessboard through a mirror, "
            "5 mirror poses, units mm"]
    for n in (70, 3):
        data = takahashi2012(n)
        obs = parse_observations(data, source=f"takahashi2012 ({n} points)")
        result = calibrate(obs, robust=robust, seed=seed)
        write_json_atomic(root / f"observations_{n}.json", data, force=True)
        write_json_atomic(root / f"result_{n}.json", result_dict(result), force=True)
        text += ["", f"== {n} points per image ==", summary(result)]
    joined = "\n".join(text)
    write_text_atomic(root / "summary.txt", joined + "\n", force=True)
    return joined
