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
    """``path`` as a Path, after checking that it may be written: its folder exists and is
    writable; an existing regular file only with ``force`` (else
    :class:`OutputExistsError`); never a directory, device, FIFO or socket."""
    path = Path(path)
    if path.is_dir():
        raise InputError(f"{path} is a directory")
    if path.exists() or path.is_symlink():
        if not path.is_file():
            raise InputError(f"{path} exists and is not a regular file: not replaced")
        if not force:
            raise OutputExistsError(f"{path} exists")
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise InputError(f"{folder}: no such directory")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise InputError(f"{folder}: not writable")
    return path


def check_output_folder(folder: str | Path, names: list[str], force: bool) -> Path:
    """``folder`` as a Path, after checking that it can hold the outputs ``names``: it is a
    folder or does not exist yet (then its nearest existing parent must be writable: it is
    made when written); an existing file among ``names`` only with ``force``."""
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise InputError(f"{folder} exists and is not a directory (-o takes a folder)")
    if folder.is_dir():
        for name in names:
            check_output(folder / name, force)
        return folder
    parent = folder.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise InputError(f"{folder}: cannot be created ({parent} is not a directory)")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(f"{folder}: cannot be created ({parent} is not writable)")
    return folder


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_text_atomic(path: str | Path, text: str, force: bool = False) -> None:
    """Write ``text`` to ``path`` through a temporary file in the same folder: the file
    appears whole or not at all, with the permissions the user's umask gives. Without
    ``force`` an existing file is never replaced, even one created meanwhile by another
    process (the temporary file is hard-linked into place, which fails if ``path`` exists).
    """
    path = check_output(path, force)
    folder = path.parent if str(path.parent) else Path(".")
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=folder)
    except OSError as e:
        raise InputError(f"{folder}: cannot write ({e.strerror})") from None
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.chmod(tmp, 0o666 & ~_umask())
        if force:
            os.replace(tmp, path)
        else:
            try:
                os.link(tmp, path)
            except FileExistsError:
                raise OutputExistsError(f"{path} exists") from None
            except OSError:  # no hard links here (some network file systems)
                if path.exists():
                    raise OutputExistsError(f"{path} exists") from None
                os.replace(tmp, path)
    except OSError as e:
        raise InputError(f"{path}: cannot write ({e.strerror})") from None
    finally:
        Path(tmp).unlink(missing_ok=True)


def finite_json(obj: Any) -> Any:
    """NaN/inf are not JSON: write them as null."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: finite_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [finite_json(v) for v in obj]
    return obj


def write_json_atomic(path: str | Path, data: Any, force: bool = False) -> None:
    """Write ``data`` as JSON (NaN and inf as null) with :func:`write_text_atomic`."""
    write_text_atomic(path, json.dumps(finite_json(data), indent=2) + "\n", force=force)
