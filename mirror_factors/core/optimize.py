"""Levenberg-Marquardt driven from Python over GTSAM's own linearise / solve / retract.

Why not ``gtsam.LevenbergMarquardtOptimizer``: it works with these factors, but inside it
every Python factor callback receives the optimizer's internal ``Values``, which the bindings
copy on each call (the argument is not a Python-owned object), so one iteration costs
O(factors x variables): 0.4 s per iteration at 1000 images, 1.5 s at 2000. Here the Values
are Python-owned, nothing is copied, and an iteration is linear in the number of images.
The mirror factors are linearised for all images at once
(:class:`~mirror_factors.core.batch.BatchedGraph`); a standalone calibration's mirrors are
eliminated in bulk (:mod:`~mirror_factors.core.schur`), any other graph by GTSAM.

Parameters are GTSAM's own ``gtsam.LevenbergMarquardtParams`` (max iterations, relative
and absolute error tolerances, initial lambda, lambda factor and bounds); the result says
why the optimizer stopped instead of raising or stopping silently.
"""

from __future__ import annotations

import enum
from collections.abc import Callable
from dataclasses import dataclass

import gtsam
import numpy as np

from mirror_factors.core.batch import BatchedGraph
from mirror_factors.core.factors import unit_noise
from mirror_factors.errors import first_line


class Status(enum.Enum):
    """Why :func:`levenberg_marquardt` stopped."""

    CONVERGED = "converged"  # the decrease fell below a tolerance
    MAX_ITERATIONS = "max_iterations"
    NO_DECREASE = "no_decrease"  # no damping up to lambda's upper bound lowered the error
    INDETERMINATE = "indeterminate"  # the linear system could not be solved at any damping


@dataclass(frozen=True)
class OptimizerResult:
    """The optimized ``values``, accepted ``iterations``, ``error`` (``graph.error``) before
    and after, the ``status`` and, for an indeterminate system, GTSAM's first message line."""

    values: gtsam.Values
    iterations: int
    initial_error: float
    error: float
    status: Status
    message: str = ""

    @property
    def succeeded(self) -> bool:
        """Whether the linear system could be solved (every status but INDETERMINATE)."""
        return self.status is not Status.INDETERMINATE

    def __repr__(self) -> str:
        """One short line (the values, possibly 100 000 variables, by their count only)."""
        message = f", message={self.message!r}" if self.message else ""
        return (f"OptimizerResult(status={self.status.value}, iterations={self.iterations}, "
                f"error {self.initial_error:.6g} -> {self.error:.6g}, "
                f"{self.values.size()} values{message})")


def default_params(max_iterations: int = 100, relative_tol: float = 1e-10
                   ) -> gtsam.LevenbergMarquardtParams:
    """GTSAM's parameters with this module's defaults: lambda 1e-5 (x10 / /10, at most
    1e10), absolute tolerance 1e-12."""
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(max_iterations)
    params.setRelativeErrorTol(relative_tol)
    params.setAbsoluteErrorTol(1e-12)
    params.setlambdaInitial(1e-5)
    params.setlambdaFactor(10.0)
    params.setlambdaUpperBound(1e10)
    params.setlambdaLowerBound(1e-12)
    return params


def _damped(linear: gtsam.GaussianFactorGraph, dims: dict[int, int],
            lam: float) -> gtsam.GaussianFactorGraph:
    """``linear`` (its factors shared, not copied) and ``lambda * I`` on every variable."""
    damped = gtsam.GaussianFactorGraph()
    damped.push_back(linear)
    for key, dim in dims.items():
        damped.push_back(gtsam.JacobianFactor(key, np.sqrt(lam) * np.eye(dim), np.zeros(dim),
                                              unit_noise(dim)))
    return damped


def levenberg_marquardt(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values,
                        params: gtsam.LevenbergMarquardtParams | None = None,
                        batched: BatchedGraph | None = None,
                        on_iteration: Callable[[int, float], object] | None = None,
                        ordering: gtsam.Ordering | None = None) -> OptimizerResult:
    """Minimise ``graph.error`` from ``values``.

    ``params``: GTSAM's LM parameters (:func:`default_params` when None); the damping is
    ``lambda * I`` on every variable's tangent (GTSAM's default, non-diagonal damping),
    divided by ``lambdaFactor`` after an accepted step and multiplied by it after a rejected
    one or an indeterminate linear system. ``batched``: a :class:`BatchedGraph` of ``graph``
    already built, or one is made here. ``on_iteration(iteration, error)`` is called after
    every accepted step (progress display).

    Each step solves the damped normal equations with the mirrors eliminated in bulk
    (:meth:`BatchedGraph.reduced <mirror_factors.core.batch.BatchedGraph.reduced>`) where
    that applies, else by GTSAM's sequential elimination of the damped linear graph in
    ``ordering`` (by default :meth:`~mirror_factors.core.batch.BatchedGraph.
    elimination_ordering`, computed once per run); giving ``ordering`` forces GTSAM's path.
    """
    params = default_params() if params is None else params
    evaluator = BatchedGraph(graph) if batched is None else batched
    dims: dict[int, int] | None = None  # the sparse path's damping, made when needed
    bulk = ordering is None  # an explicit ordering asks for GTSAM's sparse elimination
    # the bulk system of a point carries its error: a candidate is evaluated and linearised
    # in one pass, and an accepted one is not linearised again
    reduced = evaluator.reduced(values) if bulk else None
    error = initial_error = reduced.error if reduced is not None else evaluator.error(values)
    lam, factor = params.getlambdaInitial(), params.getlambdaFactor()
    iterations = 0
    status = Status.MAX_ITERATIONS
    message = ""
    for _ in range(params.getMaxIterations()):
        linear = evaluator.linearize(values) if reduced is None else None
        next_reduced = None
        accepted = False
        while lam <= params.getlambdaUpperBound():
            try:
                if reduced is not None:
                    delta = reduced.solve(lam)
                else:
                    if dims is None:
                        dims = {int(key): int(dim) for key, dim in values.dims().items()}
                    damped = _damped(linear, dims, lam)
                    if ordering is None:  # the structure does not change: one per run
                        ordering = evaluator.elimination_ordering(damped)
                    delta = damped.eliminateSequential(ordering).optimize()
            except RuntimeError as e:  # indeterminate at this damping: damp more, as GTSAM
                message = message or first_line(e) or type(e).__name__
                lam *= factor
                continue
            candidate = values.retract(delta)
            next_reduced = evaluator.reduced(candidate) if reduced is not None else None
            new_error = (next_reduced.error if next_reduced is not None
                         else evaluator.error(candidate))
            if np.isfinite(new_error) and new_error <= error:
                accepted = True
                break
            lam *= factor
        if not accepted:
            status = (Status.INDETERMINATE if message and iterations == 0
                      else Status.NO_DECREASE)
            break
        decrease = error - new_error
        values, error, reduced = candidate, new_error, next_reduced
        iterations += 1
        if on_iteration is not None:
            on_iteration(iterations, float(error))
        lam = max(lam / factor, params.getlambdaLowerBound())
        if (error <= params.getAbsoluteErrorTol()
                or decrease <= params.getRelativeErrorTol() * max(error, 1e-300)):
            status = Status.CONVERGED
            break
    return OptimizerResult(values, iterations, float(initial_error), float(error), status,
                           message if status is Status.INDETERMINATE else "")
