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

Each batched factor is read once into a :class:`MirrorTerm`; :meth:`BatchedGraph.of_terms`
takes such records directly (no factor objects). :meth:`BatchedGraph.reduced` gives the
normal equations with the mirrors eliminated in bulk (:mod:`~mirror_factors.core.schur`),
what the Levenberg-Marquardt of :mod:`~mirror_factors.core.optimize` solves for a
standalone calibration. The evaluation runs over ``CHUNK_FACTORS`` factors at a time.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import gtsam
import numpy as np
from numpy.typing import NDArray

from mirror_factors.core.factors import (
    MirrorImageFactor,
    MirrorLandmarkFactor,
    MirrorProjectionFactor,
    key_name,
)
from mirror_factors.core.geometry import unit3_bases
from mirror_factors.core.kernels import VectorKernel, mirror_residuals
from mirror_factors.core.projection import PaddedImages, reflected_projection
from mirror_factors.core.schur import ReducedSystem, blocks

FloatArray = NDArray[np.float64]
_MIRROR_FACTORS = (MirrorImageFactor, MirrorProjectionFactor, MirrorLandmarkFactor)
_FEW_KEYS = 64  # after the mirrors, this many variables or fewer are eliminated in key order
MAX_SHARED_DIMS = 64  # at most this many non-mirror dimensions for the bulk elimination
CHUNK_FACTORS = 4096  # factors evaluated together (bounds the temporaries of large graphs)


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


@dataclass(frozen=True, slots=True)
class MirrorTerm:
    """What :class:`BatchedGraph` needs of one mirror factor, without the GTSAM factor.

    ``kind``: the factor class it stands for (its model and keys); ``measured`` (N, 2)
    pixels; ``points`` (N, 3) base points (zeros (1, 3) for a landmark, whose point is the
    third key); ``keys``: pose, mirror and (landmark) point or (free intrinsics) intrinsics;
    ``noise``: a diagonal or robust-over-diagonal GTSAM model of dimension 2N; ``kernel`` and
    ``sigma``: the per-point kernel of an image term and the sigma it whitens with (the noise
    model is then unit); ``intrinsics``: the free-intrinsics model of the third key.

    Building terms instead of factors (:meth:`BatchedGraph.of_terms`) matters for programs
    that build many graphs: a Python subclass of ``gtsam.CustomFactor`` and its callback form
    a reference cycle through C++ that Python's collector cannot see, so every factor object
    lives until the process ends (about 1 kB each).
    """

    kind: type
    measured: FloatArray
    points: FloatArray
    keys: tuple[int, ...]
    noise: gtsam.noiseModel.Base
    calibration: Any
    projector: Any
    kernel: VectorKernel | None = None
    sigma: float = 1.0
    intrinsics: Any = None

    def __post_init__(self) -> None:
        """The shapes and keys of a term built directly (as the factors check theirs)."""
        n = len(self.measured)
        shape = getattr(self.measured, "shape", None)
        if shape != (n, 2) or getattr(self.points, "shape", None) != (n, 3) or not n:
            raise ValueError(
                "a MirrorTerm needs measured (N, 2) and points (N, 3) arrays, N >= 1 (a "
                f"landmark term: (1, 2) and zeros (1, 3)); got {shape} and "
                f"{getattr(self.points, 'shape', type(self.points).__name__)}")
        if len(set(self.keys)) != len(self.keys) or len(self.keys) not in (2, 3):
            raise ValueError(f"a MirrorTerm's keys (pose, mirror[, point or intrinsics]) must "
                             f"be distinct; got {[key_name(k) for k in self.keys]}")
        if self.noise.dim() != 2 * n:
            raise ValueError(f"a MirrorTerm of {n} pixel(s) needs a noise model of dimension "
                             f"{2 * n}, got {self.noise.dim()}")

    @classmethod
    def of(cls, factor: Any) -> MirrorTerm:
        """The term of a batchable mirror factor."""
        kind = next(k for k in _MIRROR_FACTORS if isinstance(factor, k))
        if kind is MirrorLandmarkFactor:
            points = np.zeros((1, 3))
        elif kind is MirrorImageFactor:
            points = np.atleast_2d(factor.points_in_base())
        else:
            points = np.atleast_2d(factor.point_in_base())
        return cls(kind, factor.measured().reshape(-1, 2), points,
                   tuple(int(k) for k in factor.keys()), factor.noiseModel(),
                   factor.calibration(), factor.projector(), factor.point_kernel(),
                   factor.pixel_sigma(),
                   factor.intrinsics() if kind is MirrorImageFactor else None)

    def group(self) -> tuple[Any, ...]:
        """Terms evaluated together share this: kind, calibration, kernel, sigma and free
        intrinsics (model and key)."""
        free = self.kind is MirrorImageFactor and self.intrinsics is not None
        return (self.kind, id(self.calibration), id(self.kernel), self.sigma,
                id(self.intrinsics) if free else 0, self.keys[2] if free else 0)


