"""The normal equations of a mirror graph with every mirror eliminated in bulk.

A standalone calibration is an arrow: thousands of mirror variables (3-dof each), each
coupled only to a few shared variables (cam_from_base, intrinsics, unknown points). Handing
GTSAM one ``JacobianFactor`` per image and eliminating them costs ~10 us of Python binding
per image and per step, plus the factors' memory; the elimination of a 3x3 block itself is
a few floating-point operations. :class:`ReducedSystem` instead accumulates each mirror's
3x3 information block, its coupling to the shared variables and the shared variables' own
information with numpy, and eliminates the mirrors by the Schur complement (the same
elimination GTSAM performs with the mirrors ordered first, in normal-equation form):

    S = H_oo - sum_m H_om H_mm^-1 H_mo,   r = g_o - sum_m H_om H_mm^-1 g_m,
    delta_o = S^-1 r,                     delta_m = H_mm^-1 (g_m - H_mo delta_o).

At the solution, ``S^-1`` is the marginal covariance of the shared variables (what
``gtsam.Marginals`` gives for them). Shapes: M mirrors, D shared tangent dimensions.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import gtsam
import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]
MIN_RELATIVE_EIGENVALUE = 1e-14  # below this (relative to the largest) a system is singular
BLOCK_MIRRORS = 8192  # mirrors eliminated together


class IndeterminateSystemError(RuntimeError):
    """The (undamped or damped) normal equations are singular: not all variables are
    determined by the data."""


def blocks(count: int, size: int) -> list[slice]:
    """``range(count)`` cut into slices of at most ``size`` (bulk work in bounded pieces)."""
    return [slice(i, min(i + size, count)) for i in range(0, count, size)]


@dataclass
class ReducedSystem:
    """The whitened normal equations ``H delta = g`` of a graph, split into mirrors and the
    shared rest.

    ``mirror_keys`` (M,) with ``H_mm`` (M, 3, 3), ``g_m`` (M, 3) and coupling ``H_mo``
    (M, 3, D); ``keys`` / ``dims`` / ``offsets`` lay out the D shared dimensions, with ``H_oo``
    (D, D) and ``g_o`` (D,); ``error`` the graph's error there. Damping ``lam`` adds
    ``lam * I`` to every variable's block, as GTSAM's Levenberg-Marquardt (non-diagonal
    damping) does.
    """

    mirror_keys: list[int]
    H_mm: FloatArray
    g_m: FloatArray
    H_mo: FloatArray
    keys: list[int]
    dims: list[int]
    offsets: IntArray
    H_oo: FloatArray
    g_o: FloatArray
    error: float = 0.0  # the graph's error (cost) at the linearisation point

    @classmethod
    def empty(cls, mirror_keys: Sequence[int], keys: Sequence[int], dims: Sequence[int]
              ) -> ReducedSystem:
        M, D = len(mirror_keys), int(sum(dims))
        offsets = np.concatenate([[0], np.cumsum(dims)[:-1]]).astype(np.intp)
        return cls(list(mirror_keys), np.zeros((M, 3, 3)), np.zeros((M, 3)),
                   np.zeros((M, 3, D)), list(keys), list(dims), offsets, np.zeros((D, D)),
                   np.zeros(D))

    def add_rows(self, mirror: IntArray, A_m: FloatArray, cols: IntArray, A_o: FloatArray,
                 b: FloatArray) -> None:
        """Add F row blocks ``|A_m dm + A_o do - b|^2``: mirror index ``mirror`` (F,),
        ``A_m`` (F, R, 3), shared columns ``cols`` (F, q) with ``A_o`` (F, R, q), ``b``
        (F, R)."""
        Hmm = np.einsum("fri,frj->fij", A_m, A_m)
        gm = np.einsum("fri,fr->fi", A_m, b)
        W = np.einsum("fri,frj->fij", A_m, A_o)
        OO = np.einsum("fri,frj->fij", A_o, A_o)
        go = np.einsum("fri,fr->fi", A_o, b)
        ordered = np.sort(mirror)
        if not (ordered[1:] == ordered[:-1]).any():  # one block per mirror: no summing
            self.H_mm[mirror] += Hmm
            self.g_m[mirror] += gm
            self.H_mo[mirror[:, None, None], np.arange(3)[None, :, None], cols[:, None, :]] += W
        else:
            np.add.at(self.H_mm, (mirror,), Hmm)
            np.add.at(self.g_m, (mirror,), gm)
            np.add.at(self.H_mo, (mirror[:, None, None], np.arange(3)[None, :, None],
                                    cols[:, None, :]), W)
        if (cols == cols[0]).all():  # the same shared columns in every block: sum first
            self.H_oo[np.ix_(cols[0], cols[0])] += OO.sum(axis=0)
            self.g_o[cols[0]] += go.sum(axis=0)
        else:
            np.add.at(self.H_oo, (cols[:, :, None], cols[:, None, :]), OO)
            np.add.at(self.g_o, (cols,), go)

    def add_gaussian(self, factor: gtsam.GaussianFactor, dims: dict[int, int]) -> None:
        """Add a linear factor over shared variables only (its augmented information)."""
        keys = [int(k) for k in factor.keys()]
        cols = np.concatenate([self.offsets[self.keys.index(k)] + np.arange(dims[k])
                               for k in keys])
        info = np.asarray(factor.augmentedInformation())
        self.H_oo[np.ix_(cols, cols)] += info[:-1, :-1]
        self.g_o[cols] += info[:-1, -1]

    def _mirror_solve(self, lam: float, rows: slice) -> tuple[FloatArray, FloatArray]:
        """``(H_mm^-1 H_mo, H_mm^-1 g_m)`` of the mirrors ``rows`` at damping lam."""
        Hmm = self.H_mm[rows] + lam * np.eye(3)
        _check_definite(Hmm, "a mirror")
        # one factorisation for both right sides
        X = np.linalg.solve(Hmm, np.concatenate([self.H_mo[rows], self.g_m[rows][..., None]],
                                                axis=-1))
        return X[..., :-1], X[..., -1]

    def _eliminate(self, lam: float
                   ) -> tuple[FloatArray, FloatArray, list[tuple[slice, FloatArray, FloatArray]]]:
        """The Schur complement ``S`` of the shared variables, its right side ``r`` and, per
        block of at most ``BLOCK_MIRRORS`` mirrors (small temporaries for 100 000 mirrors),
        ``(rows, H_mm^-1 H_mo, H_mm^-1 g_m)`` for the back-substitution."""
        S = self.H_oo + lam * np.eye(len(self.g_o))
        r = self.g_o.copy()
        parts = []
        for rows in blocks(len(self.mirror_keys), BLOCK_MIRRORS):
            Y, y = self._mirror_solve(lam, rows)
            S -= np.einsum("mik,mil->kl", self.H_mo[rows], Y)
            r -= np.einsum("mik,mi->k", self.H_mo[rows], y)
            parts.append((rows, Y, y))
        return 0.5 * (S + S.T), r, parts

    def step(self, lam: float = 0.0) -> tuple[FloatArray, FloatArray]:
        """The (damped) Gauss-Newton step: the mirrors' (M, 3) and the shared dimensions'
        (D,)."""
        S, r, parts = self._eliminate(lam)
        d_o = _solve_scaled(S, r, "the shared variables") if len(r) else np.zeros(0)
        d_m = np.zeros((len(self.mirror_keys), 3))
        for rows, Y, y in parts:
            d_m[rows] = y - np.einsum("mij,j->mi", Y, d_o)
        return d_m, d_o

    def predicted_decrease(self, d_m: FloatArray, d_o: FloatArray) -> float:
        """``g . delta``: the fall of the chi-square (twice the error) the linearisation
        predicts for the undamped step ``(d_m, d_o)`` of :meth:`step`."""
        return float(np.einsum("mi,mi->", self.g_m, d_m) + self.g_o @ d_o)

    def delta(self, d_m: FloatArray, d_o: FloatArray) -> gtsam.VectorValues:
        """A step of every variable: ``d_m`` (M, 3) of the mirrors, ``d_o`` (D,) of the
        shared ones."""
        delta = gtsam.VectorValues()
        for k, dm in zip(self.mirror_keys, d_m, strict=True):
            delta.insert(k, dm)
        for k, off, dim in zip(self.keys, self.offsets, self.dims, strict=True):
            delta.insert(k, d_o[off:off + dim])
        return delta

    def solve(self, lam: float = 0.0) -> gtsam.VectorValues:
        """The (damped) Gauss-Newton step of every variable."""
        return self.delta(*self.step(lam))

    def holding(self, steps: dict[int, FloatArray]) -> ReducedSystem:
        """The normal equations of the other variables with the shared variables ``steps``
        (key -> step (dim,)) held at those steps, their columns moved to the right side:
        its :meth:`step` is the others' linear conditional on them (with zero steps, the
        Gauss-Newton step with them held)."""
        idx = [self.keys.index(int(k)) for k in steps]
        held = np.concatenate([self.offsets[i] + np.arange(self.dims[i]) for i in idx])
        d_h = np.concatenate([np.asarray(steps[k], dtype=float) for k in steps])
        keep = [i for i in range(len(self.keys)) if i not in idx]
        cols = (np.concatenate([self.offsets[i] + np.arange(self.dims[i]) for i in keep])
                if keep else np.zeros(0, dtype=np.intp))
        dims = [self.dims[i] for i in keep]
        return ReducedSystem(
            self.mirror_keys, self.H_mm, self.g_m - self.H_mo[:, :, held] @ d_h,
            self.H_mo[:, :, cols], [self.keys[i] for i in keep], dims,
            np.concatenate([[0], np.cumsum(dims)[:-1]]).astype(np.intp) if dims
            else np.zeros(0, dtype=np.intp),
            self.H_oo[np.ix_(cols, cols)], self.g_o[cols] - self.H_oo[np.ix_(cols, held)] @ d_h,
            self.error)

    def shared_information(self) -> FloatArray:
        """The Schur complement ``S`` (D, D): the information of the shared variables with
        every mirror eliminated (undamped); its inverse is their joint marginal covariance.
        Checked positive definite (:class:`IndeterminateSystemError` otherwise)."""
        S, _, _ = self._eliminate(0.0)
        _check_definite(S[None], "the shared variables")
        return S

    def slice_of(self, key: int) -> slice:
        """The shared variable ``key``'s columns in ``S`` and ``g_o``."""
        i = self.keys.index(int(key))
        return slice(int(self.offsets[i]), int(self.offsets[i]) + self.dims[i])

    def covariances(self, keys: Sequence[int]) -> dict[int, FloatArray]:
        """Marginal covariance of shared variables ``keys`` (undamped), in each variable's
        GTSAM tangent (Pose3: the right tangent ``[w; v]``; see
        :func:`~mirror_factors.core.geometry.camera_frame_covariance`)."""
        S, _, _ = self._eliminate(0.0)
        cov = _solve_scaled(S, np.eye(len(S)), "the shared variables")
        out = {}
        for k in keys:
            sl = self.slice_of(k)
            out[int(k)] = 0.5 * (cov[sl, sl] + cov[sl, sl].T)
        return out


