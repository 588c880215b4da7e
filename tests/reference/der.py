"""Vectorised Discrete Elastic Rods kernels: energies, gradients and Hessians.

Stretching, bending and twisting energies of Discrete Elastic Rods (Bergou et
al. 2008, 2010; Jawed, Novelia & O'Reilly, "A primer on the kinematics of
discrete elastic rods", 2018), evaluated for many stencils at once.  Every
argument and result carries a leading stencil axis ``n``; material constants
may be scalars or ``(n,)`` arrays.  SI units throughout: lengths in m, angles
in rad, EA in N, EI and GJ in N m^2, energies in J.  Curvatures and twists are
the dimensionless *integrated* DER quantities.

Gradients are dE/dq (not forces) and Hessians are d2E/dq2.  Bend and twist act
on the 11-DOF stencil ``[x0(3), theta_e, x1(3), theta_f, x2(3)]`` with edges
``e = x1 - x0`` and ``f = x2 - x1``.  Reference frames are functions of the
positions through time-parallel transport, so the derivatives are exact at a
configuration whose reference frames are adapted to its tangents (the usual
DER state after each frame update).  With frames carried from an older
configuration (tangent t_old) the gradient of the carried-frame energy differs
from these by the holonomy of parallel transport, dE/dtheta times
(t x t_old) / (|e| (1 + t.t_old)) per edge, so update the frames first.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "stretch",
    "parallel_transport",
    "material_frame",
    "reference_twist",
    "curvature_binormal",
    "bend",
    "twist",
    "frames_from_tangents",
]

_I3 = np.eye(3)

# Edge coordinates y = [e(3), theta_e, f(3), theta_f] of the stencil DOFs q: e = x1 - x0, f = x2 - x1.


def _dot(a, b):
    return np.einsum("ni,ni->n", a, b)


def _outer(a, b):
    return a[:, :, None] * b[:, None, :]


def cross(a, b):
    """Row-wise cross product of (n,3) arrays (np.cross without its axis handling)."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def _skew(a):
    """Cross-product matrices [a]x with [a]x b = a x b, shape (n,3,3)."""
    s = np.zeros(a.shape[:-1] + (3, 3))
    s[..., 0, 1], s[..., 0, 2] = -a[..., 2], a[..., 1]
    s[..., 1, 0], s[..., 1, 2] = a[..., 2], -a[..., 0]
    s[..., 2, 0], s[..., 2, 1] = -a[..., 1], a[..., 0]
    return s


def _per_stencil(value, n):
    return np.broadcast_to(np.asarray(value, dtype=float), (n,))


def _sym(a):
    return a + np.swapaxes(a, -1, -2)


def _columns_to_stencil(a):
    """a @ T for a (..., 8) array: e = x1 - x0 and f = x2 - x1 spread onto [x0, te, x1, tf, x2]."""
    e, f = a[..., 0:3], a[..., 4:7]
    return np.concatenate([-e, a[..., 3:4], e - f, a[..., 7:8], f], axis=-1)


def _to_stencil(grad_y, hess_y):
    """Map derivatives in edge coordinates y to stencil DOFs q (y = T q): T^T H T by slicing."""
    right = _columns_to_stencil(hess_y)                                   # H T, (n, 8, 11)
    return _columns_to_stencil(grad_y), np.swapaxes(_columns_to_stencil(np.swapaxes(right, 1, 2)), 1, 2)


def stretch(x0, x1, rest_length, EA):
    """Stretching energy E = 1/2 EA L (|x1 - x0|/L - 1)^2 of edges (J).

    x0, x1: (n,3) end points (m); rest_length L: (n,) or scalar (m); EA: (n,)
    or scalar (N).  Returns energy (n,), grad (n,6) and hess (n,6,6) with DOF
    order [x0, x1].
    """
    x0 = np.asarray(x0, dtype=float)
    x1 = np.asarray(x1, dtype=float)
    n = x0.shape[0]
    L = _per_stencil(rest_length, n)
    EA = _per_stencil(EA, n)
    e = x1 - x0
    length = np.linalg.norm(e, axis=1)
    t = e / length[:, None]
    strain = length / L - 1.0
    energy = 0.5 * EA * L * strain**2
    g_e = (EA * strain)[:, None] * t
    tt = _outer(t, t)
    # d2E/de2 = EA/L t t^T + EA eps/|e| (I - t t^T)
    h_e = (EA / L)[:, None, None] * tt + (EA * strain / length)[:, None, None] * (_I3 - tt)
    grad = np.concatenate([-g_e, g_e], axis=1)
    hess = np.empty((n, 6, 6))
    hess[:, :3, :3] = h_e
    hess[:, 3:, 3:] = h_e
    hess[:, :3, 3:] = -h_e
    hess[:, 3:, :3] = -h_e
    return energy, grad, hess


