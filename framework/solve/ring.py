"""The ring preconditioner: the Jacobian's best block-circulant approximation over the threads.

At the start the n_t threads stand on a regular polygon around the spider
(``scene.thread_layout``), and every thread is the rotation of thread 0 by
2 pi t / n_t. In each thread's frame R_t (radial, tangential, axial) the
Jacobian's thread-thread blocks then depend only on the offset d between
the threads: C_d = R_t^T J_{t,t+d} R_{t+d}, a block-circulant matrix whose
Fourier transform over the thread index splits it into n_t independent
(4 N_t)-sized blocks, C^_k = sum_d C_d exp(2 pi i d k / n_t). Where every
layer of the bundle is a crowded ring (many threads in their first microseconds) this holds
the collective repulsion between the threads that the lean LU leaves out,
at the cost of n_t/2 + 1 dense LUs instead of an LU 40 times the lean one's.

Built from the COO part averaged over all threads (T. Chan's optimal
circulant approximation: exact for a symmetric state, the nearest
block-circulant matrix in Frobenius norm otherwise) plus the matrix-free
terms' rows (``ForceTerm.ring_rows``) averaged over ``sample`` (2) evenly
spaced threads. The spider, which couples to every thread, is eliminated
exactly by its Schur complement (3 x 3). Units: the assembler's scaled Jacobian (dimensionless).
"""

from __future__ import annotations

import numpy as np
import scipy.fft
import scipy.linalg as sla
import scipy.sparse as sp
from numba import njit

from gossamer.core.errors import CaseError, PluginError
from gossamer.core.scene import thread_frames


@njit(cache=True)
def average_coo(rows_thread, rows_local, rows_comp, cols_thread, cols_local, cols_comp, values, frames,
                weight, out):
    """Add weight * R_t^T J_{t,s} R_s of the COO entries between thread DOFs to out[(s - t) mod n_t].

    ``*_local``: index in a thread's block (3 a + component for positions, 3 N_t + a for twists);
    ``*_comp``: the position component (0-2), or -1 for a twist, which does not rotate.
    """
    n_t = frames.shape[0]
    for e in range(values.size):
        t, s = rows_thread[e], cols_thread[e]
        d = (s - t) % n_t
        v = weight * values[e]
        a, b = rows_comp[e], cols_comp[e]
        ri, ci = rows_local[e], cols_local[e]
        if a < 0 and b < 0:
            out[d, ri, ci] += v
        elif a < 0:
            for b2 in range(3):
                out[d, ri, ci - b + b2] += v * frames[s, b, b2]
        elif b < 0:
            for a2 in range(3):
                out[d, ri - a + a2, ci] += frames[t, a, a2] * v
        else:
            for a2 in range(3):
                for b2 in range(3):
                    out[d, ri - a + a2, ci - b + b2] += frames[t, a, a2] * v * frames[s, b, b2]
    return out


