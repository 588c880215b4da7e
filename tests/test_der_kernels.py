"""Checks of the vectorised Discrete Elastic Rods kernels (tests/reference/der.py, the oracle of the compiled kernels).

Derivative checks differentiate the energy of a stencil whose reference frames
follow the positions by time-parallel transport from a *base* configuration:
at q the reference frame of each edge is the transport of the base frame from
the base tangent to the tangent at q, the material frames are built from it and
the theta in q, and the reference twist is recomputed from the transported
frames (unwrapped against the base value).  The kernels' gradient and Hessian
are exact at the base configuration, whose frames are adapted to it.

Away from the base the kernel gradient is not the gradient of that energy: the
transported frames differ from frames transported from q itself by the holonomy
of parallel transport, a rotation about each tangent.  Its rate is
omega_e = (t_e x t_e0).de / (|e| (1 + t_e.t_e0)), and rotating a reference frame
by phi is the same as adding phi to theta, so the exact gradient at q is the
kernel gradient plus dE/dtheta_e * domega_e/dq (``exact_gradient`` below; it is
itself checked against differences of the energy).

Tolerances: central differences with step h have truncation error about
h^2/6 * |third derivative| and round-off about eps * |f| / h.  With edge lengths
and stiffnesses of order one and h = 1e-6 m, both are below 1e-9 relative to the
derivative scale, so rtol = 1e-6 keeps three orders of margin while any wrong
sign or missing term (an O(1e-2) to O(1) relative error) fails.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from reference import der as dk

SEED = 20240613
N_STENCILS = 8
H_FD = 1e-6
RTOL_FD = 1e-6


# ----------------------------------------------------------------- helpers


def unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def rotate(v, axis, angle):
    """Rodrigues rotation of v about the unit axis by angle (rad), vectorised."""
    c = np.cos(angle)[..., None]
    s = np.sin(angle)[..., None]
    return v * c + np.cross(axis, v) * s + axis * np.sum(axis * v, -1, keepdims=True) * (1 - c)


def random_units(rng, n):
    return unit(rng.normal(size=(n, 3)))


def random_rotation(rng):
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


def split(q):
    return q[:, 0:3], q[:, 3], q[:, 4:7], q[:, 7], q[:, 8:11]


@dataclass
class Base:
    """A base stencil configuration with reference frames adapted to it."""

    q0: np.ndarray  # (n,11) [x0, theta_e, x1, theta_f, x2]
    te: np.ndarray
    tf: np.ndarray
    a1e: np.ndarray
    a1f: np.ndarray
    ref: np.ndarray
    kappa_bar: np.ndarray
    twist_bar: np.ndarray
    voronoi: np.ndarray
    EI: np.ndarray
    GJ: np.ndarray
    rest: np.ndarray
    EA: np.ndarray


# name: (max turning angle, theta amplitude, extra reference twist amplitude)
STATES = {
    "straight": (0.0, 0.0, 0.0),
    "straight_twisted": (0.0, np.pi, 2.5),
    "bent": (np.pi / 3, 0.0, 0.0),
    "twisted": (np.pi / 3, np.pi, 2.5),
}


def make_base(state, n=N_STENCILS, seed=SEED):
    max_turn, theta_amp, ref_amp = STATES[state]
    rng = np.random.default_rng(seed)
    x0 = rng.normal(size=(n, 3))
    t_e = random_units(rng, n)
    axis = unit(np.cross(t_e, rng.normal(size=(n, 3))))
    t_f = rotate(t_e, axis, rng.uniform(0.0, max_turn, n))
    x1 = x0 + rng.uniform(0.5, 1.5, n)[:, None] * t_e
    x2 = x1 + rng.uniform(0.5, 1.5, n)[:, None] * t_f
    # Tangents exactly as the kernels compute them, so the frames are adapted.
    te = unit(x1 - x0)
    tf = unit(x2 - x1)
    a1e = rotate(dk.frames_from_tangents(te)[0], te, rng.uniform(-np.pi, np.pi, n))
    a1f = dk.parallel_transport(a1e, te, tf)
    if ref_amp:
        a1f = rotate(a1f, tf, rng.uniform(-ref_amp, ref_amp, n))
        # Unwrap onto random branches so that 2 pi bookkeeping is exercised.
        ref = dk.reference_twist(a1e, a1f, te, tf, 2 * np.pi * rng.integers(-1, 2, n))
    else:
        ref = dk.reference_twist(a1e, a1f, te, tf, np.zeros(n))
    theta = rng.uniform(-theta_amp, theta_amp, (n, 2))
    q0 = np.concatenate([x0, theta[:, :1], x1, theta[:, 1:], x2], axis=1)
    tau0 = theta[:, 1] - theta[:, 0] + ref
    return Base(
        q0=q0,
        te=te,
        tf=tf,
        a1e=a1e,
        a1f=a1f,
        ref=ref,
        kappa_bar=rng.uniform(-0.4, 0.4, (n, 2)),
        twist_bar=tau0 + rng.uniform(-0.5, 0.5, n),
        voronoi=rng.uniform(0.5, 1.5, n),
        EI=rng.uniform(1.0, 3.0, n),
        GJ=rng.uniform(1.0, 3.0, n),
        rest=np.linalg.norm(x1 - x0, axis=1) * rng.uniform(0.8, 1.2, n),
        EA=rng.uniform(1.0, 3.0, n),
    )


def transported(base, q):
    """Positions, angles, frames and reference twist at q, frames carried from the base."""
    x0, th_e, x1, th_f, x2 = split(q)
    te = unit(x1 - x0)
    tf = unit(x2 - x1)
    a1e = dk.parallel_transport(base.a1e, base.te, te)
    a1f = dk.parallel_transport(base.a1f, base.tf, tf)
    m1e, m2e = dk.material_frame(a1e, np.cross(te, a1e), th_e)
    m1f, m2f = dk.material_frame(a1f, np.cross(tf, a1f), th_f)
    ref = dk.reference_twist(a1e, a1f, te, tf, base.ref)
    return dict(x0=x0, x1=x1, x2=x2, th_e=th_e, th_f=th_f, te=te, tf=tf,
                m1e=m1e, m2e=m2e, m1f=m1f, m2f=m2f, ref=ref)


def kernel(kind, base, q):
    """The kernel's (energy, grad, hess) at q, with frames carried from the base."""
    if kind == "stretch":
        return dk.stretch(q[:, 0:3], q[:, 3:6], base.rest, base.EA)
    s = transported(base, q)
    if kind == "bend":
        return dk.bend(s["x0"], s["x1"], s["x2"], s["m1e"], s["m2e"], s["m1f"], s["m2f"],
                       base.kappa_bar, base.voronoi, base.EI)
    return dk.twist(s["x0"], s["x1"], s["x2"], s["th_e"], s["th_f"], s["ref"],
                    base.twist_bar, base.voronoi, base.GJ)