def parallel_transport(u, t1, t2):
    """Transport vectors u from unit tangent t1 to unit tangent t2.

    Applies the rotation about b = t1 x t2 that maps t1 to t2 (Rodrigues form
    u + b x u + b x (b x u)/(1 + t1.t2), smooth for nearly equal tangents and
    the exact identity when t1 == t2).  For antiparallel tangents
    (1 + t1.t2 < 1e-12) the rotation is undefined; this returns the rotation by pi about the first vector of
    ``frames_from_tangents(t1)``, which is perpendicular to t1.
    """
    u = np.asarray(u, dtype=float)
    t1 = np.asarray(t1, dtype=float)
    t2 = np.asarray(t2, dtype=float)
    b = cross(t1, t2)
    denom = 1.0 + _dot(t1, t2)
    anti = denom < 1e-12
    safe = np.where(anti, 1.0, denom)
    out = u + cross(b, u) + cross(b, cross(b, u)) / safe[:, None]
    if np.any(anti):
        p, _ = frames_from_tangents(t1[anti])
        ua = u[anti]
        out[anti] = 2.0 * _dot(p, ua)[:, None] * p - ua
    return out


def material_frame(a1, a2, theta):
    """Material frame rotated by theta (rad) about the tangent from (a1, a2).

    m1 = cos(theta) a1 + sin(theta) a2, m2 = -sin(theta) a1 + cos(theta) a2.
    """
    a1 = np.asarray(a1, dtype=float)
    a2 = np.asarray(a2, dtype=float)
    c = np.cos(np.asarray(theta, dtype=float))[..., None]
    s = np.sin(np.asarray(theta, dtype=float))[..., None]
    return c * a1 + s * a2, -s * a1 + c * a2


def reference_twist(a1_e, a1_f, te, tf, previous):
    """Reference twist (rad) at the node between edges e and f.

    Signed angle about tf from the space-parallel transport of a1_e (te to tf)
    to a1_f, shifted by a multiple of 2 pi to lie within pi of ``previous``.
    """
    a1_f = np.asarray(a1_f, dtype=float)
    tf = np.asarray(tf, dtype=float)
    p = parallel_transport(a1_e, te, tf)
    angle = np.arctan2(_dot(cross(p, a1_f), tf), _dot(p, a1_f))
    previous = np.asarray(previous, dtype=float)
    return angle + 2.0 * np.pi * np.round((previous - angle) / (2.0 * np.pi))


def curvature_binormal(te, tf):
    """Discrete curvature binormal kb = 2 te x tf / (1 + te.tf) (dimensionless)."""
    te = np.asarray(te, dtype=float)
    tf = np.asarray(tf, dtype=float)
    return 2.0 * cross(te, tf) / (1.0 + _dot(te, tf))[:, None]


def _edge_geometry(x0, x1, x2):
    x0 = np.asarray(x0, dtype=float)
    e = np.asarray(x1, dtype=float) - x0
    f = np.asarray(x2, dtype=float) - np.asarray(x1, dtype=float)
    ne = np.linalg.norm(e, axis=1)
    nf = np.linalg.norm(f, axis=1)
    te = e / ne[:, None]
    tf = f / nf[:, None]
    chi = 1.0 + _dot(te, tf)
    kb = 2.0 * cross(te, tf) / chi[:, None]
    return te, tf, ne, nf, chi, kb


