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

:func:`pair_derivatives` is the near pairs' sum differentiated along a
displacement at fixed forces, forward mode: every quantity of the closed
forms carries its derivative (the exact Jacobian action, to round-off);
:func:`stokeslet_action_sum` adds the point sum's to the point sum of other forces, in one pass.
Units: positions in m, forces in N, out in N/m.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

# The near pairs' closed forms: fused multiply-adds and reciprocals, but no reassociation, so the forms free of
# cancellation stay as written.
NEAR = {"fastmath": {"nsz", "arcp", "contract"}, "error_model": "numpy", "cache": True}


@njit(inline="always", **NEAR)
def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@njit(inline="always", **NEAR)
def _half_edge_integrals(R, dR, r, dr, t, dt, length, dlength):
    """The half edge from x_j along the unit tangent t, ``length`` long, seen from x_k = x_j + R (r = |R|):
    x_k's offset p normal to it, the integrals A0, I1, I2, I3 of 1/r, u/r^3, u^2/r^3, 1/r^3 along it
    (r^2 = |p|^2 + u^2) and the distance from x_k to it; then the derivatives of the first five along
    the displacements dR of R and dt, dlength of the half edge (dr = d|R|; zero displacements: the
    compiler drops them)."""
    a = _dot(R, t)
    da = _dot(dR, t) + _dot(R, dt)
    p = (R[0] - a * t[0], R[1] - a * t[1], R[2] - a * t[2])
    dp = (dR[0] - da * t[0] - a * dt[0], dR[1] - da * t[1] - a * dt[1], dR[2] - da * t[2] - a * dt[2])
    b2 = _dot(p, p)
    db2 = 2.0 * _dot(p, dp)
    # The half edge starts at x_j: its near end is r from x_k.
    u1, u2 = -a, length - a
    du1, du2 = -da, dlength - da
    r1, dr1 = r, dr
    r2 = np.sqrt(b2 + u2 * u2)
    dr2 = (0.5 * db2 + u2 * du2) / r2
    # Forms free of cancellation where the half edge lies on one side of x_k's foot point (b may vanish there).
    if u1 >= 0.0:
        A0 = np.log((u2 + r2) / (u1 + r1))
        dA0 = (du2 + dr2) / (u2 + r2) - (du1 + dr1) / (u1 + r1)
    elif u2 <= 0.0:
        A0 = np.log((r1 - u1) / (r2 - u2))
        dA0 = (dr1 - du1) / (r1 - u1) - (dr2 - du2) / (r2 - u2)
    else:
        A0 = np.log((u2 + r2) * (r1 - u1) / b2)
        dA0 = (du2 + dr2) / (u2 + r2) + (dr1 - du1) / (r1 - u1) - db2 / b2
    inv1, inv2 = 1.0 / r1, 1.0 / r2
    ends = u2 * inv2 - u1 * inv1
    dends = (du2 - u2 * dr2 * inv2) * inv2 - (du1 - u1 * dr1 * inv1) * inv1
    if u1 * u2 > 0.0:
        den = (u2 * r1 + u1 * r2) * r1 * r2
        dden = ((du2 * r1 + u2 * dr1 + du1 * r2 + u1 * dr2) * r1 * r2
                + (u2 * r1 + u1 * r2) * (dr1 * r2 + r1 * dr2))
        I3 = (u2 * u2 - u1 * u1) / den
        dI3 = (2.0 * (u2 * du2 - u1 * du1) - I3 * dden) / den
    else:
        I3 = ends / b2
        dI3 = (dends - I3 * db2) / b2
    I1 = inv1 - inv2
    dI1 = dr2 * inv2 * inv2 - dr1 * inv1 * inv1
    I2 = A0 - ends
    dI2 = dA0 - dends
    if u1 <= 0.0 <= u2:
        d = np.sqrt(b2)
    else:
        d = min(r1, r2)
    return (p, A0, I1, I2, I3, d), (dp, dA0, dI1, dI2, dI3)


