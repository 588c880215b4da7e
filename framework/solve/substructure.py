"""Direct LU of a thread-structured sparse matrix by substructuring: threads as bands, the crowd as one dense block.

The lean preconditioner (engine.md) couples the threads only through the
spider and the crowd of Coulomb pairs among the threads' first layers. With
those DOFs as the interface and each thread's other DOFs as a substructure,
ordered from its tip towards the spider, a thread's block is a band (the
rod's stencils span 11 DOFs) bordered at its end by the interface DOFs it
touches. Gaussian elimination of the bands (no pivoting, as PETSc's AIJ LU;
all threads at once, interleaved in memory so that each inner loop runs over
them) leaves the Schur complement D - sum_t C_t A_t^-1 B_t on the interface,
a dense matrix factored by LAPACK with partial pivoting. PETSc's AIJ LU
factors that dense crowd with its sparse kernel; here it takes LAPACK's dense
kernel, about ten times faster on a crowd of several hundred DOFs.

The matrix arrives as the assembler's COO values (duplicates summed);
solves are exact to rounding, the same linear map as any LU of the matrix.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as la
from numba import njit, prange

MAX_HALF_BAND = 64       # wider bands are left to PETSc's LU
MAX_INTERFACE = 4000     # a larger dense interface is left to PETSc's LU as well


def thread_band_keys(scene, free: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(thread, key) of each free DOF: the thread (-1: the spider) and its place along the thread.

    Node a of a thread has key 2a + 1, the edge a before it (from node a - 1,
    or from the spider) key 2a, the spider -1, so descending keys run from
    the tip to the spider and a rod stencil spans a few consecutive keys.
    """
    n_per = scene.nodes_per_thread
    n_pos = 3 * scene.n_nodes
    node = np.minimum(free, n_pos - 1) // 3
    edge = np.maximum(free - n_pos, 0)
    is_node = free < n_pos
    thread = np.where(is_node, scene.node_thread[node], scene.edge_thread[edge])
    node_key = np.where(node == 0, -1, 2 * ((node - 1) % n_per) + 1)
    key = np.where(is_node, node_key, 2 * (edge % n_per))
    return thread.astype(np.int64), key.astype(np.int64)