class _Group:
    """Mirror factors of one kind sharing a calibration, a kernel and a pixel sigma: F
    factors with up to P points each (one point, a ``Point3`` variable, for landmarks)."""

    def __init__(self, terms: list[MirrorTerm]) -> None:
        self.terms = terms
        first = terms[0]
        self.landmarks = first.kind is MirrorLandmarkFactor
        self.project = first.projector
        self.kernel, self.sigma = first.kernel, first.sigma
        self.intrinsics = None if self.landmarks else first.intrinsics
        self.padded = PaddedImages.of([t.points for t in terms], [t.measured for t in terms])
        F, P = self.padded.points.shape[:2]
        self.whiten = np.ones((F, P, 2))
        self.estimators: list[Any] = []
        noise_parts: dict[int, tuple[FloatArray, Any]] = {}  # terms mostly share a model
        for i, t in enumerate(terms):
            parts = noise_parts.get(id(t.noise))
            if parts is None:
                parts = noise_parts[id(t.noise)] = _noise_parts(t.noise)
            inv_sigmas, estimator = parts
            n = self.padded.counts[i]
            self.whiten[i, :n] = inv_sigmas.reshape(n, 2)
            self.estimators.append(estimator)
        self.robust_rows = [i for i, e in enumerate(self.estimators) if e is not None]
        self.pose_keys = [t.keys[0] for t in terms]
        self.mirror_keys = [t.keys[1] for t in terms]
        self.point_keys = [t.keys[2] for t in terms] if self.landmarks else []
        self.intrinsics_key = first.keys[2] if self.intrinsics is not None else None
        self.unique_pose_keys, self.pose_index = np.unique(
            np.array(self.pose_keys, dtype=np.uint64), return_inverse=True)
        self.unit = {int(2 * n): gtsam.noiseModel.Unit.Create(int(2 * n))
                     for n in set(self.padded.counts.tolist())}

    def chunks(self) -> list[slice]:
        """Ranges of at most ``CHUNK_FACTORS`` factors: evaluated one at a time, so that the
        temporaries of a large graph stay small."""
        return blocks(len(self.terms), CHUNK_FACTORS)

    def evaluate(self, values: gtsam.Values, jacobians: bool, rows: slice = slice(None)
                 ) -> tuple[FloatArray, dict[str, FloatArray] | None, FloatArray]:
        """Whitened residuals (F, P, 2), whitened Jacobians (or None) and each factor's cost
        (F,): ``0.5 |e|^2``, its robust noise model's loss, or the sum of its per-point
        kernel's losses (with Jacobians, ``e`` is then the reweighted residual of the linear
        system), of the factors ``rows``."""
        poses = np.array([values.atPose3(int(k)).matrix() for k in self.unique_pose_keys])
        T = poses[0] if len(poses) == 1 else poses[self.pose_index[rows]]
        planes = [values.atOrientedPlane3(k) for k in self.mirror_keys[rows]]
        coefficients = np.array([p.planeCoefficients() for p in planes])
        basis = unit3_bases(coefficients[:, :3]) if jacobians else None
        points = self.padded.points[rows]
        if self.landmarks:
            points = np.array([values.atPoint3(k) for k in self.point_keys[rows]])[:, None, :]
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
        whiten = self.whiten[rows]
        mask = self.padded.mask[rows][..., None]
        pixels = self.padded.pixels[rows]
        exact = None
        if H is not None and self.kernel is not None:
            # the linearised residual is the IRLS one (sqrt-weighted); the cost is the loss
            exact = np.where(mask, mirror_residuals(uv, valid, pixels, self.project.fx,
                                                    self.kernel, self.sigma, None) * whiten, 0.0)
        e = mirror_residuals(uv, valid, pixels, self.project.fx, self.kernel, self.sigma,
                             H) * whiten
        if H is not None:
            for name in H:
                H[name] = H[name] * whiten[..., None]
        e = np.where(mask, e, 0.0)
        cost = 0.5 * ((e if exact is None else exact) ** 2).sum(axis=(1, 2))
        # Robust noise models reweight a factor as a block (mEstimator::reweight, Block):
        # its whitened residual norm u gives cost rho(u) and weight sqrt(w(u)).
        first, stop, _ = rows.indices(len(self.terms))
        for r in self.robust_rows:
            if not first <= r < stop:
                continue
            i = r - first
            u = float(np.sqrt(2.0 * cost[i]))
            est = self.estimators[r]
            cost[i] = est.loss(u)
            if H is not None:
                sw = np.sqrt(est.weight(u))
                e[i] *= sw
                for name in H:
                    H[name][i] *= sw
        return e, H, cost

    def linearize(self, values: gtsam.Values, out: gtsam.GaussianFactorGraph) -> None:
        for rows in self.chunks():
            e, H, _ = self.evaluate(values, jacobians=True, rows=rows)
            assert H is not None
            for c, i in enumerate(range(*rows.indices(len(self.terms)))):
                n = self.padded.counts[i]
                m = int(2 * n)
                b = -e[c, :n].reshape(m)
                A_pose = H["pose"][c, :n].reshape(m, 6)
                A_plane = H["plane"][c, :n].reshape(m, 3)
                if self.landmarks:
                    out.push_back(gtsam.JacobianFactor(
                        self.pose_keys[i], A_pose, self.mirror_keys[i], A_plane,
                        self.point_keys[i], H["point"][c, :n].reshape(m, 3), b, self.unit[m]))
                elif self.intrinsics is not None:
                    out.push_back(gtsam.JacobianFactor(
                        self.pose_keys[i], A_pose, self.mirror_keys[i], A_plane,
                        self.intrinsics_key, H["intrinsics"][c, :n].reshape(m, -1), b,
                        self.unit[m]))
                else:
                    out.push_back(gtsam.JacobianFactor(self.pose_keys[i], A_pose,
                                                       self.mirror_keys[i], A_plane, b,
                                                       self.unit[m]))


