"""Writing the user's output files: never a partial file, never a silent overwrite."""

from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any

from mirror_factors.errors import InputError, OutputExistsError


def check_output(path: str | Path, force: bool) -> Path:
    """``path`` as a Path, after checking that it may be written: an existing file only with
    ``force`` (else :class:`OutputExistsError`), never a directory."""
    path = Path(path)
    if path.is_dir():
        raise InputError(f"{path} is a directory")
    if path.exists() and not force:
        raise OutputExistsError(f"{path} exists")
    return path


def _finite_json(obj: Any) -> Any:
    """NaN/inf are not JSON: write them as null."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite_json(v) for v in obj]
    return obj


def write_json_atomic(path: str | Path, data: Any, force: bool = False) -> None:
    """Write JSON to ``path`` via a temporary file in the same folder, then rename.

    Refuses to replace an existing file unless ``force``.
    """
    path = check_output(path, force)
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise InputError(f"{folder}: no such directory")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=folder)
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(_finite_json(data), f, indent=2)
            f.write("\n")
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
