"""Analytical initializer of Hesch et al.: reflected P3P, triplets, spectral clustering."""

from initializers.analytic import AnalyticSolution, InitializerDiagnostics, analytic_solution

__all__ = ["AnalyticSolution", "InitializerDiagnostics", "analytic_solution"]
