"""Reading the user's JSON files with one-line errors that say which file and where."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mirror_factors.errors import InputError, NotTextError


def read_text(path: str | Path) -> str:
    """The text of ``path`` (UTF-8, with or without a byte-order mark); ``InputError``
    naming it when it is missing, unreadable or not text."""
    path = Path(path)
    try:
        return path.read_text(encoding="utf-8-sig")  # a byte-order mark (Windows) is dropped
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise InputError(f"{path}: is a folder, not a file") from None
    except UnicodeDecodeError:
        raise NotTextError(f"{path}: not a text file (binary data: an image?)") from None
    except OSError as e:
        raise InputError(f"{path}: cannot read ({e.strerror or e})") from None


def read_json(path: str | Path) -> Any:
    """The parsed content of ``path``; ``InputError`` naming the file (and line:column of a
    syntax error) when it is missing, unreadable or not JSON."""
    return parse_json(read_text(path), str(path))


def _no_duplicates(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise _DuplicateKeyError(key)
        out[key] = value
    return out


class _DuplicateKeyError(ValueError):
    pass


def parse_json(text: str, source: str) -> Any:
    """``text`` decoded; an :class:`InputError` naming ``source`` for a syntax error (with
    line:column), a key given twice in one object, or nesting too deep to be a data file."""
    try:
        return json.loads(text, object_pairs_hook=_no_duplicates)
    except json.JSONDecodeError as e:
        raise InputError(f"{source}:{e.lineno}:{e.colno}: invalid JSON ({e.msg})") from None
    except _DuplicateKeyError as e:
        raise InputError(f"{source}: the key '{e}' appears twice in one object") from None
    except RecursionError:
        raise InputError(f"{source}: JSON nested too deeply") from None


def is_number(v: Any) -> bool:
    """A finite JSON number (not a boolean; not an integer beyond the float range either,
    which JSON allows: ``1000...0`` with 400 digits)."""
    if not isinstance(v, (int, float)) or isinstance(v, bool):
        return False
    try:
        return math.isfinite(v)
    except OverflowError:
        return False


def vector(v: Any, n: int, where: str) -> NDArray[np.float64]:
    """``v`` as ``n`` finite numbers, or an :class:`InputError` naming ``where``."""
    if not isinstance(v, list) or len(v) != n or not all(is_number(x) for x in v):
        raise InputError(f"{where}: expected {n} finite numbers, got {json.dumps(v)[:60]}")
    return np.array(v, dtype=float)
