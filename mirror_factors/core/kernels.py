"""Per-point robust kernels on pixel errors, and the factors' residual post-processing."""

from __future__ import annotations

import gtsam
import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
Kernel = gtsam.noiseModel.mEstimator.Base


class VectorKernel:
    """A per-point m-estimator evaluated on arrays, with the matching GTSAM one.

    ``MirrorImageFactor(point_kernel=...)`` accepts a GTSAM ``mEstimator`` (one Python call per
    point) or one of these, which computes GTSAM's Cauchy or Huber ``loss`` and ``weight``
    formulas on all points at once; ``gtsam_kernel`` is the same kernel for GTSAM's own
    ``noiseModel.Robust``. ``tests/test_factors.py`` checks the two agree.
    """

    def __init__(self, name: str, k: float) -> None:
        if name not in ("cauchy", "huber"):
            raise ValueError(f"no vectorised kernel {name!r}")
        self.name, self.k = name, float(k)
        est = gtsam.noiseModel.mEstimator
        self.gtsam_kernel = (est.Cauchy.Create(k) if name == "cauchy" else est.Huber.Create(k))

    def loss(self, u: FloatArray) -> FloatArray:
        k = self.k
        if self.name == "cauchy":
            return 0.5 * k * k * np.log1p((u / k) ** 2)
        return np.where(u <= k, 0.5 * u * u, k * (u - 0.5 * k))

    def weight(self, u: FloatArray) -> FloatArray:
        k = self.k
        if self.name == "cauchy":
            return k * k / (k * k + u * u)
        return np.where(u <= k, 1.0, k / np.maximum(u, 1e-300))



def robustify(kernel: Kernel | VectorKernel, sigma: float,
              error: FloatArray, H: dict[str, FloatArray] | None) -> FloatArray:
    """Per-point robust kernel on pixel errors (..., N, 2), GTSAM ``noiseModel.Robust`` style.

    For the whitened residual ``e_i = r_i / sigma`` of a point, ``u = |e_i|``: the cost
    (no Jacobians asked, as in ``error()``) is ``rho(u)``, returned as
    ``e_i sqrt(2 rho(u)) / u``; the linearisation (Jacobians asked) is reweighted as
    GTSAM's ``Robust::WhitenSystem`` does, residual and Jacobian rows (``H`` values
    (..., N, 2, d), scaled in place of the dict) times ``sqrt(w(u))``. ``rho`` and ``w`` are
    the kernel's own ``loss`` and ``weight``.
    """
    e = error / sigma
    u = np.sqrt((e**2).sum(axis=-1))
    if isinstance(kernel, VectorKernel):
        loss_of, weight_of = kernel.loss, kernel.weight
    else:
        def loss_of(x):
            return np.array([kernel.loss(float(v)) for v in x.ravel()]).reshape(x.shape)

        def weight_of(x):
            return np.array([kernel.weight(float(v)) for v in x.ravel()]).reshape(x.shape)
    if H is None:
        g = np.where(u > 1e-12, np.sqrt(2.0 * loss_of(u)) / np.maximum(u, 1e-300), 1.0)
        return g[..., None] * e
    sw = np.sqrt(weight_of(u))
    for name in H:
        H[name] = (sw / sigma)[..., None, None] * H[name]
    return sw[..., None] * e



def mirror_residuals(uv: FloatArray, valid: NDArray[np.bool_], measured: FloatArray,
                     fx: float, kernel: Kernel | VectorKernel | None, sigma: float,
                     H: dict[str, FloatArray] | None) -> FloatArray:
    """The error vector of mirror factors from predicted pixels (..., N, 2).

    ``uv - measured``; an invalid point (behind the camera or the mirror) gets the constant
    ``2 fx`` (GTSAM's ``GenericProjectionFactor`` habit, its Jacobian rows are already zero);
    with a per-point ``kernel``, the whitened and reweighted residual of :func:`robustify`
    (``H`` scaled in place). Shared by the factors and by ``BatchedGraph``.
    """
    error = uv - measured
    error[~valid] = 2.0 * fx
    if kernel is not None:
        error = robustify(kernel, sigma, error, H)
    return error
