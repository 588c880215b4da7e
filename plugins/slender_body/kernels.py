"""Compiled (numba) kernels of the slender-body drag: the Stokeslet sum over all pairs of nodes.

The velocity that the forces of all other nodes induce at each node, times
8 pi mu (Lighthill 1976; the Oseen tensor S(r) = I/|r| + r r^T/|r|^3):

    out_k = sum_{j != k} S(x_k - x_j) F_j + sum_{near j} w_kj (C_kj - S(x_k - x_j)) F_j

C_kj is the Stokeslet integrated exactly over node j's cell, the half edges
from x_j to the midpoints towards its neighbours, each carrying the share
``share[j, side]`` of F_j uniformly along its length; S(x_k - x_j) F_j is
the point Stokeslet of the whole force. The weight w_kj is 1 below the
distance ``inner``, 0 beyond ``outer`` and a quintic smooth step between, so
the sum and its derivatives are continuous. A source with no neighbours
(the spider node) is a point Stokeslet at any distance.

:func:`pair_velocities` is generic in the positions' type: with complex
positions x + i h dx it returns out + i h (d out/dx) dx to round-off
(complex-step differentiation), the exact Jacobian action of the near pairs'
sum at fixed forces; :func:`stokeslet_gradient_sum` is the point sum's.
Units: positions in m, forces in N, out in N/m.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange


@njit(cache=True, inline="always", error_model="numpy")
def _half_edge_geometry(xk, xj, xn):
    """The half edge x_j -> (x_j + x_n)/2 seen from x_k: its unit tangent t, x_k's offset p normal to it,
    the integrals A0, I1, I2, I3 of 1/r, u/r^3, u^2/r^3, 1/r^3 along it (r^2 = |p|^2 + u^2), its length,
    and the distance from x_k to it (real)."""
    e0 = 0.5 * (xn[0] - xj[0])
    e1 = 0.5 * (xn[1] - xj[1])
    e2 = 0.5 * (xn[2] - xj[2])
    length = np.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
    t = (e0 / length, e1 / length, e2 / length)
    R0, R1, R2 = xk[0] - xj[0], xk[1] - xj[1], xk[2] - xj[2]
    a = R0 * t[0] + R1 * t[1] + R2 * t[2]
    p = (R0 - a * t[0], R1 - a * t[1], R2 - a * t[2])
    b2 = p[0] * p[0] + p[1] * p[1] + p[2] * p[2]
    u1, u2 = -a, length - a
    r1 = np.sqrt(b2 + u1 * u1)
    r2 = np.sqrt(b2 + u2 * u2)
    # Forms free of cancellation where the half edge lies on one side of x_k's foot point (b may vanish there).
    if u1.real >= 0.0:
        A0 = np.log((u2 + r2) / (u1 + r1))
    elif u2.real <= 0.0:
        A0 = np.log((r1 - u1) / (r2 - u2))
    else:
        A0 = np.log((u2 + r2) * (r1 - u1) / b2)
    if u1.real * u2.real > 0.0:
        I3 = (u2 * u2 - u1 * u1) / ((u2 * r1 + u1 * r2) * r1 * r2)
    else:
        I3 = (u2 / r2 - u1 / r1) / b2
    I1 = 1.0 / r1 - 1.0 / r2
    I2 = A0 - (u2 / r2 - u1 / r1)
    if u1.real <= 0.0 <= u2.real:
        d = np.sqrt(b2.real)
    else:
        d = min(r1.real, r2.real)
    return t, p, A0, I1, I2, I3, length, d


@njit(cache=True, inline="always", error_model="numpy")
def _half_edge(xk, xj, xn, g_share, Fj, out):
    """Add the velocity (times 8 pi mu) of the half edge x_j -> (x_j + x_n)/2 carrying g_share F_j, at x_k.

    Returns the distance from x_k to the half edge (real).
    """
    t, p, A0, I1, I2, I3, length, d = _half_edge_geometry(xk, xj, xn)
    s = g_share / length
    g0, g1, g2 = s * Fj[0], s * Fj[1], s * Fj[2]
    pg = p[0] * g0 + p[1] * g1 + p[2] * g2
    tg = t[0] * g0 + t[1] * g1 + t[2] * g2
    out[0] += A0 * g0 + p[0] * pg * I3 - (p[0] * tg + t[0] * pg) * I1 + t[0] * tg * I2
    out[1] += A0 * g1 + p[1] * pg * I3 - (p[1] * tg + t[1] * pg) * I1 + t[1] * tg * I2
    out[2] += A0 * g2 + p[2] * pg * I3 - (p[2] * tg + t[2] * pg) * I1 + t[2] * tg * I2
    return d


@njit(cache=True, inline="always", error_model="numpy")
def _blend(r, inner, outer):
    """1 below inner, 0 beyond outer, the quintic smooth step 1 - (10 s^3 - 15 s^4 + 6 s^5) between."""
    if r.real <= inner:
        return 1.0 + 0.0 * r
    if r.real >= outer:
        return 0.0 * r
    s = (r - inner) / (outer - inner)
    return 1.0 - s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)


CHUNK = 1024            # near pairs per parallel task
NODES_PER_TASK = 32     # targets per parallel task of the near pairs' velocities
FAST = {"fastmath": {"nsz", "arcp", "contract", "reassoc"}, "error_model": "numpy", "cache": True}


@njit(parallel=True, **FAST)
def stokeslet_sum(px, py, pz, fx, fy, fz, out):
    """out[:, k] = sum_{j != k} S(x_k - x_j) F_j, the point Stokeslets of all other nodes (N/m).

    px, py, pz: positions per component (n,) (float or complex); fx, fy, fz
    forces per component (n,) real; out (3, n) of the positions' type. Each
    row is summed by one thread in a fixed order: the same for any thread count.
    """
    n = px.shape[0]
    for k in prange(n):
        xk, yk, zk = px[k], py[k], pz[k]
        a0 = 0.0 * xk
        a1 = 0.0 * xk
        a2 = 0.0 * xk
        for j in range(n):
            rx, ry, rz = xk - px[j], yk - py[j], zk - pz[j]
            r2 = rx * rx + ry * ry + rz * rz
            if j == k:
                continue
            inv = 1.0 / np.sqrt(r2)
            c3 = (rx * fx[j] + ry * fy[j] + rz * fz[j]) * inv * inv * inv
            a0 += inv * fx[j] + c3 * rx
            a1 += inv * fy[j] + c3 * ry
            a2 += inv * fz[j] + c3 * rz
        out[0, k] = a0
        out[1, k] = a1
        out[2, k] = a2


@njit(parallel=True, cache=True, error_model="numpy")
def pair_matrices(x, target, source, neighbours, share, inner, outer, W, closest):
    """W[p] = w(r) (C - S(r)) of each near pair p (target k, source j, r = |x_k - x_j|), 3 x 3 (module docstring).

    C is the Stokeslet of j's cell integrated exactly, S(r) its point
    Stokeslet: adding W[p] F_j to the all-pairs point sum gives the blended
    kernel. x: (n, 3) real; W: (n_pairs, 3, 3); closest: (n_pairs,) the
    distance from x_k to j's cell.
    """
    n = target.shape[0]
    for task in prange((n + CHUNK - 1) // CHUNK):
        _pair_matrices_range(x, target, source, neighbours, share, inner, outer, W, closest, task * CHUNK,
                             min(n, (task + 1) * CHUNK))


@njit(cache=True, error_model="numpy")
def _pair_matrices_range(x, target, source, neighbours, share, inner, outer, W, closest, first, stop):
    """The pairs first <= p < stop of :func:`pair_matrices`."""
    for p in range(first, stop):
        k, j = target[p], source[p]
        xk = (x[k, 0], x[k, 1], x[k, 2])
        xj = (x[j, 0], x[j, 1], x[j, 2])
        R = (xk[0] - xj[0], xk[1] - xj[1], xk[2] - xj[2])
        r = np.sqrt(R[0] * R[0] + R[1] * R[1] + R[2] * R[2])
        w = _blend(r, inner, outer)
        inv = 1.0 / r
        inv3 = inv * inv * inv
        for a in range(3):
            for b in range(3):
                W[p, a, b] = -w * ((inv if a == b else 0.0) + R[a] * R[b] * inv3)
        best = np.inf
        for side in range(2):
            m = neighbours[j, side]
            if m < 0:
                continue
            t, q, A0, I1, I2, I3, length, d = _half_edge_geometry(xk, xj, (x[m, 0], x[m, 1], x[m, 2]))
            best = min(best, d)
            c = w * share[j, side] / length
            for a in range(3):
                for b in range(3):
                    W[p, a, b] += c * ((A0 if a == b else 0.0) + q[a] * q[b] * I3
                                       - (q[a] * t[b] + t[a] * q[b]) * I1 + t[a] * t[b] * I2)
        closest[p] = best


@njit(parallel=True, cache=True, error_model="numpy")
def pair_velocities(x, start, source, neighbours, share, inner, outer, F, out):
    """out[k] += sum over k's near pairs of w(r) (C - S(r)) F_j, computed afresh (x float or complex).

    The complex-step pass of the Jacobian action: with x + i h dx its
    imaginary part is h d/dx of the near pairs' velocity at fixed F.
    """
    n = start.shape[0] - 1
    for task in prange((n + NODES_PER_TASK - 1) // NODES_PER_TASK):
        _pair_velocities_range(x, start, source, neighbours, share, inner, outer, F, out, task * NODES_PER_TASK,
                               min(n, (task + 1) * NODES_PER_TASK))


@njit(cache=True, error_model="numpy")
def _pair_velocities_range(x, start, source, neighbours, share, inner, outer, F, out, first, stop):
    """The targets first <= k < stop of :func:`pair_velocities`."""
    for k in range(first, stop):
        xk = (x[k, 0], x[k, 1], x[k, 2])
        acc = np.zeros(3, dtype=out.dtype)
        cell = np.zeros(3, dtype=out.dtype)
        for p in range(start[k], start[k + 1]):
            j = source[p]
            xj = (x[j, 0], x[j, 1], x[j, 2])
            Fj = (F[j, 0], F[j, 1], F[j, 2])
            R0, R1, R2 = xk[0] - xj[0], xk[1] - xj[1], xk[2] - xj[2]
            r = np.sqrt(R0 * R0 + R1 * R1 + R2 * R2)
            w = _blend(r, inner, outer)
            inv = 1.0 / r
            c3 = (R0 * Fj[0] + R1 * Fj[1] + R2 * Fj[2]) * inv * inv * inv
            cell[0] = -(inv * Fj[0] + c3 * R0)
            cell[1] = -(inv * Fj[1] + c3 * R1)
            cell[2] = -(inv * Fj[2] + c3 * R2)
            for side in range(2):
                m = neighbours[j, side]
                if m >= 0:
                    _half_edge(xk, xj, (x[m, 0], x[m, 1], x[m, 2]), share[j, side], Fj, cell)
            acc[0] += w * cell[0]
            acc[1] += w * cell[1]
            acc[2] += w * cell[2]
        out[k, 0] += acc[0]
        out[k, 1] += acc[1]
        out[k, 2] += acc[2]


@njit(parallel=True, **FAST)
def stokeslet_gradient_sum(px, py, pz, fx, fy, fz, dx, dy, dz, out):
    """out[:, k] = sum_{j != k} (d/dr S(r) F_j) (dx_k - dx_j), r = x_k - x_j: the point sum's derivative.

    d(S F) = [F (-r.u) + u (r.F) + r (u.F)]/|r|^3 - 3 r (r.F)(r.u)/|r|^5 for u = dx_k - dx_j.
    """
    n = px.shape[0]
    for k in prange(n):
        xk, yk, zk = px[k], py[k], pz[k]
        uk0, uk1, uk2 = dx[k], dy[k], dz[k]
        a0 = 0.0
        a1 = 0.0
        a2 = 0.0
        for j in range(n):
            if j == k:
                continue
            rx, ry, rz = xk - px[j], yk - py[j], zk - pz[j]
            u0, u1, u2 = uk0 - dx[j], uk1 - dy[j], uk2 - dz[j]
            inv = 1.0 / np.sqrt(rx * rx + ry * ry + rz * rz)
            inv2 = inv * inv
            inv3 = inv2 * inv
            ru = rx * u0 + ry * u1 + rz * u2
            rF = rx * fx[j] + ry * fy[j] + rz * fz[j]
            uF = u0 * fx[j] + u1 * fy[j] + u2 * fz[j]
            c = -3.0 * rF * ru * inv2
            a0 += (-ru * fx[j] + u0 * rF + rx * uF + c * rx) * inv3
            a1 += (-ru * fy[j] + u1 * rF + ry * uF + c * ry) * inv3
            a2 += (-ru * fz[j] + u2 * rF + rz * uF + c * rz) * inv3
        out[0, k] = a0
        out[1, k] = a1
        out[2, k] = a2


@njit(parallel=True, cache=True, error_model="numpy")
def apply_pairs(start, source, W, F, out):
    """out[k] += sum over k's pairs p (start[k] <= p < start[k + 1]) of W[p] F[source[p]]."""
    n = start.shape[0] - 1
    for k in prange(n):
        a0 = out[k, 0]
        a1 = out[k, 1]
        a2 = out[k, 2]
        for p in range(start[k], start[k + 1]):
            j = source[p]
            f0, f1, f2 = F[j, 0], F[j, 1], F[j, 2]
            a0 += W[p, 0, 0] * f0 + W[p, 0, 1] * f1 + W[p, 0, 2] * f2
            a1 += W[p, 1, 0] * f0 + W[p, 1, 1] * f1 + W[p, 1, 2] * f2
            a2 += W[p, 2, 0] * f0 + W[p, 2, 1] * f1 + W[p, 2, 2] * f2
        out[k, 0] = a0
        out[k, 1] = a1
        out[k, 2] = a2
