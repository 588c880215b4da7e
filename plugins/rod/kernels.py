"""Compiled (numba) kernels of the elastic rod: fused loops over stencils.

Each kernel visits its stencils once and writes the local forces F and
Jacobians dF/dq of the force-term contract directly, with no per-stencil
temporaries beyond a few scratch vectors. They compute the same closed forms
as the vectorised numpy oracle of the tests (tests/reference/der.py; Bergou et
al. 2008/2010; Jawed, Novelia & O'Reilly 2018), in a different order of
floating-point operations, so the results agree to round-off
(tests/test_compiled_kernels.py). One core, no threads;
``cache=True`` keeps the machine code in ``__pycache__`` between processes;
divisions follow numpy (a zero edge length gives inf/NaN, as the reference).

Units: positions in m, angles in rad, EA in N, EI and GJ in N m^2, forces in
N (N m on twist angles), Jacobians in N/m, N/rad, N m/rad. Stencil DOF order
of bend and twist: [x0(3), theta_e, x1(3), theta_f, x2(3)] with edges
e = x1 - x0, f = x2 - x1; stretch: [x0(3), x1(3)].
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from gossamer.core.threads import PARALLEL_FROM
from gossamer.core.threads import STENCILS_PER_TASK as CHUNK
from gossamer_plugins.vec3 import add, cross, div, dot, row, store, sub

__all__ = [
    "transport",
    "rod_frames",
    "initial_directors",
    "stretch_forces",
    "bend_twist_forces",
]

_TWO_PI = 2.0 * math.pi

@njit(cache=True, inline="always", error_model="numpy")
def _skew(w, r, i, j):
    """Entry (i, j) of the cross-product matrix [a]x ([a]x b = a x b) of the vector a = w[r]."""
    if i == j:
        return 0.0
    k = 3 - i - j
    if (j - i + 3) % 3 == 1:
        return -w[r, k]
    return w[r, k]


@njit(cache=True, error_model="numpy")
def _first_director(t):
    """a1 of the oracle's frames_from_tangents (tests/reference/der.py): the axis least aligned with t, made normal to t."""
    k = 0
    if abs(t[1]) < abs(t[0]):
        k = 1
    if abs(t[2]) < abs(t[k]):
        k = 2
    tk = t[k]
    p = (-tk * t[0] + (1.0 if k == 0 else 0.0), -tk * t[1] + (1.0 if k == 1 else 0.0),
         -tk * t[2] + (1.0 if k == 2 else 0.0))
    return div(p, math.sqrt(dot(p, p)))


@njit(cache=True, error_model="numpy")
def _transport(u, t1, t2):
    """Parallel transport of u from unit tangent t1 to t2 (the oracle's parallel_transport).

    u + b x u + b x (b x u)/(1 + t1.t2), b = t1 x t2; for antiparallel
    tangents (1 + t1.t2 < 1e-12) the rotation by pi about the director of t1.
    """
    denom = 1.0 + dot(t1, t2)
    if denom < 1e-12:
        p = _first_director(t1)
        pu = dot(p, u)
        return (2.0 * pu * p[0] - u[0], 2.0 * pu * p[1] - u[1], 2.0 * pu * p[2] - u[2])
    b = cross(t1, t2)
    bu = cross(b, u)
    bbu = cross(b, bu)
    return (u[0] + bu[0] + bbu[0] / denom, u[1] + bu[1] + bbu[1] / denom, u[2] + bu[2] + bbu[2] / denom)


@njit(cache=True, error_model="numpy")
def transport(u, t1, t2):
    """Row-wise parallel transport of u (n, 3) from unit tangents t1 to t2 (dimensionless)."""
    n = u.shape[0]
    out = np.empty((n, 3))
    for k in range(n):
        store(out, k, _transport(row(u, k), row(t1, k), row(t2, k)))
    return out