class SubstructuredLU:
    """LU of the COO matrix (rows, cols) of ``n`` unknowns, threads eliminated onto their interface.

    Build with :meth:`plan`, which returns None (and why) where the pattern
    does not fit: an interface DOF (coupled to another thread) away from a
    thread's spider end makes the band too wide, or the interface is too large.
    """

    @classmethod
    def plan(cls, n: int, rows: np.ndarray, cols: np.ndarray, thread: np.ndarray, key: np.ndarray, source=None):
        """(SubstructuredLU or None, reason) for the COO pattern (rows, cols) of ``n`` unknowns.

        Entries with a -1 index are skipped; thread and key label the unknowns
        (:func:`thread_band_keys`). ``source``: where entry e's value sits in
        the array :meth:`factor` is given (default e), so a subset of the
        assembler's COO values is read in place.
        """
        self = cls()
        rows, cols = np.asarray(rows), np.asarray(cols)
        entry = np.flatnonzero((rows >= 0) & (cols >= 0))
        # The distinct (row, col) of the pattern, and which of them each entry adds to.
        pattern, entry_of = np.unique(rows[entry].astype(np.int64) * n + cols[entry], return_inverse=True)
        r, c = pattern // n, pattern % n
        del pattern
        interface = thread < 0
        # Entries with the spider (thread -1) do not count as across: they go into the threads' borders.
        across = (thread[r] != thread[c]) & (thread[r] >= 0) & (thread[c] >= 0)
        interface[r[across]] = True
        interface[c[across]] = True
        crowd = np.flatnonzero(interface)
        if crowd.size > MAX_INTERFACE:
            return None, f"an interface of {crowd.size} DOFs (more than {MAX_INTERFACE})"
        crowd_pos = np.full(n, -1, dtype=np.int64)
        crowd_pos[crowd] = np.arange(crowd.size)

        # Each thread's own DOFs from the tip to the spider, then the interface DOFs its entries touch.
        inner = np.flatnonzero(~interface)
        order = inner[np.lexsort((inner, -key[inner], thread[inner]))]
        groups, first = np.unique(thread[order], return_index=True)
        n_rest = np.diff(np.append(first, order.size))
        in_band = ~(interface[r] & interface[c])
        group_of = np.full(n, -1, dtype=np.int64)
        group_of[order] = np.repeat(np.arange(groups.size), n_rest)
        entry_group = np.where(interface[r], group_of[c], group_of[r])[in_band]
        touched = np.where(interface[r], r, c)[in_band]
        touched_group = entry_group[interface[touched]]
        touched = touched[interface[touched]]
        pairs = np.unique(np.stack([touched_group, touched], axis=1), axis=0)
        pairs = pairs[np.lexsort((pairs[:, 1], -key[pairs[:, 1]], pairs[:, 0]))]
        n_border = np.bincount(pairs[:, 0], minlength=groups.size)
        if groups.size == 0 or np.ptp(n_rest):
            return None, "threads of different sizes (or none)"
        if np.ptp(n_border):
            return None, "threads whose borders on the interface differ in size"
        n_groups, rest, m_ext = groups.size, int(n_rest[0]), int(n_rest[0] + n_border[0])
        # ext_dof[p, g]: the unknown at place p of group g's band (own DOFs, then its border).
        ext_dof = np.concatenate([order.reshape(n_groups, rest), pairs[:, 1].reshape(n_groups, -1)], axis=1).T
        local = np.full(n, -1, dtype=np.int64)          # place of an own DOF in its group
        local[order] = np.tile(np.arange(rest), n_groups)
        # Place of an interface DOF in a group's border: looked up per (group, DOF) by binary search.
        border_key = pairs[:, 0] * n + pairs[:, 1]      # pairs are sorted by group, then place
        key_order = np.argsort(border_key)
        sorted_key = border_key[key_order]
        band_r, band_c, g_e = r[in_band], c[in_band], entry_group

        def place(dof, g):
            pos = local[dof]
            at = interface[dof]
            k = key_order[np.searchsorted(sorted_key, g[at] * n + dof[at])]
            pos[at] = rest + k % max(m_ext - rest, 1)   # every group has m_ext - rest border places
            return pos

        pr, pc = place(band_r, g_e), place(band_c, g_e)
        half = int(np.abs(pr - pc).max()) if pr.size else 0
        if half > MAX_HALF_BAND:
            return None, f"a thread band of half-width {half} (more than {MAX_HALF_BAND})"
        width = 2 * half + 1
        band_size = m_ext * width * n_groups
        m = crowd.size
        dest = np.empty(r.size, dtype=np.int64)
        dest[in_band] = band_index(pr, pc, g_e, half, n_groups)
        dest[~in_band] = band_size + crowd_pos[c[~in_band]] * m + crowd_pos[r[~in_band]]   # column-major

        # After a band's elimination its trailing (border x border) entries go into the dense block.
        i, j, g = np.meshgrid(np.arange(rest, m_ext), np.arange(rest, m_ext), np.arange(n_groups), indexing="ij")
        keep = np.abs(i - j) <= half
        i, j, g = i[keep], j[keep], g[keep]
        self.trail_src = band_index(i, j, g, half, n_groups)
        self.trail_dst = crowd_pos[ext_dof[j, g]] * m + crowd_pos[ext_dof[i, g]]

        # Each destination sums its entries' values in a register; destinations in the order of their
        # first entry's value's place, so that the reads of the values stream (measured: 25 % faster than by
        # the smallest place).
        source = entry if source is None else np.asarray(source, dtype=np.int64)[entry]
        source = source[np.argsort(entry_of, kind="stable")]
        counts = np.bincount(entry_of, minlength=r.size)
        first = np.concatenate([[0], np.cumsum(counts)[:-1]])
        by_read = np.argsort(source[first], kind="stable")
        start = np.concatenate([[0], np.cumsum(counts[by_read])])
        source = source[np.arange(start[-1]) + np.repeat(first[by_read] - start[:-1], counts[by_read])]
        index = np.int32 if max(source.max(initial=0), self.buffer_size(band_size, m)) < 2**31 else np.int64
        self.dest, self.dest_start, self.source = (dest[by_read].astype(index), start.astype(index),
                                                   source.astype(index))
        self.n, self.half, self.crowd = n, half, crowd
        self.n_groups, self.rest, self.m_ext = n_groups, rest, m_ext
        self.band_size = band_size
        self.ext_dof = np.ascontiguousarray(ext_dof)                # (m_ext, groups)
        self.ext_crowd = crowd_pos[self.ext_dof]
        self.buffer = np.zeros(self.buffer_size(band_size, m))   # the bands, then the dense interface (column-major: LAPACK's)
        self.band = self.buffer[:band_size].reshape(m_ext * width, n_groups)
        self.scratch = np.zeros(self.ext_dof.shape)
        self.lu = None
        return self, f"{n_groups} thread bands of {rest} DOFs, half-width {half}, and a dense interface of {m} DOFs"

    @staticmethod
    def buffer_size(band_size: int, m: int) -> int:
        """Entries of the buffer: the bands, then the dense interface."""
        return band_size + m * m

    @property
    def n_interface(self) -> int:
        return self.crowd.size

    def factor(self, values: np.ndarray) -> bool:
        """Factor the matrix with COO ``values`` (the pattern's order). False on a zero or non-finite pivot."""
        self.buffer[:] = 0.0
        gather_sums(self.buffer, self.dest, self.dest_start, values, self.source)
        ok = eliminate_bands(self.band, self.rest, self.m_ext, self.half)
        m = self.crowd.size
        dense = self.buffer[self.band_size:]
        scatter_add(dense, self.trail_dst, self.buffer, self.trail_src)
        self.lu = None
        if not ok or not np.all(np.isfinite(dense)):
            return False
        if m:
            lu = la.lu_factor(dense.reshape(m, m).T, overwrite_a=True, check_finite=False)   # in place
            pivots = lu[0].diagonal()
            if not (np.all(np.isfinite(pivots)) and np.all(pivots != 0.0)):
                return False
            self.lu = lu
        else:
            self.lu = ()
        return True

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        """x with A x = rhs; NaN where the last :meth:`factor` failed."""
        if self.lu is None:
            return np.full(self.n, np.nan)
        x = np.empty(self.n)
        crowd_rhs = rhs[self.crowd]
        forward_bands(self.band, self.rest, self.half, self.ext_dof, self.ext_crowd, rhs, self.scratch, crowd_rhs)
        crowd_x = la.lu_solve(self.lu, crowd_rhs, check_finite=False) if self.crowd.size else crowd_rhs
        x[self.crowd] = crowd_x
        backward_bands(self.band, self.rest, self.half, self.ext_dof, self.ext_crowd, self.scratch, crowd_x, x)
        return x


