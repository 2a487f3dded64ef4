"""Analytical initializer of Hesch et al.: reflected P3P, triplets, spectral clustering."""

from initializers.analytic import AnalyticSolution, analytic_solution

__all__ = ["AnalyticSolution", "analytic_solution"]
