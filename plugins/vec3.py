"""Compiled 3-vector helpers shared by the kernels (numba, inlined).

3-vectors are tuples inside the kernels: loaded once, kept in registers, stored once
(helpers that take array rows and store into scratch arrays were several times slower).
"""

from numba import njit


@njit(cache=True, inline="always", error_model="numpy")
def row(a, k):
    return (a[k, 0], a[k, 1], a[k, 2])


@njit(cache=True, inline="always", error_model="numpy")
def sub(a, b):
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


@njit(cache=True, inline="always", error_model="numpy")
def add(a, b):
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


@njit(cache=True, inline="always", error_model="numpy")
def div(a, s):
    return (a[0] / s, a[1] / s, a[2] / s)


@njit(cache=True, inline="always", error_model="numpy")
def dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@njit(cache=True, inline="always", error_model="numpy")
def cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


@njit(cache=True, inline="always", error_model="numpy")
def store(out, k, a):
    out[k, 0] = a[0]
    out[k, 1] = a[1]
    out[k, 2] = a[2]