class BatchedGraph:
    """``error``, ``linearize`` and ``marginals`` of ``graph``, its mirror factors in bulk.

    Holds on to the graph's factors as they are now: build it after the graph is complete.
    """

    def __init__(self, graph: gtsam.NonlinearFactorGraph | None,
                 terms: Sequence[MirrorTerm] = ()) -> None:
        self.graph = graph
        self._others = gtsam.NonlinearFactorGraph()
        all_terms = list(terms)
        for i in range(graph.size() if graph is not None else 0):
            f = graph.at(i)
            if batchable(f):
                all_terms.append(MirrorTerm.of(f))
            else:
                self._others.push_back(f)
        groups: dict[tuple[Any, ...], list[MirrorTerm]] = {}
        for t in all_terms:
            groups.setdefault(t.group(), []).append(t)
        self._groups = [_Group(ts) for ts in groups.values()]
        self._layout: Any = None  # see _mirror_layout

    @classmethod
    def of_terms(cls, terms: Sequence[MirrorTerm]) -> BatchedGraph:
        """The same evaluation for mirror terms given directly (no GTSAM factor objects are
        made, see :class:`MirrorTerm`); ``graph`` is then None."""
        return cls(None, terms)

    def _private_mirrors(self) -> set[int]:
        """Mirror keys that no factor but the batched mirror factors touches, and only as
        their mirror."""
        private = {int(k) for g in self._groups for k in g.mirror_keys}
        for g in self._groups:
            private.difference_update(int(k) for k in g.pose_keys)
            private.difference_update(int(k) for k in g.point_keys)
            if g.intrinsics_key is not None:
                private.discard(int(g.intrinsics_key))
        if self._others.size():
            private.difference_update(int(k) for k in self._others.keyVector())
        return private

    def elimination_ordering(self, linear: gtsam.GaussianFactorGraph) -> gtsam.Ordering:
        """An elimination ordering for ``linear`` (this graph linearised): every mirror that
        only the batched mirror factors touch first (eliminating one fills in only its own
        factors' other variables: cam_from_base, intrinsics, unknown points), then the rest
        by COLAMD where they are many, in key order where they are few. O(keys), where a
        COLAMD of the whole graph grows faster and costs 0.3 s at 20 000 images."""
        private = self._private_mirrors()
        keys = [int(k) for k in linear.keyVector()]
        first = [k for k in keys if k in private]
        rest = [k for k in keys if k not in private]
        if len(rest) > _FEW_KEYS and first:
            return gtsam.Ordering.ColamdConstrainedFirstGaussianFactorGraph(linear, first)
        if not first:
            return gtsam.Ordering.ColamdGaussianFactorGraph(linear)
        ordering = gtsam.Ordering()
        for k in first + rest:
            ordering.push_back(k)
        return ordering

    def _mirror_layout(self) -> tuple[list[int], dict[int, int], list[NDArray[np.intp]]] | None:
        """The mirrors in elimination order, their positions, and each group's mirror
        positions (structure only: computed once); None where a mirror is not private."""
        if self._layout is None:
            private = self._private_mirrors()
            mirrors = {int(k) for g in self._groups for k in g.mirror_keys}
            if not mirrors or mirrors - private:
                self._layout = False
            else:
                order = sorted(mirrors)
                where = {k: i for i, k in enumerate(order)}
                self._layout = (order, where, [
                    np.array([where[int(k)] for k in g.mirror_keys], dtype=np.intp)
                    for g in self._groups])
        return self._layout or None

    def reduced(self, values: gtsam.Values) -> ReducedSystem | None:
        """The linearisation at ``values`` as normal equations with the mirrors eliminated
        in bulk (:mod:`~mirror_factors.core.schur`), for ``graph``'s variables in
        ``values``; None where that does not apply: a mirror that another factor also
        touches, or more than ``MAX_SHARED_DIMS`` tangent dimensions besides the mirrors
        (a long trajectory: use :meth:`linearize` and GTSAM's sparse elimination)."""
        layout = self._mirror_layout()
        if layout is None:
            return None
        order, where, positions = layout
        dims = values.dims()
        shared = [k for k in dims if k not in where]
        if (sum(dims[k] for k in shared) > MAX_SHARED_DIMS
                or len(dims) - len(shared) != len(order)
                or any(dims[k] != 3 for k in order)):
            return None
        system = ReducedSystem.empty(order, shared, [dims[k] for k in shared])
        offset = {k: int(o) for k, o in zip(shared, system.offsets, strict=True)}
        for g, mirror in zip(self._groups, positions, strict=True):
            for rows in g.chunks():
                self._add_rows(system, g, values, rows, mirror[rows], offset)
        if self._others.size():
            system.error += self._others.error(values)
            rest = self._others.linearize(values)
            for i in range(rest.size()):
                system.add_gaussian(rest.at(i), dims)
        return system

    @property
    def batched_factors(self) -> int:
        """How many of the graph's factors are evaluated in bulk."""
        return sum(len(g.terms) for g in self._groups)

    def error(self, values: gtsam.Values) -> float:
        """``graph.error(values)``."""
        total = sum(float(g.evaluate(values, jacobians=False, rows=rows)[2].sum())
                    for g in self._groups for rows in g.chunks())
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

    @staticmethod
    def _add_rows(system: ReducedSystem, g: _Group, values: gtsam.Values, rows: slice,
                  mirror: NDArray[np.intp], offset: dict[int, int]) -> None:
        """The normal equations and the cost of the factors ``rows`` of group ``g`` (mirror
        positions ``mirror``) into ``system``."""
        e, H, cost = g.evaluate(values, jacobians=True, rows=rows)
        assert H is not None
        F, P = e.shape[:2]
        mask = g.padded.mask[rows][..., None, None]
        shared = [(H["pose"], [offset[int(k)] for k in g.pose_keys[rows]], 6)]
        if g.landmarks:
            shared.append((H["point"], [offset[int(k)] for k in g.point_keys[rows]], 3))
        if g.intrinsics is not None:
            k = H["intrinsics"].shape[-1]
            shared.append((H["intrinsics"], [offset[int(g.intrinsics_key)]] * F, k))
        A_o = np.concatenate([J * mask for J, _, _ in shared], axis=-1).reshape(F, 2 * P, -1)
        cols = np.concatenate([np.array(starts)[:, None] + np.arange(n)
                               for _, starts, n in shared], axis=1)
        A_m = (H["plane"] * mask).reshape(F, 2 * P, 3)
        b = -(e * mask[..., 0]).reshape(F, 2 * P)
        system.add_rows(mirror, A_m, cols, A_o, b)
        system.error += float(cost.sum())

    def marginals(self, values: gtsam.Values) -> gtsam.Marginals:
        """``gtsam.Marginals(graph, values)`` from the batched linearisation (GTSAM's
        right-tangent convention for Pose3: see :meth:`marginal_covariances`)."""
        return gtsam.Marginals(self.linearize(values), values)

    def marginal_covariances(self, values: gtsam.Values, keys: Sequence[int]
                             ) -> dict[int, FloatArray]:
        """The marginal covariance of each of ``keys`` (not mirrors) at ``values``: from
        :meth:`reduced` where it applies, else from :meth:`marginals`. A singular system
        raises ``RuntimeError`` (as ``gtsam.Marginals`` does).

        Pose3 covariances are GTSAM's, of the *right* tangent ``[w; v]``
        (``pose * Exp([w; v])``, rotation first); :func:`pose_error
        <mirror_factors.core.geometry.pose_error>` and the result file use the left,
        camera-frame ``[d_theta; d_t]``: convert with
        :func:`~mirror_factors.core.geometry.camera_frame_covariance`.
        """
        return self.gauss_newton(values, keys, step=False)[1]

    def gauss_newton(self, values: gtsam.Values, keys: Sequence[int], step: bool = True
                     ) -> tuple[gtsam.VectorValues | None, dict[int, FloatArray]]:
        """From one linearisation at ``values``: the undamped Gauss-Newton step (None
        without ``step``) and the marginal covariance of each of ``keys`` (not mirrors), by
        :meth:`reduced` where it applies, else by GTSAM. Singular: ``RuntimeError``.
        Covariances in GTSAM's tangent convention, as :meth:`marginal_covariances`."""
        system = self.reduced(values)
        if system is not None:
            return (system.solve() if step else None), system.covariances(keys)
        linear = self.linearize(values)
        marginals = gtsam.Marginals(linear, values)
        return ((linear.optimize() if step else None),
                {int(k): marginals.marginalCovariance(k) for k in keys})
