"""Clicking the fiducials in the first frame, for ``detect --fiducials`` (needs a display).

``mirror-calib pick VIDEO --fiducials F.json -o F_clicked.json`` shows the first frame
(matplotlib) and asks for the point ids in order; left click places one,
right click takes the last back, Enter ends early (the remaining ids are left out). The
clicked pixels go to ``first_frame`` beside the file's ``points``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from numpy.typing import NDArray

from mirror_factors.errors import InputError

FloatArray = NDArray[np.float64]
_HEADLESS = {"agg", "pdf", "ps", "svg", "pgf", "cairo", "template"}


def interactive_pyplot():
    """``matplotlib.pyplot`` with a window backend, or a one-line error saying why not."""
    try:
        import matplotlib
        import matplotlib.pyplot as plt
    except ImportError:  # pragma: no cover - matplotlib is a dependency; a broken install
        raise InputError("pick needs matplotlib: pip install matplotlib") from None
    if matplotlib.get_backend().lower() in _HEADLESS:
        raise InputError("pick needs a display (matplotlib has no window backend here); "
                         "write the first_frame pixels by hand from any image viewer instead")
    return plt


def click_points(gray: NDArray[np.uint8], ids: Sequence[str],
                 ginput: Callable[..., list[tuple[float, float]]], show: Callable[[str], None]
                 ) -> dict[str, list[float]]:
    """Pixels clicked for ``ids`` in order: ``show(title)`` draws the prompt, ``ginput(n)``
    returns the clicks (matplotlib's ``ginput`` semantics: right click undoes)."""
    show("click, in this order: " + ", ".join(ids) + "  (right click: undo, Enter: done)")
    clicks = ginput(len(ids))
    out = {}
    h, w = gray.shape[:2]
    for pid, (u, v) in zip(ids, clicks, strict=False):
        if not (0 <= u < w and 0 <= v < h):
            raise InputError(f"click for '{pid}' at ({u:.1f}, {v:.1f}) is outside the image")
        out[pid] = [float(u), float(v)]
    if len(out) < 3:
        raise InputError(f"{len(out)} point(s) clicked; tracking needs at least 3")
    return out
