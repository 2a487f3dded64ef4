"""Every mirror factor of a graph (image, projection, landmark) linearised in one numpy pass.

GTSAM calls a Python factor once per linearisation, and at 1000 images the numpy work of
1000 small evaluations (tens of microseconds each, mostly call overhead) dominates the
refinement. :class:`BatchedGraph` evaluates the errors and Jacobians of all these factors at
once, for given ``Values``, and builds the linear system itself: one ``gtsam.JacobianFactor``
per mirror factor (whitened by the factor's noise model, as ``NoiseModelFactor::linearize``
does), the other factors linearised by GTSAM. Nothing is stored in the factors, so the graph
stays usable with any GTSAM call. ``BatchedGraph(graph).linearize(values)`` equals
``graph.linearize(values)`` up to the order of the factors (``tests/core/test_factors.py``).

Left to their own evaluation (through GTSAM, one Python call each): factors that raise on
cheirality (``throw_cheirality=True``), that use a GTSAM m-estimator object as
``point_kernel``, or whose noise model is neither diagonal nor robust over a diagonal one.
"""

from __future__ import annotations

from typing import Any

import gtsam
import numpy as np
from numpy.typing import NDArray

from mirror_factors.core.factors import (
    MirrorImageFactor,
    MirrorLandmarkFactor,
    MirrorProjectionFactor,
)
from mirror_factors.core.kernels import VectorKernel, mirror_residuals
from mirror_factors.core.projection import PaddedImages, reflected_projection

FloatArray = NDArray[np.float64]
_MIRROR_FACTORS = (MirrorImageFactor, MirrorProjectionFactor, MirrorLandmarkFactor)


def _noise_parts(model: gtsam.noiseModel.Base) -> tuple[FloatArray, Any] | None:
    """``(1 / sigmas, robust estimator or None)`` of a diagonal or robust-over-diagonal
    model; None for a model the batch does not whiten itself."""
    estimator = None
    if isinstance(model, gtsam.noiseModel.Robust):
        estimator, model = model.robust(), model.noise()
    if not isinstance(model, gtsam.noiseModel.Diagonal) or model.isConstrained():
        return None
    return 1.0 / np.asarray(model.sigmas(), dtype=float), estimator


def batchable(factor: gtsam.NonlinearFactor) -> bool:
    """Whether :class:`BatchedGraph` evaluates ``factor`` in bulk."""
    if not isinstance(factor, _MIRROR_FACTORS) or factor.throw_cheirality():
        return False
    kernel = factor.point_kernel()
    if kernel is not None and not isinstance(kernel, VectorKernel):
        return False
    return _noise_parts(factor.noiseModel()) is not None


