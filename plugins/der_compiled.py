"""Compiled (numba) kernels of the elastic rod and the RFT drag: fused loops over stencils.

Each kernel visits its stencils once and writes the local forces F and
Jacobians dF/dq of the force-term contract directly, with no per-stencil
temporaries beyond a few scratch vectors. They compute the same closed forms
as the vectorised reference ``der_kernels`` (Bergou et al. 2008/2010; Jawed,
Novelia & O'Reilly 2018) and ``RFTDrag.evaluate_reference`` (Gray & Hancock
1955), in a different order of floating-point operations, so the results
agree to round-off (tests/test_compiled_kernels.py). One core, no threads;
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
from numba import njit

__all__ = [
    "transport",
    "rod_frames",
    "initial_directors",
    "stretch_forces",
    "bend_twist_forces",
    "rft_forces",
]

_TWO_PI = 2.0 * math.pi

# 3-vectors are tuples inside the kernels: loaded once, kept in registers, stored once
# (helpers that take array rows and store into scratch arrays were several times slower).


@njit(cache=True, inline="always", error_model="numpy")
def _row(a, k):
    return (a[k, 0], a[k, 1], a[k, 2])


@njit(cache=True, inline="always", error_model="numpy")
def _sub(a, b):
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


@njit(cache=True, inline="always", error_model="numpy")
def _add(a, b):
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


@njit(cache=True, inline="always", error_model="numpy")
def _div(a, s):
    return (a[0] / s, a[1] / s, a[2] / s)


@njit(cache=True, inline="always", error_model="numpy")
def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@njit(cache=True, inline="always", error_model="numpy")
def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


@njit(cache=True, inline="always", error_model="numpy")
def _store(out, k, a):
    out[k, 0] = a[0]
    out[k, 1] = a[1]
    out[k, 2] = a[2]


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
    """a1 of der_kernels.frames_from_tangents: the axis least aligned with t, made normal to t."""
    k = 0
    if abs(t[1]) < abs(t[0]):
        k = 1
    if abs(t[2]) < abs(t[k]):
        k = 2
    tk = t[k]
    p = (-tk * t[0] + (1.0 if k == 0 else 0.0), -tk * t[1] + (1.0 if k == 1 else 0.0),
         -tk * t[2] + (1.0 if k == 2 else 0.0))
    return _div(p, math.sqrt(_dot(p, p)))


@njit(cache=True, error_model="numpy")
def _transport(u, t1, t2):
    """Parallel transport of u from unit tangent t1 to t2 (der_kernels.parallel_transport).

    u + b x u + b x (b x u)/(1 + t1.t2), b = t1 x t2; for antiparallel
    tangents (1 + t1.t2 < 1e-12) the rotation by pi about the director of t1.
    """
    denom = 1.0 + _dot(t1, t2)
    if denom < 1e-12:
        p = _first_director(t1)
        pu = _dot(p, u)
        return (2.0 * pu * p[0] - u[0], 2.0 * pu * p[1] - u[1], 2.0 * pu * p[2] - u[2])
    b = _cross(t1, t2)
    bu = _cross(b, u)
    bbu = _cross(b, bu)
    return (u[0] + bu[0] + bbu[0] / denom, u[1] + bu[1] + bbu[1] / denom, u[2] + bu[2] + bbu[2] / denom)


@njit(cache=True, error_model="numpy")
def transport(u, t1, t2):
    """Row-wise parallel transport of u (n, 3) from unit tangents t1 to t2 (dimensionless)."""
    n = u.shape[0]
    out = np.empty((n, 3))
    for k in range(n):
        _store(out, k, _transport(_row(u, k), _row(t1, k), _row(t2, k)))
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
        e = _sub(_row(x, edge_nodes[i, 1]), _row(x, edge_nodes[i, 0]))
        ti = _div(e, math.sqrt(_dot(e, e)))
        a = _transport(_row(a1_old, i), _row(t_old, i), ti)
        at = _dot(a, ti)
        a = (a[0] - at * ti[0], a[1] - at * ti[1], a[2] - at * ti[2])
        a = _div(a, math.sqrt(_dot(a, a)))
        a2 = _cross(ti, a)
        c, s = math.cos(theta[i]), math.sin(theta[i])
        _store(t, i, ti)
        _store(a1, i, a)
        _store(m1, i, (c * a[0] + s * a2[0], c * a[1] + s * a2[1], c * a[2] + s * a2[2]))
        _store(m2, i, (-s * a[0] + c * a2[0], -s * a[1] + c * a2[1], -s * a[2] + c * a2[2]))
    n_b = e_idx.shape[0]
    ref = np.empty(n_b)
    for k in range(n_b):
        e, f = e_idx[k], f_idx[k]
        tf, af = _row(t, f), _row(a1, f)
        p = _transport(_row(a1, e), _row(t, e), tf)
        angle = math.atan2(_dot(_cross(p, af), tf), _dot(p, af))
        ref[k] = angle + _TWO_PI * np.rint((ref_prev[k] - angle) / _TWO_PI)
    return t, a1, m1, m2, ref


@njit(cache=True, error_model="numpy")
def initial_directors(tangent, first, n_per):
    """Reference directors with zero reference twist: space-parallel transport along each thread.

    tangent: (n_edges, 3) unit tangents; thread j's edges are first[j] ...
    first[j] + n_per - 1; its first director is der_kernels.frames_from_tangents'.
    """
    a1 = np.empty_like(tangent)
    for j in range(first.shape[0]):
        i0 = first[j]
        a = _first_director(_row(tangent, i0))
        _store(a1, i0, a)
        for k in range(i0 + 1, i0 + n_per):
            a = _transport(a, _row(tangent, k - 1), _row(tangent, k))
            _store(a1, k, a)
    return a1


@njit(cache=True, error_model="numpy")
def stretch_forces(x, edge_nodes, rest, EA, jacobian):
    """Stretching force F = -dE/dq and dF/dq of E = 1/2 EA L (|e|/L - 1)^2 (paper, Eq. 3).

    x: (n_nodes, 3) m; rest L: (n_edges,) m; EA: N. Stencil [x0, x1] of each
    edge e = x1 - x0. Returns F (n, 6) in N and J (n, 6, 6) in N/m (empty
    (0, 6, 6) without ``jacobian``).
    """
    n = edge_nodes.shape[0]
    F = np.empty((n, 6))
    J = np.empty((n if jacobian else 0, 6, 6))
    for i in range(n):
        e = _sub(_row(x, edge_nodes[i, 1]), _row(x, edge_nodes[i, 0]))
        length = math.sqrt(_dot(e, e))
        t = _div(e, length)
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
    return F, J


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
    _store(w, 14, _cross(tf, m))
    _store(w, 15, _cross(te, m))
    a = 0.5 * kb_m
    for i in range(3):
        h[i, col] = (a * w[0, i] - w[14, i] / chi) / ne
        h[col, i] = h[i, col]
        h[4 + i, col] = (a * w[0, i] + w[15, i] / chi) / nf
        h[col, 4 + i] = h[4 + i, col]


@njit(cache=True, error_model="numpy")
def bend_twist_forces(x, theta, bend_nodes, e_idx, f_idx, m1, m2, ref_twist, t_ref,
                      kappa_bar, twist_bar, l_k, EI, GJ, bending, twisting, jacobian):
    """Bending and twisting force F = -dE/dq and dF/dq at the internal nodes (Bergou 2010).

    E = EI/(2 l_k) |kappa - kappa_bar|^2 + GJ/(2 l_k) (theta_f - theta_e + m_ref - tau_bar)^2
    with kappa1 = 1/2 kb.(m2e + m2f), kappa2 = -1/2 kb.(m1e + m1f), kb = 2 te x tf/(1 + te.tf),
    on the stencils [x0, theta_e, x1, theta_f, x2] (bend_nodes: node triples,
    e_idx/f_idx: their edges). m1, m2: (n_edges, 3) material frames;
    ref_twist m_ref, twist_bar tau_bar: (n,) rad; kappa_bar: (n, 2); l_k: (n,)
    m; EI, GJ: N m^2. The closed forms are der_kernels.bend and twist; the
    gradient includes the transport correction of frames carried from the
    tangents t_ref (der_kernels.transport_correction); the Jacobian is the
    kernels' Hessian, exact at adapted frames. Returns F (n, 11) in N (N m) and
    J (n, 11, 11) (empty (0, 11, 11) without ``jacobian``).
    """
    n = bend_nodes.shape[0]
    F = np.empty((n, 11))
    J = np.empty((n if jacobian else 0, 11, 11))
    g1, g2, gt, gy = np.zeros(8), np.zeros(8), np.zeros(8), np.zeros(8)
    hb, ht, hy = np.zeros((8, 8)), np.zeros((8, 8)), np.zeros((8, 8))
    grad = np.empty(11)
    w = np.empty((16, 3))  # rows: tt, te, tf, kb, cross products, frames, scratch
    for k in range(n):
        x0, x1, x2 = _row(x, bend_nodes[k, 0]), _row(x, bend_nodes[k, 1]), _row(x, bend_nodes[k, 2])
        e, f = e_idx[k], f_idx[k]
        ev, fv = _sub(x1, x0), _sub(x2, x1)
        ne, nf = math.sqrt(_dot(ev, ev)), math.sqrt(_dot(fv, fv))
        te, tf = _div(ev, ne), _div(fv, nf)
        chi = 1.0 + _dot(te, tf)
        c = _cross(te, tf)
        kb = (2.0 * c[0] / chi, 2.0 * c[1] / chi, 2.0 * c[2] / chi)
        tt = _div(_add(te, tf), chi)
        ne2, nf2, nef = ne * ne, nf * nf, ne * nf
        sb = EI / l_k[k]
        st = GJ / l_k[k]
        d1 = d2 = dtau = 0.0
        if jacobian:
            # Vectors the Hessian blocks index by component, as rows of a scratch table.
            _store(w, 0, tt)
            _store(w, 1, te)
            _store(w, 2, tf)
            _store(w, 3, kb)
        if bending:
            m1e, m2e, m1f, m2f = _row(m1, e), _row(m2, e), _row(m1, f), _row(m2, f)
            d1t = _div(_add(m1e, m1f), chi)
            d2t = _div(_add(m2e, m2f), chi)
            k1 = 0.5 * _dot(kb, _add(m2e, m2f))
            k2 = -0.5 * _dot(kb, _add(m1e, m1f))
            tf_d2t, te_d2t = _cross(tf, d2t), _cross(te, d2t)
            tf_d1t, te_d1t = _cross(tf, d1t), _cross(te, d1t)
            kb_m1e, kb_m2e, kb_m1f, kb_m2f = _dot(kb, m1e), _dot(kb, m2e), _dot(kb, m1f), _dot(kb, m2f)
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
        ter, tfr = _row(t_ref, e), _row(t_ref, f)
        ce = _div(_cross(te, ter), ne * (1.0 + _dot(te, ter)))
        cf = _div(_cross(tf, tfr), nf * (1.0 + _dot(tf, tfr)))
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
    return F, J


@njit(cache=True, error_model="numpy")
def rft_forces(x, x_old, x_tangent, nodes, c, heads, tails, dl, dt, u_air, eta_perp, d_eta,
               tangent_jacobian, jacobian):
    """RFT drag F_k = -dl_k [eta_perp v_k + (eta_par - eta_perp) t_k t_k^T v_k] and dF/dq (paper, Eq. RFT).

    nodes: (n, m) node table of the block, slot c the loaded node; the node
    tangent t = s/|s|, s = sum over the block's edges (heads[j], tails[j]
    slots) of their unit tangents, from positions ``x_tangent`` (x, or x_old
    when lagged); v = (x_c - x_old_c)/dt - u_air (m/s); dl: (n,) m; eta_perp,
    d_eta = eta_par - eta_perp: Pa s. With ``tangent_jacobian`` the Jacobian
    includes dF/dt dt/dX of all block nodes. Returns F (n, 3m) in N and
    J (n, 3m, 3m) in N/m (empty (0, 3m, 3m) without ``jacobian``).
    """
    n, m = nodes.shape
    n_e = heads.shape[0]
    F = np.zeros((n, 3 * m))
    J = np.zeros((n if jacobian else 0, 3 * m, 3 * m))
    te = np.empty((n_e, 3))
    le = np.empty(n_e)
    u = (u_air[0], u_air[1], u_air[2])
    r0 = 3 * c
    for k in range(n):
        s = (0.0, 0.0, 0.0)
        for q in range(n_e):
            ev = _sub(_row(x_tangent, nodes[k, heads[q]]), _row(x_tangent, nodes[k, tails[q]]))
            length = math.sqrt(_dot(ev, ev))
            tq = _div(ev, length)
            s = _add(s, tq)
            _store(te, q, tq)
            le[q] = length
        ls = math.sqrt(_dot(s, s))
        t = _div(s, ls)
        ic = nodes[k, c]
        v = _div(_sub(_row(x, ic), _row(x_old, ic)), dt)
        v = _sub(v, u)
        tv = _dot(t, v)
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
            tq = _row(te, q)
            for i in range(3):
                # row i of dF/dt P: -b (tv (I - t t^T) + t_i (v - (v.t) t)^T)/|s| = -b (tv I - tv t t^T)_i/|s| - ...
                DP = (-b * ((tv if i == 0 else 0.0) - tv * t[i] * t[0] + t[i] * (v[0] - tv * t[0])) / ls,
                      -b * ((tv if i == 1 else 0.0) - tv * t[i] * t[1] + t[i] * (v[1] - tv * t[1])) / ls,
                      -b * ((tv if i == 2 else 0.0) - tv * t[i] * t[2] + t[i] * (v[2] - tv * t[2])) / ls)
                dpt = _dot(DP, tq)
                for j in range(3):
                    val = (DP[j] - dpt * tq[j]) / le[q]
                    J[k, r0 + i, ch + j] += val
                    J[k, r0 + i, ct + j] -= val
    return F, J
