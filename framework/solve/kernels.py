"""Compiled (numba) kernels of the assembly, imported where they are used: importing the solver builds
nothing in numba (the vector width is chosen with the first case, gossamer.core.vector_width)."""

from __future__ import annotations

from numba import njit, prange


PARALLEL_VALUES = 100_000  # values from which the scaling is shared out (benchmarks/thresholds.md)


@njit(cache=True, parallel=True)
def scaled_into(out, values, scale, offset):
    """out[offset + i] = values[i] scale[offset + i] for every i, on the kernels' threads for large
    blocks; the sum of the products (whose finiteness says that every product is finite)."""
    total = 0.0
    if values.size < PARALLEL_VALUES:
        for i in range(values.size):
            product = values[i] * scale[offset + i]
            out[offset + i] = product
            total += product
        return total
    for i in prange(values.size):
        product = values[i] * scale[offset + i]
        out[offset + i] = product
        total += product
    return total