def base_q(kind, base):
    if kind == "stretch":
        return np.concatenate([base.q0[:, 0:3], base.q0[:, 4:7]], axis=1)
    return base.q0.copy()


def energy(kind, base, q):
    return kernel(kind, base, q)[0]


def exact_gradient(kind, base, q, naive=False):
    """Gradient at q of the energy with frames carried from the base configuration."""
    g = kernel(kind, base, q)[1]
    if kind == "stretch" or naive:
        return g
    x0, _, x1, _, x2 = split(q)
    return dk.transport_correction(g, x0, x1, x2, base.te, base.tf)


def fd_gradient(fun, q, h=H_FD):
    g = np.empty_like(q)
    for j in range(q.shape[1]):
        dq = np.zeros_like(q)
        dq[:, j] = h
        g[:, j] = (fun(q + dq) - fun(q - dq)) / (2 * h)
    return g


def fd_jacobian(fun, q, h=H_FD):
    cols = []
    for j in range(q.shape[1]):
        dq = np.zeros_like(q)
        dq[:, j] = h
        cols.append((fun(q + dq) - fun(q - dq)) / (2 * h))
    return np.stack(cols, axis=-1)


def relative_error(approx, exact):
    """Per-stencil max abs error over the per-stencil max abs of the exact value."""
    axes = tuple(range(1, exact.ndim))
    scale = np.max(np.abs(exact), axis=axes)
    assert np.all(scale > 0), "derivative identically zero: check would be vacuous"
    return np.max(np.abs(approx - exact), axis=axes) / scale


KINDS = ["stretch", "bend", "twist"]
FRAMED = ["bend", "twist"]


