"""The observation file: intrinsics, base-frame points, and the pixels of every image.

```json
{"camera": {"model": "OPENCV", "width": 1024, "height": 768, "params": [...]},
 "points": {"P1": [0, 0, 0], "U1": null},
 "pixel_sigma": 1.0,
 "images": [{"name": "frame_0001", "observations": {"P1": [u, v], "U1": [u, v]}}]}
```

``points`` are base-frame coordinates in any unit; ``null`` marks a point unknown in the base
frame. Pixels are raw (distorted) image coordinates. Every error names where it is. The
types themselves are in :mod:`mirror_factors.core.observations` (in memory, no file).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mirror_factors.core.cameras import Camera
from mirror_factors.core.observations import (
    INTRINSIC_GROUPS,
    PIXEL_SIGMA_RANGE,
    UNITS,
    ImageObservations,
    ObservationSet,
    checked_point,
    parse_symmetries,
)
from mirror_factors.errors import InputError
from mirror_factors.io.jsonio import is_number, read_json, vector
from mirror_factors.io.output import write_json_atomic

__all__ = ["UNITS", "ImageObservations", "ObservationSet", "load_observations",
           "parse_observations", "parse_points", "write_observations"]


def _known_keys(data: dict[str, Any], allowed: tuple[str, ...], where: str) -> None:
    """A misspelt key (``pixel_sgima``) is an error, not a silent default."""
    unknown = [k for k in data if k not in allowed]
    if unknown:
        raise InputError(f"{where}: unknown field '{unknown[0]}' (expected "
                         f"{', '.join(allowed)})")


def parse_points(data: Any, where: str) -> dict[str, NDArray[np.float64] | None]:
    """A ``points`` object: id -> base-frame [x, y, z], or null for a point to reconstruct."""
    if not isinstance(data, dict) or not data:
        raise InputError(f"{where}: expected a non-empty object of id -> [x, y, z]")
    return {pid: None if xyz is None else checked_point(vector(xyz, 3, f"{where}.{pid}"),
                                                        f"{where}.{pid}")
            for pid, xyz in data.items()}


def _well_formed_pixels(obs: dict[str, Any]) -> NDArray[np.float64] | None:
    """The pixels (n, 2) of one image's ``observations`` when each is two finite JSON
    numbers, else None. Plain comparisons and one array per image: the
    per-observation checks of :func:`vector` cost 3 us apiece (0.1 s at 10 000 images)."""
    uvs = list(obs.values())
    for uv in uvs:
        if type(uv) is not list or len(uv) != 2:
            return None
        u, v = uv
        # exact types (type(True) is bool); NaN fails the comparisons, huge integers pass
        # them and overflow below
        if (type(u) not in _JSON_NUMBERS or type(v) not in _JSON_NUMBERS
                or not (-math.inf < u < math.inf and -math.inf < v < math.inf)):
            return None  # the caller checks each value and names what is wrong
    try:
        return np.array(uvs, dtype=float).reshape(-1, 2)
    except OverflowError:  # an integer beyond the float range
        return None


_JSON_NUMBERS = (int, float)


def parse_observations(data: Any, source: str = "observations", consume: bool = False
                       ) -> ObservationSet:
    """Validate a decoded observation file; raises :class:`InputError` naming the place.
    ``consume``: empty ``data["images"]`` while reading it (less peak memory). The JSON
    types are checked here, the content (ids, names, ranges) by
    :meth:`~mirror_factors.core.observations.ObservationSet.from_arrays`."""
    if not isinstance(data, dict):
        raise InputError(f"{source}: the top level must be a JSON object")
    _known_keys(data, ("camera", "points", "pixel_sigma", "images", "refine_intrinsics",
                       "units", "symmetries"), source)
    for key in ("camera", "points", "images"):
        if key not in data:
            raise InputError(f"{source}: missing field '{key}'")
    camera = Camera.from_dict(data["camera"], where=f"{source}: camera")
    points = parse_points(data["points"], f"{source}: points")
    sigma = data.get("pixel_sigma", 1.0)
    if isinstance(sigma, str) and sigma.strip().lower() == "auto":  # "Auto", "AUTO" too
        sigma = None
    elif not is_number(sigma) or not PIXEL_SIGMA_RANGE[0] <= sigma <= PIXEL_SIGMA_RANGE[1]:
        raise InputError(f"{source}: pixel_sigma must be \"auto\" or a number of pixels in "
                         f"[1e-6, 1e4], got {json.dumps(sigma)[:40]}")
    if not isinstance(data["images"], list):
        raise InputError(f"{source}: images: expected a list")
    images: list[ImageObservations] = []
    decoded = data["images"]
    for j, img in enumerate(decoded):
        if consume:  # the decoded image is freed as its observations are built
            decoded[j] = None
        where = f"{source}: images[{j}]"
        if not isinstance(img, dict) or not isinstance(img.get("name"), str):
            raise InputError(f"{where}: expected an object with a string 'name'")
        name = img["name"]
        where = f"{source}: image '{name}'"
        _known_keys(img, ("name", "observations", "path"), where)
        obs = img.get("observations")
        if not isinstance(obs, dict):
            raise InputError(f"{where}: observations: expected an object of id -> [u, v]")
        pixels = _well_formed_pixels(obs)
        if pixels is None:  # something is wrong or unusual: each value checked, in order
            pixels = np.array([vector(uv, 2, f"{where}: observations.{pid}")
                               for pid, uv in obs.items()]).reshape(-1, 2)
        path = img.get("path")
        if path is not None and not isinstance(path, str):
            raise InputError(f"{where}: path must be a string")
        images.append(ImageObservations(name, list(obs), pixels, path))
    refine = data.get("refine_intrinsics", [])
    if not (isinstance(refine, list) and all(g in INTRINSIC_GROUPS for g in refine)):
        raise InputError(f"{source}: refine_intrinsics: expected a list of focal, principal, "
                         "distortion")
    units = data.get("units")
    if units is not None and not (isinstance(units, str) and units in UNITS):
        raise InputError(f"{source}: units must be one of {', '.join(UNITS)}, got "
                         f"{json.dumps(units)[:20]}")
    symmetries = parse_symmetries(data.get("symmetries", []), points, f"{source}: symmetries")
    try:
        return ObservationSet.from_arrays(camera, points, images,
                                          None if sigma is None else float(sigma), refine,
                                          units, symmetries)
    except InputError as e:  # its messages name the place within the file
        raise InputError(f"{source}: {e}") from None


def load_observations(path: str | Path) -> ObservationSet:
    """Read and validate an observation file."""
    return parse_observations(read_json(path), source=str(path), consume=True)


def write_observations(path: str | Path, obs: ObservationSet, force: bool = False) -> None:
    """Write ``obs`` as an observation file, atomically (nothing replaced without ``force``)."""
    write_json_atomic(path, obs.to_dict(), force=force)