@njit(cache=True, error_model="numpy")
def rod_frames(x, theta, edge_nodes, a1_old, t_old, e_idx, f_idx, ref_prev):
    """Tangents, reference and material frames and reference twist at positions x (Algorithm 1, l. 5-7).

    x: (n_nodes, 3) m; theta: (n_edges,) rad; a1_old, t_old: reference
    directors and unit tangents of the last accepted step; e_idx, f_idx: the
    edges of each bend stencil; ref_prev: its reference twist then (rad).
    The directors are transported in time from t_old to t, re-orthonormalised;
    m1 = cos(theta) a1 + sin(theta) a2, m2 = -sin(theta) a1 + cos(theta) a2
    with a2 = t x a1; the reference twist is the signed angle about t_f from
    the space-parallel transport of a1_e to a1_f, unwrapped to lie within pi of
    ref_prev. Returns t, a1, m1, m2 (n_edges, 3) and the reference twist.
    """
    n_e = edge_nodes.shape[0]
    t = np.empty((n_e, 3))
    a1 = np.empty((n_e, 3))
    m1 = np.empty((n_e, 3))
    m2 = np.empty((n_e, 3))
    for i in range(n_e):
        e = sub(row(x, edge_nodes[i, 1]), row(x, edge_nodes[i, 0]))
        ti = div(e, math.sqrt(dot(e, e)))
        a = _transport(row(a1_old, i), row(t_old, i), ti)
        at = dot(a, ti)
        a = (a[0] - at * ti[0], a[1] - at * ti[1], a[2] - at * ti[2])
        a = div(a, math.sqrt(dot(a, a)))
        a2 = cross(ti, a)
        c, s = math.cos(theta[i]), math.sin(theta[i])
        store(t, i, ti)
        store(a1, i, a)
        store(m1, i, (c * a[0] + s * a2[0], c * a[1] + s * a2[1], c * a[2] + s * a2[2]))
        store(m2, i, (-s * a[0] + c * a2[0], -s * a[1] + c * a2[1], -s * a[2] + c * a2[2]))
    n_b = e_idx.shape[0]
    ref = np.empty(n_b)
    for k in range(n_b):
        e, f = e_idx[k], f_idx[k]
        tf, af = row(t, f), row(a1, f)
        p = _transport(row(a1, e), row(t, e), tf)
        angle = math.atan2(dot(cross(p, af), tf), dot(p, af))
        ref[k] = angle + _TWO_PI * np.rint((ref_prev[k] - angle) / _TWO_PI)
    return t, a1, m1, m2, ref


@njit(cache=True, error_model="numpy")
def initial_directors(tangent, first, n_per):
    """Reference directors with zero reference twist: space-parallel transport along each thread.

    tangent: (n_edges, 3) unit tangents; thread j's edges are first[j] ...
    first[j] + n_per - 1; its first director is the oracle's frames_from_tangents (tests/reference/der.py).
    """
    a1 = np.empty_like(tangent)
    for j in range(first.shape[0]):
        i0 = first[j]
        a = _first_director(row(tangent, i0))
        store(a1, i0, a)
        for k in range(i0 + 1, i0 + n_per):
            a = _transport(a, row(tangent, k - 1), row(tangent, k))
            store(a1, k, a)
    return a1


