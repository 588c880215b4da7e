"""Coulomb's near pairs: which pairs are near, their lists, and their exact pair kernels.

Near pairs (positions along the threads within ``near_nodes`` on one thread,
within ``near_across`` between neighbouring threads, and every pair between
threads among their first ``spider_layers`` positions) enter the Jacobian as
6-DOF pair stencils with exact local Jacobians; the far pairs are the direct
pass's (``direct``) or the tree's (``tree``). With r = x_i - x_k and
c = k_e q_i q_k: F_i = c r/|r|^3 = -F_k, K = dF_i/dx_i = c (I/|r|^3 - 3 r r^T/|r|^5)
(paper, Eq. Coulomb_Appendix). Units: x in m, charges in C, forces in N.
"""

import numpy as np
from numba import njit
from numba.extending import register_jitable


def along_threads(scene, nodes):
    """Position of each node along its thread (0 next to the spider; the spider is -1)."""
    return np.where(nodes == 0, -1, (nodes - 1) % scene.nodes_per_thread)

def neighbour_threads(scene, count: int) -> np.ndarray:
    """Adjacency (n_t + 1, n_t + 1) of threads, index thread + 1 (0: the spider, next to all).

    Each thread's ``count`` nearest threads, by the distance between their
    first nodes in the start layout, are its neighbours (symmetrised).
    """
    n_t = scene.n_threads
    adjacent = np.ones((n_t + 1, n_t + 1), dtype=np.bool_)
    if count < n_t - 1:
        first = scene.positions(scene.q0)[1 + scene.nodes_per_thread * np.arange(n_t)]
        dist = np.linalg.norm(first[:, None, :] - first[None, :, :], axis=2)
        np.fill_diagonal(dist, np.inf)
        nearest = np.argsort(dist, axis=1, kind="stable")[:, :count]
        threads = np.zeros((n_t, n_t), dtype=np.bool_)
        threads[np.repeat(np.arange(n_t), count), nearest.ravel()] = True
        adjacent[1:, 1:] = threads | threads.T
    return adjacent

def near_pairs(thread, along, near_same, near_across, adjacent, spider_layers):
    """Local index pairs (a, b), a < b, of the near block, built without visiting all pairs.

    The rule is the compiled kernels' ``is_near``. Returns (n_near, 2).
    """
    n_rows = int(thread.max()) + 2                      # row 0: the spider (thread -1)
    n_cols = int(along.max()) + 2                       # column 0: along -1
    reach = max(near_same, near_across)
    table = np.full((n_rows, n_cols + reach + 1), -1, dtype=np.int64)
    table[thread + 1, along + 1] = np.arange(thread.size)
    r1, r2 = np.meshgrid(np.arange(n_rows), np.arange(n_rows), indexing="ij")
    across = adjacent[:n_rows, :n_rows] & (r1 != r2)
    found = []
    for gap in range(reach + 1):                        # a handful of offsets, each vectorised
        take = np.zeros((n_rows, n_rows), dtype=bool)
        if 1 <= gap <= near_same:
            take |= r1 == r2
        if gap <= near_across:
            take |= across & (r1 < r2) if gap == 0 else across
        t1, t2 = np.nonzero(take)
        a = table[t1[:, None], np.arange(n_cols)[None, :]].ravel()
        b = table[t2[:, None], np.arange(n_cols)[None, :] + gap].ravel()
        keep = (a >= 0) & (b >= 0)
        found.append(np.stack([np.minimum(a[keep], b[keep]), np.maximum(a[keep], b[keep])], axis=1))
    crowd = np.flatnonzero((thread >= 0) & (along < spider_layers))    # candidates for in_spider_crowd
    a, b = np.triu_indices(crowd.size, k=1)
    a, b = crowd[a], crowd[b]
    found.append(np.stack([a, b], axis=1)[in_spider_crowd(thread[a], along[a], thread[b], along[b], spider_layers)])
    pairs = np.unique(np.concatenate(found), axis=0)    # rows sorted by (a, b), each pair once
    return pairs