# ------------------------------------------------------- derivative checks


@pytest.mark.parametrize("state", list(STATES))
@pytest.mark.parametrize("kind", KINDS)
def test_gradient_matches_central_differences(kind, state):
    base = make_base(state)
    q = base_q(kind, base)
    _, g, _ = kernel(kind, base, q)
    g_fd = fd_gradient(lambda p: energy(kind, base, p), q)
    assert np.all(relative_error(g_fd, g) < RTOL_FD)


@pytest.mark.parametrize("state", list(STATES))
@pytest.mark.parametrize("kind", KINDS)
def test_hessian_matches_central_differences_of_gradient(kind, state):
    base = make_base(state)
    q = base_q(kind, base)
    _, _, hess = kernel(kind, base, q)
    h_fd = fd_jacobian(lambda p: exact_gradient(kind, base, p), q)
    assert np.all(relative_error(h_fd, hess) < RTOL_FD)


@pytest.mark.parametrize("kind", KINDS)
def test_hessian_matches_second_differences_of_energy(kind):
    # Independent of the holonomy correction.  Step 1e-4: truncation ~h^2/12 *
    # fourth derivative ~1e-9, round-off ~eps |E| / h^2 ~1e-8; rtol 1e-5.
    base = make_base("twisted", seed=SEED + 1)
    q = base_q(kind, base)
    _, _, hess = kernel(kind, base, q)
    h = 1e-4
    ndof = q.shape[1]
    h_fd = np.empty_like(hess)
    eye = np.eye(ndof) * h
    for i in range(ndof):
        for j in range(ndof):
            di = np.broadcast_to(eye[i], q.shape)
            dj = np.broadcast_to(eye[j], q.shape)
            h_fd[:, i, j] = (
                energy(kind, base, q + di + dj) - energy(kind, base, q + di - dj)
                - energy(kind, base, q - di + dj) + energy(kind, base, q - di - dj)
            ) / (4 * h * h)
    assert np.all(relative_error(h_fd, hess) < 1e-5)


@pytest.mark.parametrize("kind", FRAMED)
def test_exact_gradient_away_from_base(kind):
    """The holonomy-corrected gradient is the true gradient at a perturbed state."""
    base = make_base("twisted", seed=SEED + 2)
    rng = np.random.default_rng(SEED + 3)
    q = base.q0 + 0.1 * rng.normal(size=base.q0.shape)
    g_fd = fd_gradient(lambda p: energy(kind, base, p), q)
    assert np.all(relative_error(exact_gradient(kind, base, q), g_fd) < RTOL_FD)
    # The correction is not vacuous: the bare kernel gradient is off at O(0.1).
    assert np.all(relative_error(exact_gradient(kind, base, q, naive=True), g_fd) > 1e-4)


@pytest.mark.parametrize("kind", FRAMED)
def test_naive_gradient_jacobian_has_hessian_as_symmetric_part(kind):
    """Differencing the bare kernel gradient misses only an antisymmetric holonomy term."""
    base = make_base("twisted", seed=SEED + 4)
    _, _, hess = kernel(kind, base, base.q0)
    jac = fd_jacobian(lambda p: exact_gradient(kind, base, p, naive=True), base.q0)
    sym = 0.5 * (jac + np.swapaxes(jac, 1, 2))
    assert np.all(relative_error(sym, hess) < RTOL_FD)
    assert np.all(relative_error(jac, hess) > 1e-4)


def remainder_slope(h, r):
    return np.polyfit(np.log(h), np.log(r), 1)[0]


@pytest.mark.parametrize("state", ["bent", "twisted"])
@pytest.mark.parametrize("kind", KINDS)
def test_taylor_remainders_are_second_order(kind, state):
    base = make_base(state, seed=SEED + 5)
    q = base_q(kind, base)
    e0, g0, h0 = kernel(kind, base, q)
    d = np.random.default_rng(SEED + 6).normal(size=q.shape)
    steps = 1e-2 * 0.5 ** np.arange(10)
    r_energy, r_grad = [], []
    for h in steps:
        qh = q + h * d
        r_energy.append(np.abs(energy(kind, base, qh) - e0 - h * np.sum(g0 * d, 1)))
        r_grad.append(np.linalg.norm(
            exact_gradient(kind, base, qh) - g0 - h * np.einsum("nij,nj->ni", h0, d), axis=1))
    r_energy = np.array(r_energy)
    r_grad = np.array(r_grad)
    for i in range(q.shape[0]):
        assert remainder_slope(steps, r_energy[:, i]) > 1.8
        assert remainder_slope(steps, r_grad[:, i]) > 1.8


