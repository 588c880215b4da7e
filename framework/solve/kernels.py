"""Compiled (numba) kernels of the assembly, imported where they are used: importing the solver builds
nothing in numba (the vector width is chosen with the first case, gossamer.core.vector_width)."""

from __future__ import annotations

import numpy as np
from numba import njit, prange

PARALLEL_VALUES = 100_000  # values from which the scaling is shared out (benchmarks/thresholds.md)
VALUES_PER_TASK = 65_536


@njit(cache=True, parallel=True)
def scaled_into(out, values, scale, offset):
    """out[offset + i] = values[i] scale[offset + i] for every i, on the kernels' threads for large
    blocks; the sum of the products (whose finiteness says that every product is finite)."""
    n = values.size
    if n < PARALLEL_VALUES:
        return _scaled_range(out, values, scale, offset, 0, n)
    n_tasks = (n + VALUES_PER_TASK - 1) // VALUES_PER_TASK
    totals = np.zeros(n_tasks)
    for task in prange(n_tasks):
        totals[task] = _scaled_range(out, values, scale, offset, task * VALUES_PER_TASK,
                                     min((task + 1) * VALUES_PER_TASK, n))
    return totals.sum()


@njit(cache=True)
def _scaled_range(out, values, scale, offset, start, stop):
    """The values start <= i < stop of :func:`scaled_into`; the sum of their products."""
    total = 0.0
    for i in range(start, stop):
        product = values[i] * scale[offset + i]
        out[offset + i] = product
        total += product
    return total
