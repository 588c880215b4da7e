"""Lighthill's slender-body integral equation for straight parallel threads, by a panel method.

The test's independent model of docs/hydrodynamics.md: it shares no code with
the production kernels (gossamer_plugins.slender_body). For threads of
length L and radius a along e_z, moving rigidly at U, the force per length f
that each exerts on the air solves (Lighthill 1976, delta = a sqrt(e)/2)

    U = f_perp(s)/(4 pi mu) + 1/(8 pi mu) [int_{|s'-s|>delta} S(0, s - s') f(s') ds'
                                           + sum over the other threads int S(r_AB, s - s') f_B(s') ds'].

f is piecewise constant on M equal panels, the equation holds at their
midpoints, and every panel integral is exact (logs and asinh). Two threads
side by side at distance d (along e_x) move alike, so f_B is f_A mirrored
in the plane between them (x-components change sign) for motion in that
plane, and minus the mirror image for motion along e_x (the mirror reverses
that motion, and f is linear in U); the unknowns are f_A's components.
"""

from __future__ import annotations

import math

import numpy as np


def _self_log(c, edges, delta):
    """int over each panel of 1/|c_i - s'| ds' outside |s' - c_i| < delta: (M, M)."""
    a, b = edges[None, :-1], edges[None, 1:]
    ci = c[:, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        above = np.log((ci - a) / (ci - b))          # panel below c_i
        below = np.log((b - ci) / (a - ci))          # panel above c_i
    out = np.where(ci > b, above, below)
    i = np.arange(c.size)
    out[i, i] = np.log((c - edges[:-1]) / delta) + np.log((edges[1:] - c) / delta)
    return out


def _cross(c, edges, d):
    """Panel integrals of the Stokeslet components between parallel lines d apart: (M, M) each.

    With sigma = s_target - s': int 1/r, int sigma^2/r^3, int d^2/r^3 and int d sigma/r^3 over each panel
    (r^2 = d^2 + sigma^2); the last is S_xz's integral with r_x = -d.
    """
    lo = c[:, None] - edges[None, 1:]
    hi = c[:, None] - edges[None, :-1]
    def F(sig):
        r = np.sqrt(d * d + sig * sig)
        return np.arcsinh(sig / d), sig / r, 1.0 / r
    A_hi, B_hi, C_hi = F(hi)
    A_lo, B_lo, C_lo = F(lo)
    one = A_hi - A_lo                         # int dsigma / r
    ss = one - (B_hi - B_lo)                  # int sigma^2 / r^3
    dd = B_hi - B_lo                          # int d^2 / r^3
    ds = d * (C_hi - C_lo) * -1.0             # int d sigma / r^3 = -d [1/r]
    return one, ss, dd, ds


def drag_per_thread(direction: str, L: float, a: float, mu: float, panels: int, separation: float | None = None,
                    U: float = 1.0) -> float:
    """Total drag (N) on one thread moving at U (m/s) along 'axial' (e_z), 'normal' (e_x) or 'binormal' (e_y).

    ``separation`` None: an isolated thread; a distance: two threads side by side along e_x.
    """
    edges = np.linspace(0.0, L, panels + 1)
    c = 0.5 * (edges[1:] + edges[:-1])
    delta = a * math.sqrt(math.e) / 2.0
    self_log = _self_log(c, edges, delta)
    M = panels
    # Unknowns [f_x, f_y, f_z] of thread A; the system 8 pi mu U = A f.
    A = np.zeros((3 * M, 3 * M))
    for comp in range(3):
        block = slice(comp * M, (comp + 1) * M)
        local = 2.0 if comp < 2 else 0.0     # f_perp/(4 pi mu) = 2 f_perp/(8 pi mu)
        A[block, block] = (1.0 + (comp == 2)) * self_log + local * np.eye(M)
    comp = {"normal": 0, "binormal": 1, "axial": 2}[direction]
    if separation is not None:
        mirror = -1.0 if comp == 0 else 1.0
        one, ss, dd, ds = (mirror * term for term in _cross(c, edges, separation))
        X, Y, Z = (slice(k * M, (k + 1) * M) for k in range(3))
        # f_B = (-f_x, f_y, f_z): S_xx = 1/r + d^2/r^3, S_yy = 1/r, S_zz = 1/r + sigma^2/r^3,
        # S_xz = S_zx = (-d) sigma/r^3.
        A[X, X] -= one + dd
        A[Y, Y] += one
        A[Z, Z] += one + ss
        A[X, Z] += -ds
        A[Z, X] -= -ds
    rhs = np.zeros(3 * M)
    rhs[comp * M:(comp + 1) * M] = 8.0 * math.pi * mu * U
    f = np.linalg.solve(A, rhs)
    return float(f[comp * M:(comp + 1) * M].sum() * (L / panels))