class RingPreconditioner:
    """Block-circulant preconditioner over the threads, the spider by its Schur complement."""

    def __init__(self, assembler, sample: int = 2):
        scene = assembler.scene
        self.assembler = assembler
        n_t, n_per = scene.n_threads, scene.nodes_per_thread
        self.n_t, self.n_per, self.m = n_t, n_per, 4 * n_per
        self.frames = thread_frames(n_t, np.asarray(scene.case["threads"]["direction"], dtype=float))
        self.relative = np.einsum("ba,dbc->dac", self.frames[0], self.frames)
        self.row_thread = np.zeros(n_t, dtype=np.bool_)
        self.row_thread[np.unique(np.linspace(0, n_t, min(sample, n_t), endpoint=False).astype(int))] = True
        self.terms = list(assembler.action_terms)

        nodes = 1 + np.arange(n_t)[:, None] * n_per + np.arange(n_per)
        positions = (3 * nodes[:, :, None] + np.arange(3)).reshape(n_t, 3 * n_per)
        twists = 3 * scene.n_nodes + np.arange(n_t)[:, None] * n_per + np.arange(n_per)
        thread_dofs = np.concatenate([positions, twists], axis=1)          # (n_t, m) global DOFs
        self.thread_free = assembler.free_index[thread_dofs]
        if (self.thread_free < 0).any():
            raise CaseError(scene.case_source, "solver.preconditioner",
                            "the ring preconditioner needs every thread DOF free, and [constraints] fixes some",
                            "use preconditioner = \"lean\", or fix only the spider (node 0)")
        self.spider_free = assembler.free_index[np.arange(3)]
        self.spider_free = self.spider_free[self.spider_free >= 0]

        # Where each free DOF sits: thread (-1: the spider), index in its thread's block, component.
        n = assembler.n_free
        # Narrow types: these are read per COO entry (millions on a hundred threads), 18 against 48 bytes each.
        thread, local, comp = np.full(n, -1, np.int32), np.zeros(n, np.int32), np.full(n, -1, np.int8)
        thread[self.thread_free] = np.arange(n_t)[:, None]
        local[self.thread_free] = np.arange(self.m)
        comp[self.thread_free[:, : 3 * n_per]] = np.arange(3 * n_per) % 3
        rows, cols = assembler.coo_rows.astype(np.int64), assembler.coo_cols.astype(np.int64)
        valid = (rows >= 0) & (cols >= 0)
        both = valid & (thread[np.maximum(rows, 0)] >= 0) & (thread[np.maximum(cols, 0)] >= 0)
        self.between = np.flatnonzero(both)
        r, c = rows[self.between], cols[self.between]
        self.coo_where = (thread[r], local[r], comp[r], thread[c], local[c], comp[c])
        self.spider_entries = np.flatnonzero(valid & ~both)
        self.spider_rows, self.spider_cols = rows[self.spider_entries], cols[self.spider_entries]
        self.modes = n_t // 2 + 1
        self.lu = None

    def rotate(self, z: np.ndarray, into_frames: bool = True) -> np.ndarray:
        """Thread parts (n_t, m, k) from global axes into the thread frames (R_t^T), or back (R_t); a copy."""
        z = z.copy()
        positions = z[:, : 3 * self.n_per]
        p = positions.reshape(self.n_t, self.n_per, 3, -1)
        subscripts = "tba,tjbk->tjak" if into_frames else "tab,tjbk->tjak"
        z[:, : 3 * self.n_per] = np.einsum(subscripts, self.frames, p).reshape(positions.shape)
        return z

    def build(self, values: np.ndarray, q: np.ndarray) -> None:
        """Factor the ring at state ``q`` from the assembler's COO ``values`` (scaled) and the terms' rows."""
        a, n_t, m, n_per = self.assembler, self.n_t, self.m, self.n_per
        self.lu = None  # the last build's factors go before this build's arrays come
        blocks = np.zeros((n_t, m, m))
        average_coo(*self.coo_where, values[self.between], self.frames, 1.0 / n_t, blocks)
        row_scale = a.row_scale[a.free[self.thread_free[0, : 3 * n_per]]]
        for term in self.terms:
            rows = term.ring_rows(q, self.frames, self.relative, self.row_thread)
            if rows is None:
                raise PluginError(f"force term '{term.name}' gives no ring_rows, so the ring preconditioner "
                                  f"cannot hold its matrix-free part. Fix: use solver.preconditioner = \"lean\"")
            rows /= self.row_thread.sum() * row_scale[:, None]
            blocks[:, : 3 * n_per, : 3 * n_per] -= rows
            del rows
        modes = scipy.fft.rfft(blocks, axis=0)
        del blocks
        np.conj(modes, out=modes)                                   # C^_k = sum_d C_d exp(+2 pi i d k / n_t)
        # Each mode's transpose is Fortran-ordered, so LAPACK factors it in place (no copy): the
        # factors are of C^_k^T, solved with trans=1 in circulant_solve.
        self.lu = [sla.lu_factor(block.T, overwrite_a=True, check_finite=False) for block in modes]

        s = self.spider_free.size
        self.schur = None
        if s:
            spider = sp.csr_matrix((values[self.spider_entries], (self.spider_rows, self.spider_cols)),
                                   shape=(a.n_free, a.n_free))          # the spider's rows and columns
            B = spider[:, self.spider_free].toarray()
            E = spider[self.spider_free].toarray()
            D = E[:, self.spider_free]
            self.B = self.rotate(B[self.thread_free])                           # (n_t, m, s)
            self.E = self.rotate(E.T[self.thread_free])                         # (n_t, m, s): (E L)^T
            self.Z = self.circulant_solve(self.B)
            self.schur = np.linalg.inv(D - np.einsum("tmr,tmc->rc", self.E, self.Z))

    def circulant_solve(self, rho: np.ndarray) -> np.ndarray:
        """Solve the block-circulant system for right-hand sides rho (n_t, m, k), in thread frames."""
        spectrum = np.fft.fft(rho, axis=0)
        solved = np.empty_like(spectrum)
        for k, lu in enumerate(self.lu):
            solved[k] = sla.lu_solve(lu, spectrum[k], trans=1, check_finite=False)
        solved[self.modes:] = np.conj(solved[1: self.n_t - self.modes + 1][::-1])
        return np.fft.ifft(solved, axis=0).real

    def solve(self, r: np.ndarray) -> np.ndarray:
        """P^-1 r for a free-DOF vector r."""
        y = self.circulant_solve(self.rotate(r[self.thread_free][:, :, None]))
        x = np.empty_like(r)
        if self.schur is not None:
            s = self.schur @ (r[self.spider_free] - np.einsum("tmr,tmk->r", self.E, y))
            y = y - self.Z @ s[:, None]
            x[self.spider_free] = s
        x[self.thread_free] = self.rotate(y, into_frames=False)[:, :, 0]
        return x