@njit(inline="always", **NEAR)
def _half_edge_tangent(xj, xn, dj, dn):
    """The half edge x_j -> (x_j + x_n)/2: its unit tangent t and length, and their derivatives along the
    displacements dj, dn."""
    e = (0.5 * (xn[0] - xj[0]), 0.5 * (xn[1] - xj[1]), 0.5 * (xn[2] - xj[2]))
    de = (0.5 * (dn[0] - dj[0]), 0.5 * (dn[1] - dj[1]), 0.5 * (dn[2] - dj[2]))
    length = np.sqrt(_dot(e, e))
    dlength = _dot(e, de) / length
    t = (e[0] / length, e[1] / length, e[2] / length)
    dt = ((de[0] - t[0] * dlength) / length, (de[1] - t[1] * dlength) / length, (de[2] - t[2] * dlength) / length)
    return t, length, dt, dlength


@njit(inline="always", **NEAR)
def _half_edge(R, dR, r, dr, t, dt, length, dlength, g_share, Fj, out, dout):
    """Add the velocity (times 8 pi mu) at x_k = x_j + R of the half edge from x_j along t carrying g_share
    F_j to out, and its derivative along dR, dt, dlength at fixed F_j to dout (_half_edge_integrals)."""
    (p, A0, I1, I2, I3, _), (dp, dA0, dI1, dI2, dI3) = _half_edge_integrals(R, dR, r, dr, t, dt, length,
                                                                              dlength)
    s = g_share / length
    ds = -s * dlength / length
    g = (s * Fj[0], s * Fj[1], s * Fj[2])
    dg = (ds * Fj[0], ds * Fj[1], ds * Fj[2])
    pg, tg = _dot(p, g), _dot(t, g)
    dpg = _dot(dp, g) + _dot(p, dg)
    dtg = _dot(dt, g) + _dot(t, dg)
    for i in range(3):
        out[i] += A0 * g[i] + p[i] * pg * I3 - (p[i] * tg + t[i] * pg) * I1 + t[i] * tg * I2
        dout[i] += (dA0 * g[i] + A0 * dg[i] + (dp[i] * pg + p[i] * dpg) * I3 + p[i] * pg * dI3
                    - (dp[i] * tg + p[i] * dtg + dt[i] * pg + t[i] * dpg) * I1 - (p[i] * tg + t[i] * pg) * dI1
                    + (dt[i] * tg + t[i] * dtg) * I2 + t[i] * tg * dI2)


@njit(inline="always", **NEAR)
def _blend(r, inner, outer):
    """(w, dw/dr): 1 below inner, 0 beyond outer, the quintic smooth step 1 - (10 s^3 - 15 s^4 + 6 s^5) between."""
    if r <= inner:
        return 1.0, 0.0
    if r >= outer:
        return 0.0, 0.0
    s = (r - inner) / (outer - inner)
    return 1.0 - s * s * s * (10.0 - 15.0 * s + 6.0 * s * s), -30.0 * s * s * (1.0 - s) * (1.0 - s) / (outer - inner)


ZERO = (0.0, 0.0, 0.0)
CHUNK = 1024            # near pairs per parallel task
NODES_PER_TASK = 32     # targets per parallel task of the near pairs' derivatives
FAST = {"fastmath": {"nsz", "arcp", "contract", "reassoc"}, "error_model": "numpy", "cache": True}


@njit(parallel=True, **FAST)
def stokeslet_sum(px, py, pz, fx, fy, fz, out):
    """out[:, k] = sum_{j != k} S(x_k - x_j) F_j, the point Stokeslets of all other nodes (N/m).

    px, py, pz: positions per component (n,); fx, fy, fz forces per component
    (n,); out (3, n). Each row is summed by one thread in a fixed order: the
    same for any thread count.
    """
    n = px.shape[0]
    for k in prange(n):
        xk, yk, zk = px[k], py[k], pz[k]
        a0 = a1 = a2 = 0.0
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


# Partners per single-precision partial sum of stokeslet_sum_single (then added in double precision).
PARTIAL = 256


