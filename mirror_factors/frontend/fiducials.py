"""The fiducials file of ``detect --fiducials``: base points and how to find them.

```json
{"points": {"F1": [x, y, z], "F2": null, ...},
 "first_frame": {"F1": [u, v], ...}}                              # clicked or read off
{"points": {...}, "aruco": {"dictionary": "DICT_4X4_50", "markers": {"F1": 3, ...}}}
```
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mirror_factors.calibration.observations import parse_points
from mirror_factors.errors import InputError
from mirror_factors.io.jsonio import read_json, vector


@dataclass(frozen=True)
class Fiducials:
    """``points`` (id -> [x, y, z] or None), and either ``first_frame`` (id -> pixel (2,))
    or ``aruco`` (dictionary name, id -> marker id)."""

    points: dict[str, list[float] | None]
    first_frame: dict[str, NDArray[np.float64]]
    aruco: tuple[str, dict[str, int]] | None = None


def parse_fiducials(data: Any, source: str, min_points: int = 3) -> Fiducials:
    """Validate a decoded fiducials file; :class:`InputError` naming the place."""
    usage = (f"{source}: expected {{'points': {{id: [x, y, z] | null}}, and 'first_frame': "
             "{id: [u, v]} or 'aruco': {'dictionary': name, 'markers': {id: marker id}}}")
    if not isinstance(data, dict) or "points" not in data:
        raise InputError(usage)
    parsed = parse_points(data["points"], f"{source}: points")
    points = {k: None if v is None else v.tolist() for k, v in parsed.items()}
    if isinstance(data.get("aruco"), dict):
        spec = data["aruco"]
        markers = spec.get("markers")
        if not isinstance(markers, dict) or not isinstance(spec.get("dictionary"), str):
            raise InputError(usage)
        for k, mid in markers.items():
            if k not in points:
                raise InputError(f"{source}: aruco.markers names unknown point id '{k}'")
            if not isinstance(mid, int) or isinstance(mid, bool) or mid < 0:
                raise InputError(f"{source}: aruco.markers.{k}: expected a marker id >= 0")
        if len(markers) < min_points:
            raise InputError(f"{source}: aruco.markers needs at least {min_points} points")
        return Fiducials(points, {}, (spec["dictionary"], dict(markers)))
    if not isinstance(data.get("first_frame"), dict):
        raise InputError(usage)
    first = {}
    for k, uv in data["first_frame"].items():
        if k not in points:
            raise InputError(f"{source}: first_frame names unknown point id '{k}'")
        first[k] = vector(uv, 2, f"{source}: first_frame.{k}")
    if len(first) < min_points:
        raise InputError(f"{source}: first_frame needs at least {min_points} points")
    return Fiducials(points, first)


def read_fiducials(path: str | Path) -> Fiducials:
    """Read and validate a fiducials file."""
    return parse_fiducials(read_json(path), str(path))


def read_fiducial_points(path: str | Path, min_points: int = 3) -> dict[str, Any]:
    """A fiducials file whose clicks are still to be made (``pick``): its decoded content,
    checked to hold ``points`` with at least ``min_points`` of them."""
    data = read_json(path)
    if not isinstance(data, dict) or len(
            parse_points(data.get("points"), f"{path}: points")) < min_points:
        raise InputError(f"{path}: expected {{'points': {{id: [x, y, z] | null}}}} with at "
                         f"least {min_points} points")
    return data
