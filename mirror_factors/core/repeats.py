"""Images that repeat a mirror pose (a still mirror in a video, the same photo twice).

Such images are not independent views: their pixels share the same noise, and counting them
would shrink the covariance as if there were more mirror poses. Two images repeat one pose
when they see the same points and their pixels differ by an RMS (over the points, of the
2D difference) of at most ``sigma / 2``: far closer than two independent measurements of
one pose come (their difference has a sigma of ``sqrt(2) sigma`` per axis, an RMS 2D
difference near ``2 sigma``; under ``sigma / 2`` for all of three points by chance: ~5e-4).
An RMS, not every pixel: the frames of a still mirror in a video jitter by a few hundredths
of a pixel, and with 70 corners one of them beyond a per-pixel bound was common (two of 45
still frames taken for new poses at 0.05 px jitter). Found in linear time by hashing each
image's mean pixel on a grid of that size (the mean moves no more than the RMS).
"""

from __future__ import annotations

import math
from collections import defaultdict

import numpy as np

from mirror_factors.core.observations import ObservationSet

AUTO_REPEAT_SIGMA = 0.5  # px: the repeat test's sigma where the pixel sigma is "auto"


def repeated_images(obs: ObservationSet, pixel_sigma: float) -> dict[int, int]:
    """Image index -> the index of the earlier image whose mirror pose it repeats."""
    tol = 0.5 * pixel_sigma
    cells: dict[tuple, list[int]] = defaultdict(list)
    sorted_pixels: dict[int, np.ndarray] = {}
    out: dict[int, int] = {}
    for j, img in enumerate(obs.images):
        if not len(img.point_ids):
            continue
        order = np.argsort(img.point_ids)
        ids = tuple(img.point_ids[i] for i in order)
        px = img.pixels[order]
        cu, cv = (int(math.floor(c / tol)) for c in px.mean(axis=0))
        match = None
        for du in (-1, 0, 1):
            for dv in (-1, 0, 1):
                for k in cells.get((ids, cu + du, cv + dv), ()):
                    if np.sqrt(np.mean(np.sum((sorted_pixels[k] - px) ** 2, axis=1))) <= tol:
                        match = k
                        break
                if match is not None:
                    break
            if match is not None:
                break
        if match is None:
            cells[(ids, cu, cv)].append(j)
            sorted_pixels[j] = px
        else:
            out[j] = out.get(match, match)
    return out