@njit(parallel=True, **FAST)
def stokeslet_sum_single(hx, hy, hz, lx, ly, lz, fx, fy, fz, out):
    """:func:`stokeslet_sum` in single precision, about 2x faster: out (3, n) float64, in the units below.

    Positions as float32 high and low parts about their centre in units of their span
    (``coulomb.direct.high_low``), so a pair's r = (h_k - h_j) + (l_k - l_j) errs by eps |r|, not eps |x|;
    forces float32 in units of their largest. out times F_max/span is the sum in N/m. Each row adds its
    pairs in float32 over PARTIAL partners at a time, and those partial sums in float64. Every row is
    summed by one thread in a fixed order: the same for any thread count.
    """
    n = hx.shape[0]
    zero, one = np.float32(0.0), np.float32(1.0)
    for k in prange(n):
        xk, yk, zk, xl, yl, zl = hx[k], hy[k], hz[k], lx[k], ly[k], lz[k]
        a0 = a1 = a2 = 0.0
        for first in range(0, n, PARTIAL):
            stop = min(first + PARTIAL, n)
            # As slices, indexed from 0: the compiler then vectorises the loop.
            jx, jy, jz, jxl, jyl, jzl = hx[first:stop], hy[first:stop], hz[first:stop], lx[first:stop], \
                ly[first:stop], lz[first:stop]
            gx, gy, gz = fx[first:stop], fy[first:stop], fz[first:stop]
            own = k - first
            b0 = b1 = b2 = zero
            for j in range(stop - first):
                rx = (xk - jx[j]) + (xl - jxl[j])
                ry = (yk - jy[j]) + (yl - jyl[j])
                rz = (zk - jz[j]) + (zl - jzl[j])
                inv = one / np.sqrt(rx * rx + ry * ry + rz * rz) if j != own else zero
                c3 = (rx * gx[j] + ry * gy[j] + rz * gz[j]) * inv * inv * inv
                b0 += inv * gx[j] + c3 * rx
                b1 += inv * gy[j] + c3 * ry
                b2 += inv * gz[j] + c3 * rz
            a0 += b0
            a1 += b1
            a2 += b2
        out[0, k] = a0
        out[1, k] = a1
        out[2, k] = a2