class _Group:
    """Mirror factors of one kind sharing a calibration, a kernel and a pixel sigma: F
    factors with up to P points each (one point, a ``Point3`` variable, for landmarks)."""

    def __init__(self, factors: list[Any]) -> None:
        self.factors = factors
        first = factors[0]
        self.landmarks = isinstance(first, MirrorLandmarkFactor)
        self.project = first.projector()
        self.kernel, self.sigma = first.point_kernel(), first.pixel_sigma()
        self.intrinsics = None if self.landmarks else first.intrinsics()
        points = [np.zeros((1, 3)) if self.landmarks else np.atleast_2d(
            f.points_in_base() if isinstance(f, MirrorImageFactor) else f.point_in_base())
            for f in factors]
        self.padded = PaddedImages.of(points, [f.measured().reshape(-1, 2) for f in factors])
        F, P = self.padded.points.shape[:2]
        self.whiten = np.ones((F, P, 2))
        self.estimators: list[Any] = []
        for i, f in enumerate(factors):
            inv_sigmas, estimator = _noise_parts(f.noiseModel())
            n = self.padded.counts[i]
            self.whiten[i, :n] = inv_sigmas.reshape(n, 2)
            self.estimators.append(estimator)
        self.robust_rows = [i for i, e in enumerate(self.estimators) if e is not None]
        keys = [f.keys() for f in factors]
        self.pose_keys = [k[0] for k in keys]
        self.mirror_keys = [k[1] for k in keys]
        self.point_keys = [k[2] for k in keys] if self.landmarks else []
        self.intrinsics_key = keys[0][2] if self.intrinsics is not None else None
        self.unique_pose_keys, self.pose_index = np.unique(
            np.array(self.pose_keys, dtype=np.uint64), return_inverse=True)
        self.unit = {int(2 * n): gtsam.noiseModel.Unit.Create(int(2 * n))
                     for n in set(self.padded.counts.tolist())}

    def evaluate(self, values: gtsam.Values, jacobians: bool
                 ) -> tuple[FloatArray, dict[str, FloatArray] | None, FloatArray]:
        """Whitened residuals (F, P, 2), whitened Jacobians (or None) and each factor's cost
        ``0.5 |e|^2`` (or its robust noise model's loss) (F,)."""
        poses = np.array([values.atPose3(int(k)).matrix() for k in self.unique_pose_keys])
        T = poses[0] if len(poses) == 1 else poses[self.pose_index]
        planes = [values.atOrientedPlane3(k) for k in self.mirror_keys]
        coefficients = np.array([p.planeCoefficients() for p in planes])
        basis = np.array([p.normal().basis() for p in planes]) if jacobians else None
        points = self.padded.points
        if self.landmarks:
            points = np.array([values.atPoint3(k) for k in self.point_keys])[:, None, :]
        project = self.project
        if self.intrinsics is not None:
            project = self.intrinsics.projector(values.atVector(self.intrinsics_key))
        uv, valid, H = reflected_projection(T, coefficients, points, project, basis)
        if not jacobians:
            H = None
        elif not self.landmarks:
            del H["point"]
            if self.intrinsics is not None:
                H["intrinsics"] = np.where(valid[..., None, None], project.d_theta, 0.0)
        e = mirror_residuals(uv, valid, self.padded.pixels, self.project.fx, self.kernel,
                             self.sigma, H) * self.whiten
        if H is not None:
            for name in H:
                H[name] = H[name] * self.whiten[..., None]
        e = np.where(self.padded.mask[..., None], e, 0.0)
        cost = 0.5 * (e**2).sum(axis=(1, 2))
        # Robust noise models reweight a factor as a block (mEstimator::reweight, Block):
        # its whitened residual norm u gives cost rho(u) and weight sqrt(w(u)).
        for i in self.robust_rows:
            u = float(np.sqrt(2.0 * cost[i]))
            est = self.estimators[i]
            cost[i] = est.loss(u)
            if H is not None:
                sw = np.sqrt(est.weight(u))
                e[i] *= sw
                for name in H:
                    H[name][i] *= sw
        return e, H, cost

    def linearize(self, values: gtsam.Values, out: gtsam.GaussianFactorGraph) -> None:
        e, H, _ = self.evaluate(values, jacobians=True)
        assert H is not None
        for i, n in enumerate(self.padded.counts):
            m = int(2 * n)
            b = -e[i, :n].reshape(m)
            A_pose = H["pose"][i, :n].reshape(m, 6)
            A_plane = H["plane"][i, :n].reshape(m, 3)
            if self.landmarks:
                out.push_back(gtsam.JacobianFactor(
                    self.pose_keys[i], A_pose, self.mirror_keys[i], A_plane,
                    self.point_keys[i], H["point"][i, :n].reshape(m, 3), b, self.unit[m]))
            elif self.intrinsics is not None:
                out.push_back(gtsam.JacobianFactor(
                    self.pose_keys[i], A_pose, self.mirror_keys[i], A_plane,
                    self.intrinsics_key, H["intrinsics"][i, :n].reshape(m, -1), b,
                    self.unit[m]))
            else:
                out.push_back(gtsam.JacobianFactor(self.pose_keys[i], A_pose,
                                                   self.mirror_keys[i], A_plane, b,
                                                   self.unit[m]))


class BatchedGraph:
    """``error``, ``linearize`` and ``marginals`` of ``graph``, its mirror factors in bulk.

    Holds on to the graph's factors as they are now: build it after the graph is complete.
    """

    def __init__(self, graph: gtsam.NonlinearFactorGraph) -> None:
        self.graph = graph
        self._others = gtsam.NonlinearFactorGraph()
        groups: dict[tuple[Any, ...], list[Any]] = {}
        for i in range(graph.size()):
            f = graph.at(i)
            if batchable(f):
                key = (type(f), id(f.calibration()), id(f.point_kernel()), f.pixel_sigma(),
                       id(f.intrinsics()) if isinstance(f, MirrorImageFactor) else 0,
                       f.keys()[2] if isinstance(f, MirrorImageFactor)
                       and f.intrinsics() is not None else 0)
                groups.setdefault(key, []).append(f)
            else:
                self._others.push_back(f)
        self._groups = [_Group(fs) for fs in groups.values()]

    @property
    def batched_factors(self) -> int:
        """How many of the graph's factors are evaluated in bulk."""
        return sum(len(g.factors) for g in self._groups)

    def error(self, values: gtsam.Values) -> float:
        """``graph.error(values)``."""
        total = sum(float(g.evaluate(values, jacobians=False)[2].sum()) for g in self._groups)
        return total + (self._others.error(values) if self._others.size() else 0.0)

    def linearize(self, values: gtsam.Values) -> gtsam.GaussianFactorGraph:
        """``graph.linearize(values)`` (the same factors, mirror factors first)."""
        out = gtsam.GaussianFactorGraph()
        for g in self._groups:
            g.linearize(values, out)
        if self._others.size():
            rest = self._others.linearize(values)
            for i in range(rest.size()):
                out.push_back(rest.at(i))
        return out

    def marginals(self, values: gtsam.Values) -> gtsam.Marginals:
        """``gtsam.Marginals(graph, values)`` from the batched linearisation."""
        return gtsam.Marginals(self.linearize(values), values)
