"""What a cluster (tree-like) summation of the far pairs would buy for the Jacobian action: error and time.

    .venv/bin/python benchmarks/cluster_action.py S100u STATE.npz [STATE.npz ...]

States are those ``benchmarks/hard_steps.py march`` saves. Each thread's
charged nodes are cut into clusters of ``s`` consecutive nodes (the spider
alone); a node i takes a cluster J whole, through J's charge Q_J and moment
M_J = sum_k q_k d_k at its centre c_J (charge-weighted, |q|), where
|c_I - c_J| > R_I + R_J / theta (R: a cluster's radius), and pair by pair
otherwise:
    (dF d)_i ~ k_e q_i [ sum_far T(x_i - c_J) (Q_J d_i - M_J)
                         + sum_near sum_k q_k T(x_i - x_k) (d_i - d_k) ],
T(r) = I/|r|^3 - 3 r r^T/|r|^5 (``gossamer_plugins.coulomb.direct``); with
``dipole`` the first-order term of the cluster's moments too. Printed per
state, direction (random, or smooth along the nodes), s, theta: the error
relative to the far pairs' exact action, the time of one action (double
precision; build of the lists apart), the exact double-precision all-pairs
pass, and the share of cluster pairs taken pair by pair. A measurement of a
design not adopted (docs/performance.md): nothing here is on the solver's path.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):  # BLAS; numba: GOSSAMER_THREADS
    os.environ[_var] = "1"
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
from numba import njit  # noqa: E402

FAST = {"fastmath": {"nsz", "arcp", "contract", "afn", "reassoc"}, "error_model": "numpy", "cache": True}
SIZES, THETAS = (5, 10, 20), (0.3, 0.5, 0.7)


def clusters_of(thread: np.ndarray, along: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    """(order, start): the charged nodes sorted by cluster, and each cluster's first place in that order."""
    key = np.where(thread < 0, -1, thread * (int(along.max()) + 1) + along // size)
    _, cluster = np.unique(key, return_inverse=True)
    order = np.argsort(cluster, kind="stable").astype(np.int64)
    return order, np.concatenate([[0], np.cumsum(np.bincount(cluster))]).astype(np.int64)


@njit(cache=True)
def geometry(x, charge, order, start, theta):
    """Centres (n_c, 3), charges (n_c,), far flags (n_c, n_c) and the near lists (CSR) of the clusters."""
    n_c = start.size - 1
    c, radius, Q = np.zeros((n_c, 3)), np.zeros(n_c), np.zeros(n_c)
    for J in range(n_c):
        weight = 0.0
        for p in range(start[J], start[J + 1]):
            k = order[p]
            weight += abs(charge[k])
            Q[J] += charge[k]
            c[J] += abs(charge[k]) * x[k]
        c[J] /= weight
        for p in range(start[J], start[J + 1]):
            radius[J] = max(radius[J], np.sqrt(((x[order[p]] - c[J]) ** 2).sum()))
    far = np.zeros((n_c, n_c))
    count = np.zeros(n_c + 1, np.int64)
    for I in range(n_c):
        for J in range(n_c):
            if I != J and np.sqrt(((c[I] - c[J]) ** 2).sum()) > radius[I] + radius[J] / theta:
                far[I, J] = 1.0
            else:
                count[I + 1] += 1
    ptr = np.cumsum(count)
    near = np.empty(ptr[-1], np.int64)
    fill = ptr[:-1].copy()
    for I in range(n_c):
        for J in range(n_c):
            if far[I, J] == 0.0:
                near[fill[I]] = J
                fill[I] += 1
    return c, Q, far, ptr, near


@njit(**FAST)
def cluster_action(x, charge, d, order, start, c, Q, far, ptr, near, k_e, dipole):
    """The approximate all-pairs action (n, 3) of the module docstring (N per unit of d)."""
    n, n_c = x.shape[0], start.size - 1
    M, P, D = np.zeros((n_c, 3)), np.zeros((n_c, 3)), np.zeros((9, n_c))   # D[3 a + b, J]: sum q b_a d_b
    for J in range(n_c):
        for p in range(start[J], start[J + 1]):
            k = order[p]
            for a in range(3):
                M[J, a] += charge[k] * d[k, a]
                P[J, a] += charge[k] * (x[k, a] - c[J, a])
                for b in range(3):
                    D[3 * a + b, J] += charge[k] * (x[k, a] - c[J, a]) * d[k, b]
    px, py, pz = P[:, 0].copy(), P[:, 1].copy(), P[:, 2].copy()
    cx, cy, cz = c[:, 0].copy(), c[:, 1].copy(), c[:, 2].copy()
    mx, my, mz = M[:, 0].copy(), M[:, 1].copy(), M[:, 2].copy()
    out = np.zeros((n, 3))
    for I in range(n_c):
        w = far[I]
        for p in range(start[I], start[I + 1]):
            i = order[p]
            xi, yi, zi, ui, vi, wi = x[i, 0], x[i, 1], x[i, 2], d[i, 0], d[i, 1], d[i, 2]
            ax = ay = az = 0.0
            for J in range(n_c):
                rx, ry, rz = xi - cx[J], yi - cy[J], zi - cz[J]
                inv = 1.0 / np.sqrt(rx * rx + ry * ry + rz * rz) if w[J] > 0.0 else 0.0
                inv2 = inv * inv
                inv3 = inv2 * inv
                gx, gy, gz = Q[J] * ui - mx[J], Q[J] * vi - my[J], Q[J] * wi - mz[J]
                c5 = 3.0 * inv3 * inv2 * (rx * gx + ry * gy + rz * gz)
                ax += inv3 * gx - c5 * rx
                ay += inv3 * gy - c5 * ry
                az += inv3 * gz - c5 * rz
                if dipole:  # sum_a dT/dr_a E[a, :], E = D - P d_i^T, with T's derivative written out
                    e00, e01, e02 = D[0, J] - px[J] * ui, D[1, J] - px[J] * vi, D[2, J] - px[J] * wi
                    e10, e11, e12 = D[3, J] - py[J] * ui, D[4, J] - py[J] * vi, D[5, J] - py[J] * wi
                    e20, e21, e22 = D[6, J] - pz[J] * ui, D[7, J] - pz[J] * vi, D[8, J] - pz[J] * wi
                    f0, f1, f2 = e00 * rx + e01 * ry + e02 * rz, e10 * rx + e11 * ry + e12 * rz, \
                        e20 * rx + e21 * ry + e22 * rz                                   # E r
                    h0, h1, h2 = e00 * rx + e10 * ry + e20 * rz, e01 * rx + e11 * ry + e21 * rz, \
                        e02 * rx + e12 * ry + e22 * rz                                   # E^T r
                    trace, inv5 = e00 + e11 + e22, inv3 * inv2
                    s7 = 15.0 * inv5 * inv2 * (rx * f0 + ry * f1 + rz * f2)
                    ax += s7 * rx - 3.0 * inv5 * (h0 + f0 + rx * trace)
                    ay += s7 * ry - 3.0 * inv5 * (h1 + f1 + ry * trace)
                    az += s7 * rz - 3.0 * inv5 * (h2 + f2 + rz * trace)
            for m in range(ptr[I], ptr[I + 1]):
                J = near[m]
                for s in range(start[J], start[J + 1]):
                    k = order[s]
                    rx, ry, rz = xi - x[k, 0], yi - x[k, 1], zi - x[k, 2]
                    ux, uy, uz = ui - d[k, 0], vi - d[k, 1], wi - d[k, 2]
                    inv = 1.0 / np.sqrt(rx * rx + ry * ry + rz * rz) if k != i else 0.0
                    inv2 = inv * inv
                    c3 = charge[k] * inv2 * inv
                    c5 = 3.0 * c3 * inv2 * (rx * ux + ry * uy + rz * uz)
                    ax += c3 * ux - c5 * rx
                    ay += c3 * uy - c5 * ry
                    az += c3 * uz - c5 * rz
            out[i, 0], out[i, 1], out[i, 2] = k_e * charge[i] * ax, k_e * charge[i] * ay, k_e * charge[i] * az
    return out


def best_s(function, repeats: int = 2) -> tuple[float, np.ndarray]:
    function()
    times, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = function()
        times.append(time.perf_counter() - t0)
    return min(times), out


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) < 2:
        raise SystemExit(__doc__)
    from benchmarks.hard_steps import build, coulomb_term
    from gossamer_plugins.coulomb.direct import all_pairs_action
    from gossamer_plugins.coulomb.near import pair_action

    sim = build(argv[0], [])
    term = coulomb_term(sim)
    for state in argv[1:]:
        x = np.ascontiguousarray(sim.scene.positions(np.load(state)["q"])[term.nodes])
        rng = np.random.default_rng(0)
        directions = {"random": rng.standard_normal(x.shape),
                      "smooth": np.sin(0.05 * np.arange(x.shape[0])[:, None] + np.arange(3))}
        zero = np.zeros(x.shape[0])
        for name, d in directions.items():
            exact_s, exact = best_s(lambda: all_pairs_action(*np.ascontiguousarray(x.T), zero, zero, zero, term.charge,
                                                             term.k_e, *np.ascontiguousarray(d.T), 1.0))
            far = exact - pair_action(x, term.pair_a, term.pair_b, term.qq, np.ascontiguousarray(d))
            for size in SIZES:
                order, start = clusters_of(term.thread, term.along, size)
                for theta in THETAS:
                    c, Q, flags, ptr, near = geometry(x, term.charge, order, start, theta)
                    for dipole in (False, True):
                        seconds, approx = best_s(lambda: cluster_action(x, term.charge, d, order, start, c, Q, flags,
                                                                        ptr, near, term.k_e, dipole))
                        error = np.linalg.norm(approx - exact) / np.linalg.norm(far)
                        print(f"{Path(state).name} {name:6s} s={size:2d} theta={theta} dipole={int(dipole)} "
                              f"error {error:.2e} action {1e3 * seconds:7.1f} ms (exact {1e3 * exact_s:.1f} ms) "
                              f"near share {ptr[-1] / Q.size ** 2:.3f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