def bend(x0, x1, x2, m1e, m2e, m1f, m2f, kappa_bar, voronoi_length, EI):
    """Bending energy E = EI/(2 l) ((kappa1 - kbar1)^2 + (kappa2 - kbar2)^2) (J).

    kappa1 = 1/2 kb.(m2e + m2f), kappa2 = -1/2 kb.(m1e + m1f) with material
    frames (m1, m2) of edges e = x1 - x0 and f = x2 - x1.  kappa_bar: (n,2);
    voronoi_length l: (n,) or scalar (m); EI: (n,) or scalar (N m^2).
    Returns energy (n,), grad (n,11), hess (n,11,11) in the stencil DOF order
    [x0, theta_e, x1, theta_f, x2] (closed forms of Bergou 2010 / the primer).
    """
    te, tf, ne, nf, chi, kb = _edge_geometry(x0, x1, x2)
    m1e, m2e, m1f, m2f = (np.asarray(m, dtype=float) for m in (m1e, m2e, m1f, m2f))
    n = te.shape[0]
    kappa_bar = np.broadcast_to(np.asarray(kappa_bar, dtype=float), (n, 2))
    stiff = _per_stencil(EI, n) / _per_stencil(voronoi_length, n)

    tt = (te + tf) / chi[:, None]
    d1t = (m1e + m1f) / chi[:, None]
    d2t = (m2e + m2f) / chi[:, None]
    kappa1 = 0.5 * _dot(kb, m2e + m2f)
    kappa2 = -0.5 * _dot(kb, m1e + m1f)

    # Curvature gradients in edge coordinates y = [e, theta_e, f, theta_f].
    g1 = np.empty((n, 8))
    g2 = np.empty((n, 8))
    g1[:, 0:3] = (-kappa1[:, None] * tt + cross(tf, d2t)) / ne[:, None]
    g1[:, 4:7] = (-kappa1[:, None] * tt - cross(te, d2t)) / nf[:, None]
    g2[:, 0:3] = (-kappa2[:, None] * tt - cross(tf, d1t)) / ne[:, None]
    g2[:, 4:7] = (-kappa2[:, None] * tt + cross(te, d1t)) / nf[:, None]
    g1[:, 3] = -0.5 * _dot(kb, m1e)
    g1[:, 7] = -0.5 * _dot(kb, m1f)
    g2[:, 3] = -0.5 * _dot(kb, m2e)
    g2[:, 7] = -0.5 * _dot(kb, m2f)

    ne2 = (ne * ne)[:, None, None]
    nf2 = (nf * nf)[:, None, None]
    nef = (ne * nf)[:, None, None]
    c3 = chi[:, None, None]
    k1 = kappa1[:, None, None]
    k2 = kappa2[:, None, None]
    tt_tt = _outer(tt, tt)
    proj_e = _I3 - _outer(te, te)
    proj_f = _I3 - _outer(tf, tf)
    id_tetf = _I3 + _outer(te, tf)

    h1 = np.zeros((n, 8, 8))
    h2 = np.zeros((n, 8, 8))
    tf_d2t = cross(tf, d2t)
    te_d2t = cross(te, d2t)
    tf_d1t = cross(tf, d1t)
    te_d1t = cross(te, d1t)
    # Same-edge blocks are symmetric: the antisymmetric part of d(grad)/dq is the
    # holonomy of time-parallel transport, which the frame dependence cancels.
    h1[:, 0:3, 0:3] = (
        (2.0 * k1 * tt_tt - _sym(_outer(tf_d2t, tt))) / ne2
        - k1 / (c3 * ne2) * proj_e
        + _sym(_outer(kb, m2e)) / (4.0 * ne2)
    )
    h1[:, 4:7, 4:7] = (
        (2.0 * k1 * tt_tt + _sym(_outer(te_d2t, tt))) / nf2
        - k1 / (c3 * nf2) * proj_f
        + _sym(_outer(kb, m2f)) / (4.0 * nf2)
    )
    h1[:, 0:3, 4:7] = -k1 / (c3 * nef) * id_tetf + (
        2.0 * k1 * tt_tt - _outer(tf_d2t, tt) + _outer(tt, te_d2t) - _skew(d2t)
    ) / nef
    h2[:, 0:3, 0:3] = (
        (2.0 * k2 * tt_tt + _sym(_outer(tf_d1t, tt))) / ne2
        - k2 / (c3 * ne2) * proj_e
        - _sym(_outer(kb, m1e)) / (4.0 * ne2)
    )
    h2[:, 4:7, 4:7] = (
        (2.0 * k2 * tt_tt - _sym(_outer(te_d1t, tt))) / nf2
        - k2 / (c3 * nf2) * proj_f
        - _sym(_outer(kb, m1f)) / (4.0 * nf2)
    )
    h2[:, 0:3, 4:7] = -k2 / (c3 * nef) * id_tetf + (
        2.0 * k2 * tt_tt + _outer(tf_d1t, tt) - _outer(tt, te_d1t) + _skew(d1t)
    ) / nef
    for h in (h1, h2):
        h[:, 4:7, 0:3] = np.swapaxes(h[:, 0:3, 4:7], 1, 2)

    h1[:, 3, 3] = -0.5 * _dot(kb, m2e)
    h1[:, 7, 7] = -0.5 * _dot(kb, m2f)
    h2[:, 3, 3] = 0.5 * _dot(kb, m1e)
    h2[:, 7, 7] = 0.5 * _dot(kb, m1f)

    # Mixed blocks d2 kappa_i/(d edge d theta_edge'), with m the m_i of edge'.
    for h, m_e, m_f in ((h1, m1e, m1f), (h2, m2e, m2f)):
        for col, m in ((3, m_e), (7, m_f)):
            a = 0.5 * _dot(kb, m)[:, None] * tt
            h[:, 0:3, col] = (a - cross(tf, m) / chi[:, None]) / ne[:, None]
            h[:, 4:7, col] = (a + cross(te, m) / chi[:, None]) / nf[:, None]
            h[:, col, 0:3] = h[:, 0:3, col]
            h[:, col, 4:7] = h[:, 4:7, col]

    d1 = kappa1 - kappa_bar[:, 0]
    d2 = kappa2 - kappa_bar[:, 1]
    energy = 0.5 * stiff * (d1 * d1 + d2 * d2)
    grad_y = stiff[:, None] * (d1[:, None] * g1 + d2[:, None] * g2)
    hess_y = stiff[:, None, None] * (
        _outer(g1, g1) + _outer(g2, g2) + d1[:, None, None] * h1 + d2[:, None, None] * h2
    )
    grad, hess = _to_stencil(grad_y, hess_y)
    return energy, grad, hess


