"""Compiled all-pairs Coulomb kernels: forces and the Jacobian action without pair arrays.

Every pair i < k of the n charged nodes is visited once: O(n^2) time, O(n)
memory (S100u has 5e7 pairs; as arrays they would take gigabytes). Pairs that
``is_near`` selects are skipped: the Coulomb term handles them with explicit
pair stencils and exact local Jacobians, so the preconditioner sees them.

With r = x_i - x_k and c = k_e q_i q_k (paper, Eq. Coulomb_Appendix):
    F_i = c r/|r|^3 = -F_k,
    K = dF_i/dx_i = c (I/|r|^3 - 3 r r^T/|r|^5),   dF_i/dx_k = -K,
so the action on a displacement d is  (dF d)_i = K (d_i - d_k) = -(dF d)_k.
Units: x in m, charges in C, forces in N, the action in N per unit of d.
"""

import numpy as np
from numba import njit


@njit(cache=True, inline="always")
def is_near(thread, along, i, k, near_same, near_across):
    """Whether pair (i, k) belongs to the explicit near block (positions along the threads)."""
    gap = abs(along[i] - along[k])
    if thread[i] == thread[k]:
        return gap <= near_same
    return gap <= near_across


@njit(cache=True)
def far_forces(x, charge, thread, along, near_same, near_across, k_e):
    """Forces (n, 3) of all pairs not near, and the closest such pair (distance, i, k)."""
    n = x.shape[0]
    f = np.zeros((n, 3))
    d_min, i_min, k_min = np.inf, -1, -1
    for i in range(n):
        xi, yi, zi = x[i, 0], x[i, 1], x[i, 2]
        fx = fy = fz = 0.0
        for k in range(i + 1, n):
            if is_near(thread, along, i, k, near_same, near_across):
                continue
            rx, ry, rz = xi - x[k, 0], yi - x[k, 1], zi - x[k, 2]
            d2 = rx * rx + ry * ry + rz * rz
            d = np.sqrt(d2)
            if d < d_min:
                d_min, i_min, k_min = d, i, k
            s = k_e * charge[i] * charge[k] / (d2 * d)
            fx += s * rx
            fy += s * ry
            fz += s * rz
            f[k, 0] -= s * rx
            f[k, 1] -= s * ry
            f[k, 2] -= s * rz
        f[i, 0] += fx
        f[i, 1] += fy
        f[i, 2] += fz
    return f, d_min, i_min, k_min


@njit(cache=True)
def far_action(x, charge, thread, along, near_same, near_across, k_e, d):
    """(dF/dx) d (n, 3) of all pairs not near, for a displacement d (n, 3)."""
    n = x.shape[0]
    y = np.zeros((n, 3))
    for i in range(n):
        xi, yi, zi = x[i, 0], x[i, 1], x[i, 2]
        dxi, dyi, dzi = d[i, 0], d[i, 1], d[i, 2]
        ax = ay = az = 0.0
        for k in range(i + 1, n):
            if is_near(thread, along, i, k, near_same, near_across):
                continue
            rx, ry, rz = xi - x[k, 0], yi - x[k, 1], zi - x[k, 2]
            ux, uy, uz = dxi - d[k, 0], dyi - d[k, 1], dzi - d[k, 2]
            inv2 = 1.0 / (rx * rx + ry * ry + rz * rz)
            c3 = k_e * charge[i] * charge[k] * inv2 * np.sqrt(inv2)
            c5 = 3.0 * c3 * inv2 * (rx * ux + ry * uy + rz * uz)
            px, py, pz = c3 * ux - c5 * rx, c3 * uy - c5 * ry, c3 * uz - c5 * rz
            ax += px
            ay += py
            az += pz
            y[k, 0] -= px
            y[k, 1] -= py
            y[k, 2] -= pz
        y[i, 0] += ax
        y[i, 1] += ay
        y[i, 2] += az
    return y
