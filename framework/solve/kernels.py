"""Compiled (numba) kernels of the assembly, imported where they are used: importing the solver builds
nothing in numba (the vector width is chosen with the first case, gossamer.core.vector_width)."""

from __future__ import annotations

from numba import njit, prange


@njit(cache=True, parallel=True)
def scaled_into(out, values, scale, offset):
    """out[offset + i] = values[i] scale[offset + i] for every i, on the kernels' threads; the sum of
    the products (whose finiteness says that every product is finite)."""
    total = 0.0
    for i in prange(values.size):
        product = values[i] * scale[offset + i]
        out[offset + i] = product
        total += product
    return total
