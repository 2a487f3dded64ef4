"""Reading the user's JSON files with one-line errors that say which file and where."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from mirror_factors.errors import InputError


def read_json(path: str | Path) -> Any:
    """The parsed content of ``path``; ``InputError`` naming the file (and line:column of a
    syntax error) when it is missing, unreadable or not JSON."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"{path}: cannot read ({e})") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise InputError(f"{path}:{e.lineno}:{e.colno}: invalid JSON ({e.msg})") from None
