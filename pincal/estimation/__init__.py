"""Least squares over residual blocks.

The stacked problem and its block protocol, Gaussian and workspace prior rows, the solvers,
the identifiability analysis and the uncertainty.
"""
