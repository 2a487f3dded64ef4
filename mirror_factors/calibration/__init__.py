"""Standalone calibration: observations, the problem as a graph, the pipeline, results."""