def twist(x0, x1, x2, theta_e, theta_f, ref_twist, twist_bar, voronoi_length, GJ):
    """Twisting energy E = GJ/(2 l) (tau - tau_bar)^2 (J), tau = theta_f - theta_e + m_ref.

    theta_e, theta_f, ref_twist m_ref, twist_bar tau_bar: (n,) (rad);
    voronoi_length l: (n,) or scalar (m); GJ: (n,) or scalar (N m^2).
    d m_ref/de = kb/(2|e|), d m_ref/df = kb/(2|f|).  Returns energy (n,),
    grad (n,11), hess (n,11,11) in the stencil DOF order.
    """
    te, tf, ne, nf, chi, kb = _edge_geometry(x0, x1, x2)
    n = te.shape[0]
    stiff = _per_stencil(GJ, n) / _per_stencil(voronoi_length, n)
    tau = (
        np.asarray(theta_f, dtype=float)
        - np.asarray(theta_e, dtype=float)
        + np.asarray(ref_twist, dtype=float)
    )
    dtau = tau - np.asarray(twist_bar, dtype=float)

    g = np.zeros((n, 8))
    g[:, 0:3] = 0.5 * kb / ne[:, None]
    g[:, 3] = -1.0
    g[:, 4:7] = 0.5 * kb / nf[:, None]
    g[:, 7] = 1.0

    tt = (te + tf) / chi[:, None]
    h = np.zeros((n, 8, 8))
    # Symmetrised same-edge blocks, as in bend (holonomy of the transported frames).
    h[:, 0:3, 0:3] = -0.25 * _sym(_outer(kb, te + tt)) / (ne * ne)[:, None, None]
    h[:, 4:7, 4:7] = -0.25 * _sym(_outer(kb, tf + tt)) / (nf * nf)[:, None, None]
    h[:, 0:3, 4:7] = (
        0.5 * (2.0 / chi[:, None, None] * _skew(te) - _outer(kb, tt)) / (ne * nf)[:, None, None]
    )
    h[:, 4:7, 0:3] = np.swapaxes(h[:, 0:3, 4:7], 1, 2)

    energy = 0.5 * stiff * dtau**2
    grad_y = (stiff * dtau)[:, None] * g
    hess_y = stiff[:, None, None] * (_outer(g, g) + dtau[:, None, None] * h)
    grad, hess = _to_stencil(grad_y, hess_y)
    return energy, grad, hess


def frames_from_tangents(t):
    """Orthonormal (a1, a2) perpendicular to unit tangents t, with a1 x a2 = t.

    a1 is the coordinate axis least aligned with t, projected onto the plane
    normal to t and normalised; a2 = t x a1.  Robust for any direction.
    """
    t = np.asarray(t, dtype=float)
    axis = _I3[np.argmin(np.abs(t), axis=-1)]
    a1 = axis - _dot(axis, t)[:, None] * t
    a1 /= np.linalg.norm(a1, axis=-1)[:, None]
    return a1, cross(t, a1)


def transport_correction(grad, x0, x1, x2, te_ref, tf_ref):
    """Exact position gradient when frames are carried by time-parallel transport.

    The reference frames at q are transported from the tangents ``te_ref``,
    ``tf_ref`` of the last accepted step; moving a position then also rotates
    the carried frame about its tangent at the rate
    c = (t x t_ref) / (|e| (1 + t . t_ref)), which acts like a change of theta.
    Adds dE/dtheta * c to the kernel gradient ``grad`` (n, 11); zero when the
    tangents equal the reference ones, where ``bend``/``twist`` Hessians are
    the exact second derivatives.
    """
    e = x1 - x0
    f = x2 - x1
    ne = np.linalg.norm(e, axis=-1)
    nf = np.linalg.norm(f, axis=-1)
    te, tf = e / ne[:, None], f / nf[:, None]
    ce = cross(te, te_ref) / (ne * (1.0 + _dot(te, te_ref)))[:, None]
    cf = cross(tf, tf_ref) / (nf * (1.0 + _dot(tf, tf_ref)))[:, None]
    out = grad.copy()
    g_e, g_f = grad[:, 3:4], grad[:, 7:8]
    out[:, 0:3] -= g_e * ce
    out[:, 4:7] += g_e * ce - g_f * cf
    out[:, 8:11] += g_f * cf
    return out
