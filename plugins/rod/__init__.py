"""Discrete Elastic Rods: the force term and its compiled kernels."""