@njit(parallel=True, **NEAR)
def pair_matrices(x, target, source, neighbours, share, inner, outer, W, closest):
    """W[p] = w(r) (C - S(r)) of each near pair p (target k, source j, r = |x_k - x_j|), 3 x 3 (module docstring).

    C is the Stokeslet of j's cell integrated exactly, S(r) its point
    Stokeslet: adding W[p] F_j to the all-pairs point sum gives the blended
    kernel. x: (n, 3) real; W: (n_pairs, 3, 3); closest: (n_pairs,) the
    distance from x_k to j's cell.
    """
    n = target.shape[0]
    tangent, length = np.zeros((x.shape[0], 2, 3)), np.ones((x.shape[0], 2))
    _half_edge_tangents(x, np.zeros_like(x), neighbours, tangent, np.zeros((x.shape[0], 2, 3)), length,
                        np.zeros((x.shape[0], 2)))   # at no displacement: the derivatives are not needed
    for task in prange((n + CHUNK - 1) // CHUNK):
        _pair_matrices_range(x, target, source, neighbours, share, inner, outer, tangent, length, W, closest,
                             task * CHUNK, min(n, (task + 1) * CHUNK))


@njit(**NEAR)
def _pair_matrices_range(x, target, source, neighbours, share, inner, outer, tangent, length, W, closest, first,
                         stop):
    """The pairs first <= p < stop of :func:`pair_matrices`, with the sources' half-edge tangents and lengths
    (_half_edge_tangents)."""
    for p in range(first, stop):
        k, j = target[p], source[p]
        xk = (x[k, 0], x[k, 1], x[k, 2])
        xj = (x[j, 0], x[j, 1], x[j, 2])
        R = (xk[0] - xj[0], xk[1] - xj[1], xk[2] - xj[2])
        r = np.sqrt(R[0] * R[0] + R[1] * R[1] + R[2] * R[2])
        w, _ = _blend(r, inner, outer)
        inv = 1.0 / r
        inv3 = inv * inv * inv
        for a in range(3):
            for b in range(3):
                W[p, a, b] = -w * ((inv if a == b else 0.0) + R[a] * R[b] * inv3)
        best = np.inf
        for side in range(2):
            if neighbours[j, side] < 0:
                continue
            t = (tangent[j, side, 0], tangent[j, side, 1], tangent[j, side, 2])
            (q, A0, I1, I2, I3, d), _ = _half_edge_integrals(R, ZERO, r, 0.0, t, ZERO, length[j, side], 0.0)
            best = min(best, d)
            c = w * share[j, side] / length[j, side]
            for a in range(3):
                for b in range(3):
                    W[p, a, b] += c * ((A0 if a == b else 0.0) + q[a] * q[b] * I3
                                       - (q[a] * t[b] + t[a] * q[b]) * I1 + t[a] * t[b] * I2)
        closest[p] = best


@njit(parallel=True, **NEAR)
def pair_derivatives(x, dx, start, source, neighbours, share, inner, outer, F, out):
    """out[k] += d/dx (sum over k's near pairs of w(r) (C - S(r)) F_j) dx at fixed F: the near pairs'
    part of the Jacobian action (N/m per unit of dx, m)."""
    n = start.shape[0] - 1
    tangent, dtangent = np.zeros((n, 2, 3)), np.zeros((n, 2, 3))
    length, dlength = np.ones((n, 2)), np.zeros((n, 2))
    _half_edge_tangents(x, dx, neighbours, tangent, dtangent, length, dlength)
    for task in prange((n + NODES_PER_TASK - 1) // NODES_PER_TASK):
        _pair_derivatives_range(x, dx, start, source, neighbours, share, inner, outer, F, tangent, dtangent,
                                length, dlength, out, task * NODES_PER_TASK, min(n, (task + 1) * NODES_PER_TASK))


@njit(**NEAR)
def _half_edge_tangents(x, dx, neighbours, tangent, dtangent, length, dlength):
    """Every node's half edges' unit tangents (n, 2, 3) and lengths (n, 2), and their derivatives along dx,
    into the arrays given (_half_edge_tangent; sides without a neighbour are left as they are)."""
    for j in range(x.shape[0]):
        for side in range(2):
            m = neighbours[j, side]
            if m >= 0:
                t, le, dt, dle = _half_edge_tangent((x[j, 0], x[j, 1], x[j, 2]), (x[m, 0], x[m, 1], x[m, 2]),
                                                    (dx[j, 0], dx[j, 1], dx[j, 2]), (dx[m, 0], dx[m, 1], dx[m, 2]))
                for i in range(3):
                    tangent[j, side, i], dtangent[j, side, i] = t[i], dt[i]
                length[j, side], dlength[j, side] = le, dle


@njit(**NEAR)
def _pair_derivatives_range(x, dx, start, source, neighbours, share, inner, outer, F, tangent, dtangent, length,
                            dlength, out, first, stop):
    """The targets first <= k < stop of :func:`pair_derivatives`."""
    cell, dcell, acc = np.zeros(3), np.zeros(3), np.zeros(3)
    for k in range(first, stop):
        acc[:] = 0.0
        for p in range(start[k], start[k + 1]):
            j = source[p]
            R = (x[k, 0] - x[j, 0], x[k, 1] - x[j, 1], x[k, 2] - x[j, 2])
            dR = (dx[k, 0] - dx[j, 0], dx[k, 1] - dx[j, 1], dx[k, 2] - dx[j, 2])
            Fj = (F[j, 0], F[j, 1], F[j, 2])
            r = np.sqrt(_dot(R, R))
            inv = 1.0 / r
            dr = _dot(R, dR) * inv
            w, dw_dr = _blend(r, inner, outer)
            dinv = -dr * inv * inv
            RF = _dot(R, Fj)
            c3 = RF * inv * inv * inv
            dc3 = _dot(dR, Fj) * inv * inv * inv + 3.0 * RF * inv * inv * dinv
            for i in range(3):
                cell[i] = -(inv * Fj[i] + c3 * R[i])
                dcell[i] = -(dinv * Fj[i] + dc3 * R[i] + c3 * dR[i])
            for side in range(2):
                if neighbours[j, side] >= 0:
                    _half_edge(R, dR, r, dr, (tangent[j, side, 0], tangent[j, side, 1], tangent[j, side, 2]),
                               (dtangent[j, side, 0], dtangent[j, side, 1], dtangent[j, side, 2]), length[j, side],
                               dlength[j, side], share[j, side], Fj, cell, dcell)
            for i in range(3):
                acc[i] += w * dcell[i] + dw_dr * dr * cell[i]
        out[k, 0] += acc[0]
        out[k, 1] += acc[1]
        out[k, 2] += acc[2]


@njit(parallel=True, **FAST)
def stokeslet_action_sum(px, py, pz, gx, gy, gz, fx, fy, fz, ux, uy, uz, out):
    """out[:, k] = sum_{j != k} S(r) G_j + (d/dr S(r) F_j) (u_k - u_j), r = x_k - x_j: the point sum of
    forces G and its derivative along displacements u at forces F, in one pass (N/m).

    d(S F) = [F (-r.v) + v (r.F) + r (v.F)]/|r|^3 - 3 r (r.F)(r.v)/|r|^5 for v = u_k - u_j. Each row is
    summed by one thread in a fixed order: the same for any thread count.
    """
    n = px.shape[0]
    for k in prange(n):
        xk, yk, zk = px[k], py[k], pz[k]
        uk0, uk1, uk2 = ux[k], uy[k], uz[k]
        a0 = a1 = a2 = 0.0
        for j in range(n):
            if j == k:
                continue
            rx, ry, rz = xk - px[j], yk - py[j], zk - pz[j]
            v0, v1, v2 = uk0 - ux[j], uk1 - uy[j], uk2 - uz[j]
            inv = 1.0 / np.sqrt(rx * rx + ry * ry + rz * rz)
            inv2 = inv * inv
            inv3 = inv2 * inv
            rG = (rx * gx[j] + ry * gy[j] + rz * gz[j]) * inv3
            rv = rx * v0 + ry * v1 + rz * v2
            rF = rx * fx[j] + ry * fy[j] + rz * fz[j]
            vF = v0 * fx[j] + v1 * fy[j] + v2 * fz[j]
            c = -3.0 * rF * rv * inv2
            a0 += inv * gx[j] + rG * rx + (-rv * fx[j] + v0 * rF + rx * vF + c * rx) * inv3
            a1 += inv * gy[j] + rG * ry + (-rv * fy[j] + v1 * rF + ry * vF + c * ry) * inv3
            a2 += inv * gz[j] + rG * rz + (-rv * fz[j] + v2 * rF + rz * vF + c * rz) * inv3
        out[0, k] = a0
        out[1, k] = a1
        out[2, k] = a2


@njit(parallel=True, **FAST)
def stokeslet_action_sum_single(hx, hy, hz, lx, ly, lz, gx, gy, gz, fx, fy, fz, ux, uy, uz, out):
    """:func:`stokeslet_action_sum` in single precision: out (6, n) float64, the forces' sum (rows 0-2) and
    the derivative's (rows 3-5) in the units below.

    Positions as in :func:`stokeslet_sum_single`; G, F and u float32 in units of their largest entries.
    Rows 0-2 times G_max/span and rows 3-5 times F_max u_max/span^2 are the two sums in N/m. Partial sums
    over PARTIAL partners in float32, added in float64; the same for any thread count.
    """
    n = hx.shape[0]
    zero, one, three = np.float32(0.0), np.float32(1.0), np.float32(3.0)
    for k in prange(n):
        xk, yk, zk, xl, yl, zl = hx[k], hy[k], hz[k], lx[k], ly[k], lz[k]
        uk0, uk1, uk2 = ux[k], uy[k], uz[k]
        a0 = a1 = a2 = d0 = d1 = d2 = 0.0
        for first in range(0, n, PARTIAL):
            stop = min(first + PARTIAL, n)
            # As slices, indexed from 0: the compiler then vectorises the loop.
            jx, jy, jz, jxl, jyl, jzl = hx[first:stop], hy[first:stop], hz[first:stop], lx[first:stop], \
                ly[first:stop], lz[first:stop]
            sx, sy, sz = gx[first:stop], gy[first:stop], gz[first:stop]
            tx, ty, tz = fx[first:stop], fy[first:stop], fz[first:stop]
            wx, wy, wz = ux[first:stop], uy[first:stop], uz[first:stop]
            own = k - first
            b0 = b1 = b2 = e0 = e1 = e2 = zero
            for j in range(stop - first):
                rx = (xk - jx[j]) + (xl - jxl[j])
                ry = (yk - jy[j]) + (yl - jyl[j])
                rz = (zk - jz[j]) + (zl - jzl[j])
                inv = one / np.sqrt(rx * rx + ry * ry + rz * rz) if j != own else zero
                inv2 = inv * inv
                inv3 = inv2 * inv
                v0, v1, v2 = uk0 - wx[j], uk1 - wy[j], uk2 - wz[j]
                rG = (rx * sx[j] + ry * sy[j] + rz * sz[j]) * inv3
                rv = rx * v0 + ry * v1 + rz * v2
                rF = rx * tx[j] + ry * ty[j] + rz * tz[j]
                vF = v0 * tx[j] + v1 * ty[j] + v2 * tz[j]
                c = -three * rF * rv * inv2
                b0 += inv * sx[j] + rG * rx
                b1 += inv * sy[j] + rG * ry
                b2 += inv * sz[j] + rG * rz
                e0 += (-rv * tx[j] + v0 * rF + rx * vF + c * rx) * inv3
                e1 += (-rv * ty[j] + v1 * rF + ry * vF + c * ry) * inv3
                e2 += (-rv * tz[j] + v2 * rF + rz * vF + c * rz) * inv3
            a0 += b0
            a1 += b1
            a2 += b2
            d0 += e0
            d1 += e1
            d2 += e2
        out[0, k] = a0
        out[1, k] = a1
        out[2, k] = a2
        out[3, k] = d0
        out[4, k] = d1
        out[5, k] = d2


@njit(inline="always", **NEAR)
def _add_unit(e0, e1, e2, d0, d1, d2, acc, k):
    """acc[k, :3] += e/|e|, acc[k, 3:] += its derivative (I - u u^T) d/|e| along d (u = e/|e|)."""
    inv = 1.0 / np.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
    u0, u1, u2 = e0 * inv, e1 * inv, e2 * inv
    ud = u0 * d0 + u1 * d1 + u2 * d2
    acc[k, 0] += u0
    acc[k, 1] += u1
    acc[k, 2] += u2
    acc[k, 3] += (d0 - u0 * ud) * inv
    acc[k, 4] += (d1 - u1 * ud) * inv
    acc[k, 5] += (d2 - u2 * ud) * inv


@njit(**NEAR)
def node_tangents(x, dx, prev, next_, hub, hub_first, t, dt):
    """Node tangents t (n, 3), the normalised sum s of the unit vectors of a node's edges (at the hub, of
    its threads' first edges), and their derivative dt = (I - t t^T) ds/|s| along dx (n, 3)."""
    n = x.shape[0]
    acc = np.zeros((n, 6))
    for k in range(n):
        for m, sign in ((prev[k], 1.0), (next_[k], -1.0)):
            if m >= 0:
                _add_unit(sign * (x[k, 0] - x[m, 0]), sign * (x[k, 1] - x[m, 1]), sign * (x[k, 2] - x[m, 2]),
                          sign * (dx[k, 0] - dx[m, 0]), sign * (dx[k, 1] - dx[m, 1]), sign * (dx[k, 2] - dx[m, 2]),
                          acc, k)
    if hub >= 0:
        for m in hub_first:
            _add_unit(x[m, 0] - x[hub, 0], x[m, 1] - x[hub, 1], x[m, 2] - x[hub, 2],
                      dx[m, 0] - dx[hub, 0], dx[m, 1] - dx[hub, 1], dx[m, 2] - dx[hub, 2], acc, hub)
    for k in range(n):
        inv = 1.0 / np.sqrt(acc[k, 0] * acc[k, 0] + acc[k, 1] * acc[k, 1] + acc[k, 2] * acc[k, 2])
        t0, t1, t2 = acc[k, 0] * inv, acc[k, 1] * inv, acc[k, 2] * inv
        td = t0 * acc[k, 3] + t1 * acc[k, 4] + t2 * acc[k, 5]
        t[k, 0], t[k, 1], t[k, 2] = t0, t1, t2
        dt[k, 0] = (acc[k, 3] - t0 * td) * inv
        dt[k, 1] = (acc[k, 4] - t1 * td) * inv
        dt[k, 2] = (acc[k, 5] - t2 * td) * inv


@njit(parallel=True, **NEAR)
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


@njit(**NEAR)
def stencil_rows_product(J, c, rows, stencils, dq, out):
    """out[rows[s]] += J[s, 3c:3c + 3, :] dq[stencils[s]] for every stencil s: the Jacobian rows of each
    stencil's c-th node (node rows[s]) times a displacement dq (m), in N."""
    for s in range(J.shape[0]):
        k = rows[s]
        for i in range(3):
            acc = 0.0
            for j in range(stencils.shape[1]):
                acc += J[s, 3 * c + i, j] * dq[stencils[s, j]]
            out[k, i] += acc