@njit(cache=True, parallel=True, error_model="numpy")
def stretch_forces(x, edge_nodes, rest, EA, jacobian):
    """Stretching force F = -dE/dq and dF/dq of E = 1/2 EA L (|e|/L - 1)^2 (paper, Eq. 3).

    x: (n_nodes, 3) m; rest L: (n_edges,) m; EA: N. Stencil [x0, x1] of each
    edge e = x1 - x0. Returns F (n, 6) in N and J (n, 6, 6) in N/m (empty
    (0, 6, 6) without ``jacobian``).
    """
    n = edge_nodes.shape[0]
    F = np.empty((n, 6))
    J = np.empty((n if jacobian else 0, 6, 6))
    if n < PARALLEL_FROM:                            # too little work to share out
        _stretch_forces_range(x, edge_nodes, rest, EA, jacobian, F, J, 0, n)
    else:
        for task in prange((n + CHUNK - 1) // CHUNK):   # each stencil's rows by one thread
            _stretch_forces_range(x, edge_nodes, rest, EA, jacobian, F, J, task * CHUNK, min((task + 1) * CHUNK, n))
    return F, J


@njit(cache=True, error_model="numpy")
def _stretch_forces_range(x, edge_nodes, rest, EA, jacobian, F, J, start, stop):
    """The stencils start <= i < stop of :func:`stretch_forces`, into F and J."""
    for i in range(start, stop):
        e = sub(row(x, edge_nodes[i, 1]), row(x, edge_nodes[i, 0]))
        length = math.sqrt(dot(e, e))
        t = div(e, length)
        L = rest[i]
        strain = length / L - 1.0
        g = EA * strain
        for j in range(3):
            F[i, j] = g * t[j]
            F[i, 3 + j] = -g * t[j]
        if jacobian:
            # d2E/de2 = EA/L t t^T + EA eps/|e| (I - t t^T)
            a = EA / L
            c = EA * strain / length
            for r in range(3):
                for s in range(3):
                    tt = t[r] * t[s]
                    h = a * tt + c * ((1.0 if r == s else 0.0) - tt)
                    J[i, r, s] = -h
                    J[i, 3 + r, 3 + s] = -h
                    J[i, r, 3 + s] = h
                    J[i, 3 + r, s] = h


# Edge coordinates y = [e(3), theta_e, f(3), theta_f] of the stencil q = [x0, theta_e, x1, theta_f, x2]:
# y = T q with e = x1 - x0, f = x2 - x1. Row a of T^T holds at most two entries (y index, coefficient).
_Y0 = np.array([0, 1, 2, 3, 0, 1, 2, 7, 4, 5, 6], dtype=np.int64)
_C0 = np.array([-1.0, -1.0, -1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0])
_Y1 = np.array([0, 1, 2, 3, 4, 5, 6, 7, 4, 5, 6], dtype=np.int64)
_C1 = np.array([0.0, 0.0, 0.0, 0.0, -1.0, -1.0, -1.0, 0.0, 0.0, 0.0, 0.0])


@njit(cache=True, error_model="numpy")
def _mixed(h, col, m, kb_m, te, tf, w, chi, ne, nf):
    """Column ``col`` (a twist angle) of a curvature Hessian: d2 kappa/(d edge d theta), m of that edge.

    w[0] holds tt = (te + tf)/chi; w[14], w[15] are scratch rows.
    """
    store(w, 14, cross(tf, m))
    store(w, 15, cross(te, m))
    a = 0.5 * kb_m
    for i in range(3):
        h[i, col] = (a * w[0, i] - w[14, i] / chi) / ne
        h[col, i] = h[i, col]
        h[4 + i, col] = (a * w[0, i] + w[15, i] / chi) / nf
        h[col, 4 + i] = h[4 + i, col]


@njit(cache=True, parallel=True, error_model="numpy")
def bend_twist_forces(x, theta, bend_nodes, e_idx, f_idx, m1, m2, ref_twist, t_ref,
                      kappa_bar, twist_bar, l_k, EI, GJ, bending, twisting, jacobian):
    """Bending and twisting force F = -dE/dq and dF/dq at the internal nodes (Bergou 2010).

    E = EI/(2 l_k) |kappa - kappa_bar|^2 + GJ/(2 l_k) (theta_f - theta_e + m_ref - tau_bar)^2
    with kappa1 = 1/2 kb.(m2e + m2f), kappa2 = -1/2 kb.(m1e + m1f), kb = 2 te x tf/(1 + te.tf),
    on the stencils [x0, theta_e, x1, theta_f, x2] (bend_nodes: node triples,
    e_idx/f_idx: their edges). m1, m2: (n_edges, 3) material frames;
    ref_twist m_ref, twist_bar tau_bar: (n,) rad; kappa_bar: (n, 2); l_k: (n,)
    m; EI, GJ: N m^2. The closed forms are the oracle's bend and twist (tests/reference/der.py); the
    gradient includes the transport correction of frames carried from the
    tangents t_ref (the oracle's transport_correction); the Jacobian is the
    kernels' Hessian, exact at adapted frames. Returns F (n, 11) in N (N m) and
    J (n, 11, 11) (empty (0, 11, 11) without ``jacobian``).
    """
    n = bend_nodes.shape[0]
    F = np.empty((n, 11))
    J = np.empty((n if jacobian else 0, 11, 11))
    if n < PARALLEL_FROM:                            # too little work to share out
        _bend_twist_forces_range(x, theta, bend_nodes, e_idx, f_idx, m1, m2, ref_twist, t_ref, kappa_bar,
                                 twist_bar, l_k, EI, GJ, bending, twisting, jacobian, F, J,
                                 0, n)
    else:
        for task in prange((n + CHUNK - 1) // CHUNK):   # each stencil's rows by one thread
            _bend_twist_forces_range(x, theta, bend_nodes, e_idx, f_idx, m1, m2, ref_twist, t_ref, kappa_bar,
                                     twist_bar, l_k, EI, GJ, bending, twisting, jacobian, F, J,
                                     task * CHUNK, min((task + 1) * CHUNK, n))
    return F, J


@njit(cache=True, error_model="numpy")
def _bend_twist_forces_range(x, theta, bend_nodes, e_idx, f_idx, m1, m2, ref_twist, t_ref, kappa_bar,
                             twist_bar, l_k, EI, GJ, bending, twisting, jacobian, F, J, start, stop):
    """The stencils start <= k < stop of :func:`bend_twist_forces`, into F and J."""
    g1, g2, gt, gy = np.zeros(8), np.zeros(8), np.zeros(8), np.zeros(8)
    hb, ht, hy = np.zeros((8, 8)), np.zeros((8, 8)), np.zeros((8, 8))
    grad = np.empty(11)
    w = np.empty((16, 3))  # rows: tt, te, tf, kb, cross products, frames, scratch
    for k in range(start, stop):
        x0, x1, x2 = row(x, bend_nodes[k, 0]), row(x, bend_nodes[k, 1]), row(x, bend_nodes[k, 2])
        e, f = e_idx[k], f_idx[k]
        ev, fv = sub(x1, x0), sub(x2, x1)
        ne, nf = math.sqrt(dot(ev, ev)), math.sqrt(dot(fv, fv))
        te, tf = div(ev, ne), div(fv, nf)
        chi = 1.0 + dot(te, tf)
        c = cross(te, tf)
        kb = (2.0 * c[0] / chi, 2.0 * c[1] / chi, 2.0 * c[2] / chi)
        tt = div(add(te, tf), chi)
        ne2, nf2, nef = ne * ne, nf * nf, ne * nf
        sb = EI / l_k[k]
        st = GJ / l_k[k]
        d1 = d2 = dtau = 0.0
        if jacobian:
            # Vectors the Hessian blocks index by component, as rows of a scratch table.
            store(w, 0, tt)
            store(w, 1, te)
            store(w, 2, tf)
            store(w, 3, kb)
        if bending:
            m1e, m2e, m1f, m2f = row(m1, e), row(m2, e), row(m1, f), row(m2, f)
            d1t = div(add(m1e, m1f), chi)
            d2t = div(add(m2e, m2f), chi)
            k1 = 0.5 * dot(kb, add(m2e, m2f))
            k2 = -0.5 * dot(kb, add(m1e, m1f))
            tf_d2t, te_d2t = cross(tf, d2t), cross(te, d2t)
            tf_d1t, te_d1t = cross(tf, d1t), cross(te, d1t)
            kb_m1e, kb_m2e, kb_m1f, kb_m2f = dot(kb, m1e), dot(kb, m2e), dot(kb, m1f), dot(kb, m2f)
            for i in range(3):
                g1[i] = (-k1 * tt[i] + tf_d2t[i]) / ne
                g1[4 + i] = (-k1 * tt[i] - te_d2t[i]) / nf
                g2[i] = (-k2 * tt[i] - tf_d1t[i]) / ne
                g2[4 + i] = (-k2 * tt[i] + te_d1t[i]) / nf
            g1[3], g1[7] = -0.5 * kb_m1e, -0.5 * kb_m1f
            g2[3], g2[7] = -0.5 * kb_m2e, -0.5 * kb_m2f
            d1 = k1 - kappa_bar[k, 0]
            d2 = k2 - kappa_bar[k, 1]
            if jacobian:
                # Vectors of the position blocks in a scratch table (rows), coefficients hoisted.
                for i in range(3):
                    w[4, i], w[5, i], w[6, i], w[7, i] = tf_d2t[i], te_d2t[i], tf_d1t[i], te_d1t[i]
                    w[8, i], w[9, i], w[10, i], w[11, i] = m1e[i], m2e[i], m1f[i], m2f[i]
                    w[12, i], w[13, i] = d1t[i], d2t[i]
                # hb = d1 h1 + d2 h2 (the curvature Hessians weighted by the curvature errors).
                ie2, if2, ief = 1.0 / ne2, 1.0 / nf2, 1.0 / nef
                dk = d1 * k1 + d2 * k2
                ae, af, ax = 2.0 * dk * ie2, 2.0 * dk * if2, 2.0 * dk * ief
                pe_, pf_, px_ = dk / chi * ie2, dk / chi * if2, dk / chi * ief
                b1e, b2e, b1f, b2f, b1x, b2x = d1 * ie2, d2 * ie2, d1 * if2, d2 * if2, d1 * ief, d2 * ief
                q1e, q2e, q1f, q2f = 0.25 * d1 * ie2, 0.25 * d2 * ie2, 0.25 * d1 * if2, 0.25 * d2 * if2
                for i in range(3):
                    tti, tei, tfi, kbi = w[0, i], w[1, i], w[2, i], w[3, i]
                    for j in range(3):
                        d = 1.0 if i == j else 0.0
                        ttj, tej, tfj, kbj = w[0, j], w[1, j], w[2, j], w[3, j]
                        ttij = tti * ttj
                        # Same-edge blocks symmetrised (the holonomy of time-parallel transport cancels).
                        hb[i, j] = (ae * ttij - pe_ * (d - tei * tej)
                                    - (w[4, i] * ttj + tti * w[4, j]) * b1e + (w[6, i] * ttj + tti * w[6, j]) * b2e
                                    + (kbi * w[9, j] + w[9, i] * kbj) * q1e - (kbi * w[8, j] + w[8, i] * kbj) * q2e)
                        hb[4 + i, 4 + j] = (af * ttij - pf_ * (d - tfi * tfj)
                                            + (w[5, i] * ttj + tti * w[5, j]) * b1f
                                            - (w[7, i] * ttj + tti * w[7, j]) * b2f
                                            + (kbi * w[11, j] + w[11, i] * kbj) * q1f
                                            - (kbi * w[10, j] + w[10, i] * kbj) * q2f)
                        hb[i, 4 + j] = (ax * ttij - px_ * (d + tei * tfj)
                                        + (-w[4, i] * ttj + tti * w[5, j] - _skew(w, 13, i, j)) * b1x
                                        + (w[6, i] * ttj - tti * w[7, j] + _skew(w, 12, i, j)) * b2x)
                for i in range(3):
                    for j in range(3):
                        hb[4 + j, i] = hb[i, 4 + j]
                hb[3, 3] = -0.5 * d1 * kb_m2e + 0.5 * d2 * kb_m1e
                hb[7, 7] = -0.5 * d1 * kb_m2f + 0.5 * d2 * kb_m1f
                # The mixed columns are linear in the frame vector m: weight it.
                me = (d1 * m1e[0] + d2 * m2e[0], d1 * m1e[1] + d2 * m2e[1], d1 * m1e[2] + d2 * m2e[2])
                mf = (d1 * m1f[0] + d2 * m2f[0], d1 * m1f[1] + d2 * m2f[1], d1 * m1f[2] + d2 * m2f[2])
                _mixed(hb, 3, me, d1 * kb_m1e + d2 * kb_m2e, te, tf, w, chi, ne, nf)
                _mixed(hb, 7, mf, d1 * kb_m1f + d2 * kb_m2f, te, tf, w, chi, ne, nf)
        if twisting:
            # tau = theta_f - theta_e + m_ref; d m_ref/de = kb/(2|e|), d m_ref/df = kb/(2|f|).
            dtau = theta[f] - theta[e] + ref_twist[k] - twist_bar[k]
            for i in range(3):
                gt[i] = 0.5 * kb[i] / ne
                gt[4 + i] = 0.5 * kb[i] / nf
            gt[3], gt[7] = -1.0, 1.0
            if jacobian:
                qe, qf, qx, sx = -0.25 / ne2, -0.25 / nf2, 0.5 / nef, 2.0 / chi
                for i in range(3):
                    tti, tei, tfi, kbi = w[0, i], w[1, i], w[2, i], w[3, i]
                    for j in range(3):
                        ttj, tej, tfj, kbj = w[0, j], w[1, j], w[2, j], w[3, j]
                        ht[i, j] = qe * (kbi * (tej + ttj) + (tei + tti) * kbj)
                        ht[4 + i, 4 + j] = qf * (kbi * (tfj + ttj) + (tfi + tti) * kbj)
                        ht[i, 4 + j] = qx * (sx * _skew(w, 1, i, j) - kbi * ttj)
                for i in range(3):
                    for j in range(3):
                        ht[4 + j, i] = ht[i, 4 + j]
        for a in range(8):
            gy[a] = 0.0
            if bending:
                gy[a] += sb * (d1 * g1[a] + d2 * g2[a])
            if twisting:
                gy[a] += st * dtau * gt[a]
        for a in range(11):
            grad[a] = _C0[a] * gy[_Y0[a]] + _C1[a] * gy[_Y1[a]]
        # Transport correction: frames carried from t_ref turn with the positions at the rate c per edge.
        ge, gf = grad[3], grad[7]
        ter, tfr = row(t_ref, e), row(t_ref, f)
        ce = div(cross(te, ter), ne * (1.0 + dot(te, ter)))
        cf = div(cross(tf, tfr), nf * (1.0 + dot(tf, tfr)))
        for j in range(3):
            F[k, j] = -(grad[j] - ge * ce[j])
            F[k, 4 + j] = -(grad[4 + j] + (ge * ce[j] - gf * cf[j]))
            F[k, 8 + j] = -(grad[8 + j] + gf * cf[j])
        F[k, 3], F[k, 7] = -grad[3], -grad[7]
        if not jacobian:
            continue
        for a in range(8):
            for b in range(8):
                hy[a, b] = 0.0
        if bending:
            for a in range(8):
                for b in range(8):
                    hy[a, b] = sb * (g1[a] * g1[b] + g2[a] * g2[b] + hb[a, b])
        if twisting:
            for a in range(8):
                for b in range(8):
                    hy[a, b] += st * (gt[a] * gt[b] + dtau * ht[a, b])
        # J = -T^T H_y T, block by block: x0 = -e, x1 = e - f, x2 = f, the twist angles as they are.
        for i in range(3):
            for j in range(3):
                hee, hef, hfe, hff = hy[i, j], hy[i, 4 + j], hy[4 + i, j], hy[4 + i, 4 + j]
                J[k, i, j] = -hee
                J[k, i, 4 + j] = hee - hef
                J[k, i, 8 + j] = hef
                J[k, 4 + i, j] = hee - hfe
                J[k, 4 + i, 4 + j] = -((hee - hef) - (hfe - hff))
                J[k, 4 + i, 8 + j] = -(hef - hff)
                J[k, 8 + i, j] = hfe
                J[k, 8 + i, 4 + j] = -(hfe - hff)
                J[k, 8 + i, 8 + j] = -hff
        for c in (3, 7):
            for i in range(3):
                he, hf = hy[i, c], hy[4 + i, c]
                J[k, i, c] = he
                J[k, 4 + i, c] = -(he - hf)
                J[k, 8 + i, c] = -hf
                he, hf = hy[c, i], hy[c, 4 + i]
                J[k, c, i] = he
                J[k, c, 4 + i] = -(he - hf)
                J[k, c, 8 + i] = -hf
            J[k, c, 3] = -hy[c, 3]
            J[k, c, 7] = -hy[c, 7]
