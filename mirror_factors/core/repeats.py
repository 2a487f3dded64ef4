"""Images that repeat a mirror pose (a still mirror in a video, the same photo twice).

Such images are not independent views: their pixels share the same noise, and counting them
would shrink the covariance as if there were more mirror poses. Two images repeat one pose
when they see the same points and every pixel of one lies within ``sigma / 2`` of the
other's: far closer than two independent measurements of one point come (their difference
has a sigma of ``sqrt(2) sigma``; all of three points that close by chance: ~5e-4 even for
the same mirror pose). Found in linear time by hashing each image's first pixel on a grid of
that size.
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
    out: dict[int, int] = {}
    for j, img in enumerate(obs.images):
        if not len(img.point_ids):
            continue
        order = np.argsort(img.point_ids)
        ids = tuple(img.point_ids[i] for i in order)
        px = img.pixels[order]
        cu, cv = (int(math.floor(c / tol)) for c in px[0])
        match = None
        for du in (-1, 0, 1):
            for dv in (-1, 0, 1):
                for k in cells.get((ids, cu + du, cv + dv), ()):
                    other = obs.images[k]
                    q = other.pixels[np.argsort(other.point_ids)]
                    if np.all(np.abs(q - px) <= tol):
                        match = k
                        break
                if match is not None:
                    break
            if match is not None:
                break
        if match is None:
            cells[(ids, cu, cv)].append(j)
        else:
            out[j] = out.get(match, match)
    return out
