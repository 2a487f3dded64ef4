"""The statistics of the calibration's tests, in one place: chi-square tails and quantiles,
the outlier gates (99.9 %), and the robust pixel sigma from the median residual norm.

The robust stage (``_robust``) and the verdict (:mod:`~mirror_factors.calibration.quality`)
both use these; nothing here knows the problem's structure.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
CHI2_TAIL_Z = 3.719  # standard normal quantile of 1 - 1e-4 (Wilson-Hilferty, large dof)
VERDICT_TAIL = 1e-4  # the verdict's tests: a good calibration fails one 1 time in 10 000
OUTLIER_TAIL = 1e-3  # the per-observation outlier test: 99.9 %
RAYLEIGH_MEDIAN = math.sqrt(2.0 * math.log(2.0))  # median of |r| / sigma, 2-d Gaussian


def chi2_survival(x: float, dof: int) -> float:
    """P(chi-square(dof) > x), in closed form (Poisson sums; erfc for odd dof)."""
    h = 0.5 * x
    if dof % 2 == 0:
        term, total = 1.0, 1.0
        for i in range(1, dof // 2):
            term *= h / i
            total += term
        return math.exp(-h) * total
    total = math.erfc(math.sqrt(h))
    term = math.sqrt(h) / math.gamma(1.5)
    for i in range(1, (dof - 1) // 2 + 1):
        if i > 1:
            term *= h / (i - 0.5)
        total += math.exp(-h) * term
    return total


def chi2_upper(dof: int, tail: float = VERDICT_TAIL) -> float:
    """The ``1 - tail`` quantile of chi-square(dof): exact (bisection) up to 200 dof, the
    Wilson-Hilferty approximation beyond (within 0.1 % there; at the verdict's tail only)."""
    if dof > 200:
        k = 2.0 / (9.0 * dof)
        return dof * (1.0 - k + CHI2_TAIL_Z * math.sqrt(k)) ** 3
    lo, hi = 0.0, 10.0 * dof + 100.0
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if chi2_survival(mid, dof) > tail else (lo, mid)
    return 0.5 * (lo + hi)


CHI2_2DOF_999 = chi2_upper(2, OUTLIER_TAIL)  # one observation (2 residuals): 13.8155
CHI2_1DOF_999 = chi2_upper(1, OUTLIER_TAIL)  # one residual degree of freedom: 10.8276


def median(x: FloatArray) -> float:
    """The median of the finite values ``x`` (any shape); NaN if there are none.

    ``np.median`` would load ``numpy.ma`` for its NaN check: 8 ms of every calibration's
    start-up, for one statistic."""
    x = np.asarray(x, dtype=float).ravel()
    x = x[np.isfinite(x)]
    if not len(x):
        return float("nan")
    k = len(x) // 2
    if len(x) % 2:
        return float(np.partition(x, k)[k])
    part = np.partition(x, (k - 1, k))
    return float(0.5 * (part[k - 1] + part[k]))


def sigma_from_norms(norms: FloatArray, parameters: int) -> float | None:
    """Per-axis pixel sigma from the median of residual norms (n,) of 2-d observations
    (robust to up to half of them being outliers), corrected for the ``parameters`` the fit
    takes; None with fewer than 10 norms or no degrees of freedom left."""
    dof = 2 * len(norms) - parameters
    if len(norms) < 10 or dof <= 0:
        return None
    return float(median(norms) / RAYLEIGH_MEDIAN * math.sqrt(2 * len(norms) / dof))