def band_index(row, col, group, half, n_groups):
    """Place of entry (row, col) of group's band: the groups interleaved, so each kernel's inner loop runs over them."""
    return ((row * (2 * half + 1)) + (col - row + half)) * n_groups + group


@njit(cache=True, parallel=True)
def gather_sums(out, dest, start, values, source):
    """out[dest[u]] = sum of values[source[start[u]:start[u + 1]]] for every u (each sum by one thread)."""
    for u in prange(dest.size):
        total = 0.0
        for e in range(start[u], start[u + 1]):
            total += values[source[e]]
        out[dest[u]] = total


@njit(cache=True)
def scatter_add(out, dest, values, source):
    """out[dest[e]] += values[source[e]] for every e."""
    for e in range(dest.size):
        out[dest[e]] += values[source[e]]


@njit(cache=True)
def eliminate_bands(band, rest, m, half):
    """In place, every band's LU over its own rows (unit lower factor, no pivoting), all groups at once;
    the border's trailing block, zero before, becomes -C A^-1 B (added to the dense block afterwards).

    band: (m (2 half + 1), groups), entry (i, j) of each group in row i (2 half + 1) + j - i + half.
    False on a zero or non-finite pivot.
    """
    width = 2 * half + 1
    n_groups = band.shape[1]
    factor = np.empty(n_groups)
    for k in range(rest):
        pivot = band[k * width + half]
        for g in range(n_groups):
            if pivot[g] == 0.0 or not np.isfinite(pivot[g]):
                return False
        last = min(k + half, m - 1)
        for i in range(k + 1, last + 1):
            lower = band[i * width + k - i + half]
            for g in range(n_groups):
                factor[g] = lower[g] / pivot[g]
                lower[g] = factor[g]
            for j in range(k + 1, last + 1):
                target, upper = band[i * width + j - i + half], band[k * width + j - k + half]
                for g in range(n_groups):
                    target[g] -= factor[g] * upper[g]
    return True


@njit(cache=True)
def forward_bands(band, rest, half, ext_dof, ext_crowd, rhs, work, crowd_rhs):
    """work = L^-1 rhs on every band's own rows, all groups at once; the border's share goes into crowd_rhs.

    ext_dof, ext_crowd and work: (m, groups).
    """
    width = 2 * half + 1
    m, n_groups = work.shape
    for i in range(m):
        row = work[i]
        for g in range(n_groups):
            row[g] = rhs[ext_dof[i, g]] if i < rest else 0.0
        for k in range(max(i - half, 0), min(i, rest)):
            lower, done = band[i * width + k - i + half], work[k]
            for g in range(n_groups):
                row[g] -= lower[g] * done[g]
    for i in range(rest, m):
        for g in range(n_groups):
            crowd_rhs[ext_crowd[i, g]] += work[i, g]


@njit(cache=True)
def backward_bands(band, rest, half, ext_dof, ext_crowd, work, crowd_x, x):
    """x on every band's own rows by back substitution, all groups at once, the border taking the interface's x."""
    width = 2 * half + 1
    m, n_groups = work.shape
    for i in range(rest, m):
        for g in range(n_groups):
            work[i, g] = crowd_x[ext_crowd[i, g]]
    for k in range(rest - 1, -1, -1):
        row = work[k]
        for j in range(k + 1, min(k + half, m - 1) + 1):
            upper, done = band[k * width + j - k + half], work[j]
            for g in range(n_groups):
                row[g] -= upper[g] * done[g]
        pivot = band[k * width + half]
        for g in range(n_groups):
            row[g] /= pivot[g]
            x[ext_dof[k, g]] = row[g]
