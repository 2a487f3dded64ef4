"""Every mirror factor of a graph (image, projection, landmark) in one vectorised pass.

GTSAM calls a Python factor once per linearisation, and at 1000 images the numpy work of
1000 small evaluations (tens of microseconds each, mostly call overhead) dominates the
refinement. :class:`BatchedGraph` computes the errors and Jacobians of all these factors
at once, for given ``Values``, and hands each factor its share; GTSAM then calls the
factors as usual (they return the precomputed arrays) and does all the linear algebra.
The factors, graph and results are unchanged: ``BatchedGraph(graph).linearize(values)``
equals ``graph.linearize(values)`` (``tests/test_factors.py`` checks it).

Factors that raise on cheirality (``throw_cheirality=True``) or use a GTSAM m-estimator
object as ``point_kernel`` are left to their own evaluation, as are all other factors.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import gtsam
import numpy as np
from numpy.typing import NDArray

from mirror_factors.factors import (
    MirrorImageFactor,
    MirrorLandmarkFactor,
    MirrorProjectionFactor,
    VectorKernel,
    reflected_projection,
    robustify,
)

FloatArray = NDArray[np.float64]
_BATCHED = (MirrorImageFactor, MirrorProjectionFactor, MirrorLandmarkFactor)


class _Group:
    """Factors of one kind sharing a calibration, a kernel and a pixel sigma; F factors with
    up to P points each (one point, a ``Point3`` variable, for landmark factors)."""

    def __init__(self, factors: list) -> None:
        self.factors = factors
        first = factors[0]
        self.landmarks = isinstance(first, MirrorLandmarkFactor)
        self.project, self.kernel, self.sigma = first._project, first._kernel, first._sigma
        self.counts = [len(f._points) for f in factors]
        P = max(self.counts)
        F = len(factors)
        # Padding repeats a factor's first point: valid wherever the factor is, then dropped.
        self.points = np.empty((F, P, 3))
        self.measured = np.empty((F, P, 2))
        for i, f in enumerate(factors):
            n = self.counts[i]
            self.points[i, :n], self.points[i, n:] = f._points, f._points[0]
            z = f._measured.reshape(-1, 2)
            self.measured[i, :n], self.measured[i, n:] = z, z[0]
        keys = [f.keys() for f in factors]
        self.pose_keys = np.array([k[0] for k in keys], dtype=np.uint64)
        self.mirror_keys = [k[1] for k in keys]
        self.point_keys = [k[2] for k in keys] if self.landmarks else []
        self.unique_pose_keys, self.pose_index = np.unique(self.pose_keys, return_inverse=True)

    def prime(self, values: gtsam.Values, jacobians: bool) -> None:
        poses = np.array([values.atPose3(int(k)).matrix() for k in self.unique_pose_keys])
        T = poses[0] if len(poses) == 1 else poses[self.pose_index]
        planes = [values.atOrientedPlane3(k) for k in self.mirror_keys]
        coefficients = np.array([p.planeCoefficients() for p in planes])
        basis = np.array([p.normal().basis() for p in planes]) if jacobians else None
        points = self.points
        if self.landmarks:
            points = np.array([values.atPoint3(k) for k in self.point_keys])[:, None, :]
        uv, valid, H = reflected_projection(T, coefficients, points, self.project, basis)
        error = uv - self.measured
        error[~valid] = 2.0 * self.project.fx
        if not jacobians:
            H = None
        elif not self.landmarks:
            del H["point"]
        if self.kernel is not None:
            error = robustify(self.kernel, self.sigma, error, H)
        for i, f in enumerate(self.factors):
            n = self.counts[i]
            e = error[i, :n].reshape(-1)
            if H is None:
                f._primed = (False, e)
            else:
                f._primed = (True, e, H["pose"][i, :n].reshape(-1, 6),
                             H["plane"][i, :n].reshape(-1, 3),
                             H["point"][i, 0] if self.landmarks else None)

    def clear(self) -> None:
        for f in self.factors:
            f._primed = None


class BatchedGraph:
    """``error`` and ``linearize`` of ``graph`` with its mirror factors evaluated in bulk.

    Holds on to the graph's factors as they are now: build it after the graph is complete.
    """

    def __init__(self, graph: gtsam.NonlinearFactorGraph) -> None:
        self.graph = graph
        groups: dict[tuple[type, int, int, float], list] = {}
        for i in range(graph.size()):
            f = graph.at(i)
            if (isinstance(f, _BATCHED) and not f._throw
                    and (f._kernel is None or isinstance(f._kernel, VectorKernel))):
                key = (type(f), id(f._calibration), id(f._kernel), f._sigma)
                groups.setdefault(key, []).append(f)
        self._groups = [_Group(fs) for fs in groups.values()]

    @contextmanager
    def primed(self, values: gtsam.Values, jacobians: bool) -> Iterator[None]:
        """Within the block, the mirror factors answer for ``values`` (errors, and Jacobians
        when ``jacobians``) from one batched evaluation; any GTSAM call on ``graph`` with
        these same values (``error``, ``linearize``, ``gtsam.Marginals``) may be made."""
        try:
            for g in self._groups:
                g.prime(values, jacobians)
            yield
        finally:
            for g in self._groups:
                g.clear()

    def error(self, values: gtsam.Values) -> float:
        with self.primed(values, jacobians=False):
            return self.graph.error(values)

    def linearize(self, values: gtsam.Values) -> gtsam.GaussianFactorGraph:
        with self.primed(values, jacobians=True):
            return self.graph.linearize(values)
