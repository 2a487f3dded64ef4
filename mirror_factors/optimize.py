"""Levenberg-Marquardt driven from Python over GTSAM's own linearise / solve / retract.

Why not ``gtsam.LevenbergMarquardtOptimizer``: it works with these factors, but inside it
every Python factor callback receives the optimizer's internal ``Values``, which the bindings
copy on each call (the argument is not a Python-owned object), so one iteration costs
O(factors x variables): 0.4 s per iteration at 1000 images, 1.5 s at 2000. Here the Values
are Python-owned, nothing is copied, and an iteration is linear in the number of images.
The linear algebra (elimination, ordering) is still GTSAM's; the mirror image factors are
evaluated for all images at once (:mod:`mirror_factors.batch`).
"""

from __future__ import annotations

import gtsam
import numpy as np

from mirror_factors.batch import BatchedGraph


def _damped(linear: gtsam.GaussianFactorGraph, dims: dict[int, int],
            lam: float) -> gtsam.GaussianFactorGraph:
    damped = linear.clone()
    for key, dim in dims.items():
        damped.add(gtsam.JacobianFactor(key, np.sqrt(lam) * np.eye(dim), np.zeros(dim),
                                        gtsam.noiseModel.Unit.Create(dim)))
    return damped


def levenberg_marquardt(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values,
                        max_iterations: int = 100, relative_tol: float = 1e-10,
                        absolute_tol: float = 1e-12, lambda_initial: float = 1e-5,
                        lambda_max: float = 1e10, batched: BatchedGraph | None = None
                        ) -> tuple[gtsam.Values, int]:
    """Minimise ``graph.error``; returns the values and the number of accepted steps.

    The graph's mirror factors are evaluated in bulk: ``batched``, a :class:`BatchedGraph`
    of ``graph`` already built, or one made here.

    Damping ``lambda * I`` on every variable's tangent (GTSAM's default, non-diagonal
    damping), lambda divided by 10 after an accepted step and multiplied by 10 after a
    rejected one or an indeterminate linear system. Stops on relative or absolute decrease
    below the tolerances; raises GTSAM's error if no step could ever be solved.
    """
    evaluator = BatchedGraph(graph) if batched is None else batched
    error = evaluator.error(values)
    dims = {int(key): int(dim) for key, dim in values.dims().items()}
    lam = lambda_initial
    iterations = 0
    for _ in range(max_iterations):
        linear = evaluator.linearize(values)
        accepted = False
        failure: RuntimeError | None = None
        while lam <= lambda_max:
            try:
                delta = _damped(linear, dims, lam).optimize()
            except RuntimeError as e:  # indeterminate at this damping: damp more, as GTSAM
                failure = e
                lam *= 10.0
                continue
            candidate = values.retract(delta)
            new_error = evaluator.error(candidate)
            if np.isfinite(new_error) and new_error <= error:
                accepted = True
                break
            lam *= 10.0
        if not accepted:
            if failure is not None and iterations == 0:
                raise failure
            break
        decrease = error - new_error
        values, error = candidate, new_error
        iterations += 1
        lam = max(lam / 10.0, 1e-12)
        if error <= absolute_tol or decrease <= relative_tol * max(error, 1e-300):
            break
    return values, iterations
