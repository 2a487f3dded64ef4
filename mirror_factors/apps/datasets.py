"""Bundled real data: Takahashi, Nobuhara and Matsuyama (CVPR 2012), BSD licence.

A chessboard shown on a display, seen by a camera only through a planar mirror in 5 poses.
Base frame: the chessboard (mm, z = 0), 10 x 7 corners in row-major order, ids ``P1..P70``.
The 3-point subset uses the same ids (``P1``, ``P10``, ``P61``). Intrinsics: ``camera.txt``
(no distortion), images 1600 x 1200.
"""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path
from typing import Any

import numpy as np

TAKAHASHI_IMAGES = 5
TAKAHASHI_SIZE = (1600, 1200)


def takahashi2012_dir() -> Path:
    return Path(str(files("mirror_factors.data") / "takahashi2012"))


def _matrix(path: Path, sep: str | None = None) -> np.ndarray:
    rows = [line.replace(",", " ").split() if sep else line.split()
            for line in path.read_text().splitlines() if line.strip()]
    return np.array(rows, dtype=float)


def takahashi2012(points: int = 70, root: Path | None = None) -> dict[str, Any]:
    """The data set as an observation file (dict), with all 70 points or the 3-point subset."""
    if points not in (3, 70):
        raise ValueError("the Takahashi data set has a 70-point and a 3-point version")
    root = takahashi2012_dir() if root is None else Path(root)
    K = _matrix(root / "camera.txt", sep=",")
    model = _matrix(root / "model.txt")
    ids = [f"P{i + 1}" for i in range(len(model))]
    suffix = "" if points == 70 else "_3p"
    if points == 3:
        subset = _matrix(root / "model_3p.txt")
        idx = [int(np.argmin(np.linalg.norm(model - p, axis=1))) for p in subset]
        ids = [ids[i] for i in idx]
        model = model[idx]
    images = []
    for k in range(1, TAKAHASHI_IMAGES + 1):
        px = _matrix(root / f"input{k}{suffix}.txt")
        images.append({"name": f"input{k}",
                       "observations": {pid: uv.tolist() for pid, uv in zip(ids, px,
                                                                            strict=True)}})
    w, h = TAKAHASHI_SIZE
    return {
        "camera": {"model": "PINHOLE", "width": w, "height": h,
                   "params": [K[0, 0], K[1, 1], K[0, 2], K[1, 2]]},
        "points": {pid: p.tolist() for pid, p in zip(ids, model, strict=True)},
        "pixel_sigma": 1.0,
        "units": "mm",
        "images": images,
    }
