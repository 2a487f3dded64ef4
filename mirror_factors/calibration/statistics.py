"""The statistics of the calibration's tests, in one place: chi-square tails and quantiles,
the outlier gate (a Student-t and uniform mixture fitted to the residual norms, 99.9 %), and
the robust pixel sigma from the median residual norm.

The robust stage (``_robust``) and the verdict (:mod:`~mirror_factors.calibration.quality`)
both use these; nothing here knows the problem's structure.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from initializers.reflected_pnp import RAYLEIGH_MEDIAN  # median of |r| / sigma, 2-d Gaussian

FloatArray = NDArray[np.float64]
CHI2_TAIL_Z = 3.719  # standard normal quantile of 1 - 1e-4 (Wilson-Hilferty, large dof)
VERDICT_TAIL = 1e-4  # the verdict's tests: a good calibration fails one 1 time in 10 000
OUTLIER_TAIL = 1e-3  # the per-observation outlier test: 99.9 %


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


STUDENT_DOFS = (1.5, 2.0, 3.0, 4.0, 6.0, 10.0, 30.0, math.inf)  # the inliers' t, searched
GROSS_FRACTION_MIN = 1e-3  # the mixture's gross-error weight is kept within [1e-3, 0.5]
GROSS_FRACTION_MAX = 0.5


@dataclass(frozen=True)
class OutlierGate:
    """The outlier test's threshold on a residual norm, and the fit it came from.

    The residual norms (scaled by the degrees-of-freedom correction, as
    :func:`sigma_from_norms`) are fitted by a two-component mixture: inliers an isotropic
    2-d Student t of scale ``scale`` (px) and ``dof`` (``inf``: Gaussian), gross errors
    uniform over the image, their weight ``gross_fraction``. ``gate`` (px, compared with a
    residual norm) is the smaller of the fitted inlier distribution's 99.9 % quantile
    (``quantile``) and the norm at which a gross error becomes the likelier explanation
    (``crossover``); ``fallback`` True: too few norms for the fit, the 99.9 % chi-square
    gate at the sigma given."""

    gate: float
    dof: float
    scale: float
    gross_fraction: float
    quantile: float
    crossover: float
    fallback: bool = False

    def to_dict(self) -> dict[str, float | bool | None]:
        """The record as plain numbers (``dof`` None for a Gaussian: JSON has no inf)."""
        return {"gate_px": self.gate, "dof": None if math.isinf(self.dof) else self.dof,
                "scale_px": self.scale, "gross_fraction": self.gross_fraction,
                "quantile_px": self.quantile, "crossover_px": self.crossover,
                "fallback": self.fallback}


def chi2_gate(sigma: float) -> OutlierGate:
    """The 99.9 % chi-square gate (2 dof) at a per-axis ``sigma``: a Gaussian's quantile."""
    g = math.sqrt(CHI2_2DOF_999) * sigma
    return OutlierGate(g, math.inf, sigma, 0.0, g, math.inf, fallback=True)


def _log_t2(r2: FloatArray, s2: float, dof: float) -> FloatArray:
    """Log density of an isotropic 2-d Student t (scale^2 ``s2``) at squared norms ``r2``."""
    if math.isinf(dof):
        return -math.log(2.0 * math.pi * s2) - 0.5 * r2 / s2
    return -math.log(2.0 * math.pi * s2) - 0.5 * (dof + 2.0) * np.log1p(r2 / (dof * s2))


def _t2_quantile(scale: float, dof: float, tail: float = OUTLIER_TAIL) -> float:
    """The norm an isotropic 2-d Student t exceeds with probability ``tail``."""
    if math.isinf(dof):
        return scale * math.sqrt(-2.0 * math.log(tail))
    return scale * math.sqrt(dof * (tail ** (-2.0 / dof) - 1.0))


def _fit_mixture(r2: FloatArray, s0: float, log_uniform: float, dof: float,
                 iterations: int = 40) -> tuple[float, float, float]:
    """EM for one Student dof: (log-likelihood, scale^2, gross fraction)."""
    s2, pi = s0 * s0, 0.01
    for _ in range(iterations):
        li = _log_t2(r2, s2, dof) + math.log(1.0 - pi)
        z = 1.0 / (1.0 + np.exp(np.clip(li - log_uniform - math.log(pi), -700, 700)))
        w = 1.0 - z  # the posterior of an inlier
        u = 1.0 if math.isinf(dof) else (dof + 2.0) / (dof + r2 / s2)
        new = float(np.sum(w * u * r2) / (2.0 * max(float(np.sum(w)), 1e-300)))
        pi = float(np.clip(np.mean(z), GROSS_FRACTION_MIN, GROSS_FRACTION_MAX))
        done = abs(new / s2 - 1.0) < 1e-8
        s2 = max(new, 1e-30)
        if done:
            break
    ll = float(np.sum(np.logaddexp(_log_t2(r2, s2, dof) + math.log(1.0 - pi),
                                   log_uniform + math.log(pi))))
    return ll, s2, pi


def mixture_gate(norms: FloatArray, parameters: int, sigma: float, area: float
                 ) -> OutlierGate:
    """The outlier gate from residual norms (n,) of 2-d observations of a fit taking
    ``parameters``: the mixture of :class:`OutlierGate` fitted by EM for each dof of
    :data:`STUDENT_DOFS` (started at ``sigma``, px), the most likely kept; gross errors
    uniform over ``area`` (px^2, the image). Real corner errors are heavier-tailed than a
    Gaussian: a chi-square gate at a median-based sigma cuts that tail, where this one
    flags what the inliers' own distribution does not explain. With fewer than 10 norms or
    no degrees of freedom left, the chi-square gate at ``sigma``."""
    norms = np.asarray(norms, dtype=float)
    norms = norms[np.isfinite(norms)]
    dof = 2 * len(norms) - parameters
    if len(norms) < 10 or dof <= 0 or not sigma > 0 or not area > 0:
        return chi2_gate(sigma)
    r2 = (norms * math.sqrt(2 * len(norms) / dof)) ** 2
    log_uniform = -math.log(area)
    best = max(((*_fit_mixture(r2, sigma, log_uniform, nu), nu) for nu in STUDENT_DOFS),
               key=lambda f: f[0])
    _, s2, pi, nu = best
    s = math.sqrt(s2)
    # the posterior of a gross error is 1/2 where the inlier density equals the uniform's
    c = log_uniform + math.log(pi / (1.0 - pi)) + math.log(2.0 * math.pi * s2)
    g2 = -2.0 * c * s2 if math.isinf(nu) else nu * s2 * (math.exp(-2.0 * c / (nu + 2.0)) - 1.0)
    crossover = math.sqrt(max(g2, 0.0))
    quantile = _t2_quantile(s, nu)
    gate = min(quantile, crossover) if crossover > 0 else quantile
    return OutlierGate(gate, nu, s, pi, quantile, crossover)