# ---------------------------------------------------------- structure checks


@pytest.mark.parametrize("state", list(STATES))
@pytest.mark.parametrize("kind", KINDS)
def test_hessians_are_symmetric(kind, state):
    base = make_base(state)
    _, _, hess = kernel(kind, base, base_q(kind, base))
    assert np.all(relative_error(np.swapaxes(hess, 1, 2), hess) < 1e-13)


@pytest.mark.parametrize("kind", KINDS)
def test_rigid_motion_invariance(kind):
    base = make_base("twisted", seed=SEED + 7)
    rng = np.random.default_rng(SEED + 8)
    rot = random_rotation(rng)
    shift = rng.normal(size=3) * 10.0
    x0, th_e, x1, th_f, x2 = split(base.q0)
    s = transported(base, base.q0)
    moved = {k: s[k] @ rot.T for k in ("te", "tf", "m1e", "m2e", "m1f", "m2f")}
    y0, y1, y2 = (x @ rot.T + shift for x in (x0, x1, x2))
    a1e, a1f = base.a1e @ rot.T, base.a1f @ rot.T
    ref = dk.reference_twist(a1e, a1f, moved["te"], moved["tf"], base.ref)
    np.testing.assert_allclose(ref, base.ref, rtol=1e-12, atol=1e-12)
    if kind == "stretch":
        e1, g1, h1 = dk.stretch(x0, x1, base.rest, base.EA)
        e2, g2, h2 = dk.stretch(y0, y1, base.rest, base.EA)
        blocks = [slice(0, 3), slice(3, 6)]
        ndof = 6
    else:
        if kind == "bend":
            args = (base.kappa_bar, base.voronoi, base.EI)
            e1, g1, h1 = dk.bend(x0, x1, x2, s["m1e"], s["m2e"], s["m1f"], s["m2f"], *args)
            e2, g2, h2 = dk.bend(y0, y1, y2, moved["m1e"], moved["m2e"],
                                 moved["m1f"], moved["m2f"], *args)
        else:
            args = (base.twist_bar, base.voronoi, base.GJ)
            e1, g1, h1 = dk.twist(x0, x1, x2, th_e, th_f, base.ref, *args)
            e2, g2, h2 = dk.twist(y0, y1, y2, th_e, th_f, ref, *args)
        blocks = [slice(0, 3), slice(4, 7), slice(8, 11)]
        ndof = 11
    np.testing.assert_allclose(e2, e1, rtol=1e-12)
    # Gradient and Hessian rotate with the positions (angles are unaffected).
    big = np.eye(ndof)
    for b in blocks:
        big[b, b] = rot
    assert np.all(relative_error(g2, g1 @ big.T) < 1e-11)
    assert np.all(relative_error(h2, big @ h1 @ big.T) < 1e-11)


@pytest.mark.parametrize("kind", KINDS)
def test_straight_untwisted_rod_is_stress_free(kind):
    rng = np.random.default_rng(SEED + 9)
    n = N_STENCILS
    t = np.concatenate([random_units(rng, n - 3), np.eye(3)])
    x0 = rng.normal(size=(n, 3))
    le, lf = rng.uniform(0.5, 1.5, (2, n))
    x1 = x0 + le[:, None] * t
    x2 = x1 + lf[:, None] * t
    te, tf = unit(x1 - x0), unit(x2 - x1)
    a1e, a2e = dk.frames_from_tangents(te)
    a1f = dk.parallel_transport(a1e, te, tf)
    a2f = np.cross(tf, a1f)
    theta = rng.uniform(-np.pi, np.pi, n)
    ref = dk.reference_twist(a1e, a1f, te, tf, np.zeros(n))
    stiff = 2.0
    if kind == "stretch":
        e, g, _ = dk.stretch(x0, x1, np.linalg.norm(x1 - x0, axis=1), stiff)
    elif kind == "bend":
        m1e, m2e = dk.material_frame(a1e, a2e, theta)
        m1f, m2f = dk.material_frame(a1f, a2f, theta)
        e, g, _ = dk.bend(x0, x1, x2, m1e, m2e, m1f, m2f, np.zeros((n, 2)), 1.0, stiff)
    else:
        e, g, _ = dk.twist(x0, x1, x2, theta, theta, ref, np.zeros(n), 1.0, stiff)
    # Only round-off in the tangents (~1e-16) survives.
    assert np.all(np.abs(e) < 1e-28)
    assert np.all(np.abs(g) < 1e-13)