def _check_definite(H: FloatArray, what: str) -> FloatArray:
    """Raise :class:`IndeterminateSystemError` unless every (n, n) block of ``H`` (B, n, n)
    is positive definite with a condition number below 1 / MIN_RELATIVE_EIGENVALUE once
    scaled to a unit diagonal (so that the units of the variables, radians against
    millimetres 30 m away, do not count as indeterminacy); returns the scales (B, n),
    ``1 / sqrt(diag(H))``."""
    diag = np.diagonal(H, axis1=-2, axis2=-1)
    positive = (diag > 0).all(axis=-1) & np.isfinite(H).all(axis=(-2, -1))
    scale = 1.0 / np.sqrt(np.where(diag > 0, diag, 1.0))
    w = np.linalg.eigvalsh(H * scale[:, :, None] * scale[:, None, :])
    bad = ~positive | ~np.isfinite(w).all(axis=1) | (
        w[:, 0] <= MIN_RELATIVE_EIGENVALUE * np.maximum(w[:, -1], 1e-300))
    if bad.any():
        raise IndeterminateSystemError(f"indeterminate linear system: {what} "
                                       f"({int(bad.sum())} of {len(H)} block(s)) not "
                                       "determined by the data")
    return scale


def _solve_scaled(S: FloatArray, r: FloatArray, what: str) -> FloatArray:
    """``S^-1 r`` for r (D,) or (D, k), solved on the unit-diagonal scaling of S."""
    scale = _check_definite(S[None], what)[0]
    rs = r * (scale if r.ndim == 1 else scale[:, None])
    x = np.linalg.solve(S * scale[:, None] * scale[None, :], rs)
    return x * (scale if r.ndim == 1 else scale[:, None])