@register_jitable
def in_spider_crowd(thread_i, along_i, thread_k, along_k, layers):
    """Whether nodes i and k sit on two threads, both among their first ``layers`` positions.

    The crowd at the spider, where every thread starts: its pairs stay in the
    near block and in the lean preconditioner. Scalars in the compiled
    kernels, arrays in numpy (``&``, not ``and``).
    """
    return (thread_i >= 0) & (thread_k >= 0) & (thread_i != thread_k) & (along_i < layers) & (along_k < layers)

@njit(cache=True, inline="always")
def is_near(thread, along, i, k, near_same, near_across, adjacent, spider_layers):
    """Whether pair (i, k) belongs to the explicit near block.

    Positions along the threads within ``near_same`` on one thread, within
    ``near_across`` on two threads that ``adjacent`` (indexed by thread + 1,
    row 0 the spider) marks as neighbours, or both among the first
    ``spider_layers`` positions of two threads (the crowd at the spider).
    """
    gap = abs(along[i] - along[k])
    if thread[i] == thread[k]:
        return gap <= near_same
    if in_spider_crowd(thread[i], along[i], thread[k], along[k], spider_layers):
        return True
    return adjacent[thread[i] + 1, thread[k] + 1] and gap <= near_across

@njit(cache=True)
def pair_forces(x, a, b, qq, jacobian):
    """Local forces (m, 6) and, if ``jacobian``, Jacobians (m, 6, 6) of the pairs (a, b).

    ``qq`` holds k_e q_a q_b per pair; also returns the closest pair (distance, index).
    """
    m = a.size
    F = np.empty((m, 6))
    J = np.empty((m, 6, 6)) if jacobian else np.empty((0, 6, 6))
    d_min, p_min = np.inf, -1
    for p in range(m):
        i, k = a[p], b[p]
        r0, r1, r2 = x[i, 0] - x[k, 0], x[i, 1] - x[k, 1], x[i, 2] - x[k, 2]
        d2 = r0 * r0 + r1 * r1 + r2 * r2
        d = np.sqrt(d2)
        if d < d_min:
            d_min, p_min = d, p
        c3 = qq[p] / (d2 * d)
        r = (r0, r1, r2)
        for u in range(3):
            F[p, u] = c3 * r[u]
            F[p, 3 + u] = -c3 * r[u]
        if jacobian:
            c5 = 3.0 * c3 / d2
            for u in range(3):
                for v in range(3):
                    K = (c3 if u == v else 0.0) - c5 * r[u] * r[v]
                    J[p, u, v] = K
                    J[p, 3 + u, 3 + v] = K
                    J[p, u, 3 + v] = -K
                    J[p, 3 + u, v] = -K
    return F, J, d_min, p_min

@njit(cache=True)
def pair_action(x, a, b, qq, d):
    """(dF/dx) d (n, 3) of the pairs (a, b) alone, ``qq`` = k_e q_a q_b per pair."""
    y = np.zeros((x.shape[0], 3))
    for p in range(a.size):
        i, k = a[p], b[p]
        r0, r1, r2 = x[i, 0] - x[k, 0], x[i, 1] - x[k, 1], x[i, 2] - x[k, 2]
        u0, u1, u2 = d[i, 0] - d[k, 0], d[i, 1] - d[k, 1], d[i, 2] - d[k, 2]
        inv2 = 1.0 / (r0 * r0 + r1 * r1 + r2 * r2)
        c3 = qq[p] * inv2 * np.sqrt(inv2)
        c5 = 3.0 * c3 * inv2 * (r0 * u0 + r1 * u1 + r2 * u2)
        y0, y1, y2 = c3 * u0 - c5 * r0, c3 * u1 - c5 * r1, c3 * u2 - c5 * r2
        y[i, 0] += y0
        y[i, 1] += y1
        y[i, 2] += y2
        y[k, 0] -= y0
        y[k, 1] -= y1
        y[k, 2] -= y2
    return y
