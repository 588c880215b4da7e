"""Coulomb's far pairs by plain double loops: the oracle of the all-pairs kernels, the tree and the ring rows.

``far_forces`` and ``far_action`` visit every pair (i < k) that is not near
(``is_near``) once: F_i = k_e q_i q_k r/|r|^3 (N) and its Jacobian applied to d.
"""

import numpy as np
from numba import njit

from gossamer_plugins.coulomb.direct import FAST
from gossamer_plugins.coulomb.near import is_near


@njit(**FAST)
def far_forces(x, charge, thread, along, near_same, near_across, adjacent, spider_layers, k_e):
    """Forces (n, 3) of all pairs not near, and the closest such pair (distance, i, k)."""
    n = x.shape[0]
    f = np.zeros((n, 3))
    d_min, i_min, k_min = np.inf, -1, -1
    for i in range(n):
        xi, yi, zi = x[i, 0], x[i, 1], x[i, 2]
        fx = fy = fz = 0.0
        for k in range(i + 1, n):
            if is_near(thread, along, i, k, near_same, near_across, adjacent, spider_layers):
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


@njit(**FAST)
def far_action(x, charge, thread, along, near_same, near_across, adjacent, spider_layers, k_e, d):
    """(dF/dx) d (n, 3) of all pairs not near, for a displacement d (n, 3)."""
    n = x.shape[0]
    y = np.zeros((n, 3))
    for i in range(n):
        xi, yi, zi = x[i, 0], x[i, 1], x[i, 2]
        dxi, dyi, dzi = d[i, 0], d[i, 1], d[i, 2]
        ax = ay = az = 0.0
        for k in range(i + 1, n):
            if is_near(thread, along, i, k, near_same, near_across, adjacent, spider_layers):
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