@pytest.mark.parametrize("kind", KINDS)
def test_batch_equals_single_stencil_evaluation(kind):
    base = make_base("twisted", seed=SEED + 10)
    q = base_q(kind, base)
    batch = kernel(kind, base, q)
    for i in range(q.shape[0]):
        one = Base(**{k: v[i:i + 1] for k, v in vars(base).items()})
        single = kernel(kind, one, q[i:i + 1])
        for b, s in zip(batch, single):
            np.testing.assert_allclose(b[i:i + 1], s, rtol=1e-13, atol=1e-13)


def test_scalar_and_array_constants_agree():
    base = make_base("twisted", seed=SEED + 11)
    x0, th_e, x1, th_f, x2 = split(base.q0)
    n = x0.shape[0]
    s = transported(base, base.q0)
    for a, b in zip(dk.stretch(x0, x1, 0.9, 2.5), dk.stretch(x0, x1, np.full(n, 0.9), np.full(n, 2.5))):
        np.testing.assert_array_equal(a, b)
    frames = (s["m1e"], s["m2e"], s["m1f"], s["m2f"])
    for a, b in zip(dk.bend(x0, x1, x2, *frames, base.kappa_bar, 1.1, 2.0),
                    dk.bend(x0, x1, x2, *frames, base.kappa_bar, np.full(n, 1.1), np.full(n, 2.0))):
        np.testing.assert_array_equal(a, b)
    for a, b in zip(dk.twist(x0, x1, x2, th_e, th_f, base.ref, base.twist_bar, 1.1, 2.0),
                    dk.twist(x0, x1, x2, th_e, th_f, base.ref, base.twist_bar,
                             np.full(n, 1.1), np.full(n, 2.0))):
        np.testing.assert_array_equal(a, b)


def test_stretch_closed_form():
    rng = np.random.default_rng(SEED + 12)
    n = N_STENCILS
    x0 = rng.normal(size=(n, 3))
    length = rng.uniform(0.5, 1.5, n)
    x1 = x0 + length[:, None] * random_units(rng, n)
    rest = rng.uniform(0.5, 1.5, n)
    e, _, _ = dk.stretch(x0, x1, rest, 3.0)
    np.testing.assert_allclose(e, 0.5 * 3.0 * rest * (length / rest - 1) ** 2, rtol=1e-12)


# ---------------------------------------------------------- frame utilities


