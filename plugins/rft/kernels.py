"""Compiled (numba) kernel of the RFT drag: one fused loop over the stencils of a block.

It computes the closed form of the vectorised numpy oracle of the tests
(tests/reference/rft.py; Gray & Hancock 1955) in a different order of
floating-point operations, so the two agree to round-off
(tests/test_compiled_kernels.py). Units: positions in m, velocities in m/s,
viscosities in Pa s, forces in N, Jacobians in N/m.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from gossamer.core.threads import PARALLEL_FROM
from gossamer.core.threads import STENCILS_PER_TASK as CHUNK
from gossamer_plugins.vec3 import add, div, dot, row, store, sub


@njit(cache=True, parallel=True, error_model="numpy")
def rft_forces(x, x_old, x_tangent, nodes, c, heads, tails, dl, dt, u_air, eta_perp, d_eta,
               tangent_jacobian, jacobian):
    """RFT drag F_k = -dl_k [eta_perp v_k + (eta_par - eta_perp) t_k t_k^T v_k] and dF/dq (paper, Eq. RFT).

    nodes: (n, m) node table of the block, slot c the loaded node; the node
    tangent t = s/|s|, s = sum over the block's edges (heads[j], tails[j]
    slots) of their unit tangents, from positions ``x_tangent`` (x, or x_old
    when lagged); v = (x_c - x_old_c)/dt - u_air_k (m/s), u_air (1, 3) for
    all stencils or (n, 3), one air velocity per stencil; dl: (n,) m; eta_perp,
    d_eta = eta_par - eta_perp: Pa s. With ``tangent_jacobian`` the Jacobian
    includes dF/dt dt/dX of all block nodes. Returns F (n, 3m) in N and
    J (n, 3m, 3m) in N/m (empty (0, 3m, 3m) without ``jacobian``).
    """
    n, m = nodes.shape
    F = np.zeros((n, 3 * m))
    J = np.zeros((n if jacobian else 0, 3 * m, 3 * m))
    if n < PARALLEL_FROM:                            # too little work to share out
        _rft_forces_range(x, x_old, x_tangent, nodes, c, heads, tails, dl, dt, u_air, eta_perp, d_eta,
                          tangent_jacobian, jacobian, F, J, 0, n)
    else:
        for task in prange((n + CHUNK - 1) // CHUNK):   # each stencil's rows by one thread
            _rft_forces_range(x, x_old, x_tangent, nodes, c, heads, tails, dl, dt, u_air, eta_perp, d_eta,
                              tangent_jacobian, jacobian, F, J, task * CHUNK, min((task + 1) * CHUNK, n))
    return F, J


@njit(cache=True, error_model="numpy")
def _rft_forces_range(x, x_old, x_tangent, nodes, c, heads, tails, dl, dt, u_air, eta_perp, d_eta,
                      tangent_jacobian, jacobian, F, J, start, stop):
    """The stencils start <= k < stop of :func:`rft_forces`, into F and J."""
    n_e = heads.shape[0]
    te = np.empty((n_e, 3))
    le = np.empty(n_e)
    per_stencil = u_air.shape[0] > 1
    r0 = 3 * c
    for k in range(start, stop):
        u = row(u_air, k if per_stencil else 0)
        s = (0.0, 0.0, 0.0)
        for q in range(n_e):
            ev = sub(row(x_tangent, nodes[k, heads[q]]), row(x_tangent, nodes[k, tails[q]]))
            length = math.sqrt(dot(ev, ev))
            tq = div(ev, length)
            s = add(s, tq)
            store(te, q, tq)
            le[q] = length
        ls = math.sqrt(dot(s, s))
        t = div(s, ls)
        ic = nodes[k, c]
        v = div(sub(row(x, ic), row(x_old, ic)), dt)
        v = sub(v, u)
        tv = dot(t, v)
        for j in range(3):
            F[k, r0 + j] = -dl[k] * (eta_perp * v[j] + d_eta * tv * t[j])
        if not jacobian:
            continue
        a = dl[k] / dt
        for i in range(3):
            for j in range(3):
                J[k, r0 + i, r0 + j] = -a * ((eta_perp if i == j else 0.0) + d_eta * t[i] * t[j])
        if not tangent_jacobian:
            continue
        # dF/dt = -dl d_eta (tv I + t v^T); dt/ds = (I - t t^T)/|s|; dte/de = (I - te te^T)/|e|.
        b = dl[k] * d_eta
        for q in range(n_e):
            ch, ct = 3 * heads[q], 3 * tails[q]
            tq = row(te, q)
            for i in range(3):
                # row i of dF/dt P: -b (tv (I - t t^T) + t_i (v - (v.t) t)^T)/|s| = -b (tv I - tv t t^T)_i/|s| - ...
                DP = (-b * ((tv if i == 0 else 0.0) - tv * t[i] * t[0] + t[i] * (v[0] - tv * t[0])) / ls,
                      -b * ((tv if i == 1 else 0.0) - tv * t[i] * t[1] + t[i] * (v[1] - tv * t[1])) / ls,
                      -b * ((tv if i == 2 else 0.0) - tv * t[i] * t[2] + t[i] * (v[2] - tv * t[2])) / ls)
                dpt = dot(DP, tq)
                for j in range(3):
                    val = (DP[j] - dpt * tq[j]) / le[q]
                    J[k, r0 + i, ch + j] += val
                    J[k, r0 + i, ct + j] -= val