def test_parallel_transport_identity_and_rotation():
    rng = np.random.default_rng(SEED + 13)
    n = 50
    t1 = random_units(rng, n)
    t2 = rotate(t1, unit(np.cross(t1, rng.normal(size=(n, 3)))), rng.uniform(0, 3.0, n))
    u = rng.normal(size=(n, 3))
    assert np.array_equal(dk.parallel_transport(u, t1, t1), u)
    np.testing.assert_allclose(dk.parallel_transport(t1, t1, t2), t2, atol=1e-14)
    pu = dk.parallel_transport(u, t1, t2)
    np.testing.assert_allclose(np.linalg.norm(pu, axis=1), np.linalg.norm(u, axis=1), rtol=1e-13)
    # Vectors along the rotation axis t1 x t2 are fixed.
    b = np.cross(t1, t2)
    np.testing.assert_allclose(dk.parallel_transport(b, t1, t2), b, atol=1e-14)
    # Orthogonal map: inner products and handedness are kept.
    v = rng.normal(size=(n, 3))
    pv = dk.parallel_transport(v, t1, t2)
    np.testing.assert_allclose(np.sum(pu * pv, 1), np.sum(u * v, 1), rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(np.cross(pu, pv), dk.parallel_transport(np.cross(u, v), t1, t2),
                               rtol=1e-12, atol=1e-12)


def test_parallel_transport_nearly_equal_and_antiparallel():
    rng = np.random.default_rng(SEED + 14)
    n = 20
    t1 = random_units(rng, n)
    u = rng.normal(size=(n, 3))
    for eps in (1e-8, 1e-12, 1e-15):
        t2 = unit(t1 + eps * rng.normal(size=(n, 3)))
        pu = dk.parallel_transport(u, t1, t2)
        assert np.all(np.isfinite(pu))
        np.testing.assert_allclose(pu, u, atol=10 * eps * np.abs(u).max() + 1e-15)
    pa = dk.parallel_transport(u, t1, -t1)
    assert np.all(np.isfinite(pa))
    np.testing.assert_allclose(dk.parallel_transport(t1, t1, -t1), -t1, atol=1e-14)
    np.testing.assert_allclose(np.linalg.norm(pa, axis=1), np.linalg.norm(u, axis=1), rtol=1e-13)


def test_reference_twist_recovers_angle_and_unwraps():
    rng = np.random.default_rng(SEED + 15)
    n = 40
    te = random_units(rng, n)
    tf = rotate(te, unit(np.cross(te, rng.normal(size=(n, 3)))), rng.uniform(0, 1.2, n))
    a1e = dk.frames_from_tangents(te)[0]
    psi = rng.uniform(-3.1, 3.1, n)
    a1f = rotate(dk.parallel_transport(a1e, te, tf), tf, psi)
    np.testing.assert_allclose(dk.reference_twist(a1e, a1f, te, tf, np.zeros(n)), psi, atol=1e-13)
    k = rng.integers(-3, 4, n)
    prev = psi + 2 * np.pi * k + rng.uniform(-3.0, 3.0, n)
    np.testing.assert_allclose(dk.reference_twist(a1e, a1f, te, tf, prev),
                               psi + 2 * np.pi * k, atol=1e-12)


def test_curvature_binormal():
    rng = np.random.default_rng(SEED + 16)
    n = 30
    te = random_units(rng, n)
    axis = unit(np.cross(te, rng.normal(size=(n, 3))))
    phi = rng.uniform(0, 2.5, n)
    tf = rotate(te, axis, phi)
    kb = dk.curvature_binormal(te, tf)
    np.testing.assert_allclose(kb, 2 * np.tan(phi / 2)[:, None] * axis, rtol=1e-12, atol=1e-14)
    assert np.array_equal(dk.curvature_binormal(te, te), np.zeros((n, 3)))


def test_material_frame():
    rng = np.random.default_rng(SEED + 17)
    n = 30
    t = random_units(rng, n)
    a1, a2 = dk.frames_from_tangents(t)
    theta = rng.uniform(-np.pi, np.pi, n)
    m1, m2 = dk.material_frame(a1, a2, theta)
    np.testing.assert_allclose(np.sum(m1 * a1, 1), np.cos(theta), atol=1e-14)
    np.testing.assert_allclose(np.sum(m1 * a2, 1), np.sin(theta), atol=1e-14)
    np.testing.assert_allclose(np.cross(m1, m2), t, atol=1e-14)
    np.testing.assert_allclose(np.sum(m1 * m2, 1), 0, atol=1e-15)
    q1, q2 = dk.material_frame(a1, a2, np.full(n, np.pi / 2))
    np.testing.assert_allclose(q1, a2, atol=1e-15)
    np.testing.assert_allclose(q2, -a1, atol=1e-15)


def test_frames_from_tangents_any_direction():
    rng = np.random.default_rng(SEED + 18)
    special = np.concatenate([np.eye(3), -np.eye(3), unit(np.ones((1, 3))), unit(-np.ones((1, 3))),
                              unit(np.array([[1.0, 1.0, 0.0], [0.0, 1e-300, 1.0]]))])
    t = np.concatenate([random_units(rng, 100), special])
    a1, a2 = dk.frames_from_tangents(t)
    for v in (a1, a2):
        assert np.all(np.isfinite(v))
        np.testing.assert_allclose(np.linalg.norm(v, axis=1), 1, atol=1e-14)
        np.testing.assert_allclose(np.sum(v * t, 1), 0, atol=1e-14)
    np.testing.assert_allclose(np.sum(a1 * a2, 1), 0, atol=1e-14)
    np.testing.assert_allclose(np.cross(a1, a2), t, atol=1e-14)
