"""Lighthill's slender-body mobility of threads and a body, discretised on the nodes (docs/hydrodynamics.md).

Lighthill (1976), for force per length f(s) that a thread of radius a exerts on the air:

    w(s) = f_perp(s)/(4 pi mu) + 1/(8 pi mu) int_{|s' - s| > delta} S(x(s) - x(s')) f(s') ds',
    delta = a sqrt(e)/2,

w the thread's velocity relative to the background air and S the Stokeslet
(Oseen tensor). On the nodes, each node k carries the drag F_k (N, the
air's force on its cell of length dl_k) and

    w_k = -(R_k^-1 + D_kk) F_k - sum_{j != k} G_kj F_j / (8 pi mu),

R_k the node's RFT resistance (the drag term's dl_k [eta_perp I + (eta_par -
eta_perp) t t^T]), D_kk = M_kk - R_k^-1 the difference between Lighthill's
local mobility of the cell, M_kk = [2 (I - t t^T) + L_k (I + t t^T)]/(8 pi mu dl_k),
and RFT's; G_kj the Stokeslet of node j's cell (kernels.induced_velocity).
L_k = Lambda_k + c_k: Lambda_k = sum over the cell's sides of ln(side/delta),
the integral over the cell outside |s' - s| < delta, and c_k the difference
between the exact integral of 1/|s - s'| over the rest of a straight thread
and what the discrete sum gives there (small: the sum integrates the
neighbouring cells exactly). So a straight thread of uniform density gets
Lighthill's velocity at every node to round-off. A free end's node sits at
its cell's end, where the local integral (ln of the distance to the end)
is far from its mean over the cell: there L_k is the mean over the cell's
points of the integral over the cell and the rest of the thread, which adds
ln(side/delta) - 1, so that the end cell moves at its mean velocity. The spider node keeps RFT's
resistance of its half edges plus its body's Stokes drag as its local part
(D_00 = 0) and acts on the threads as a point Stokeslet of its whole drag.

With D the whole nonlocal part (D_kk and the G_kj), the drag is
F = -R (w + D F): RFT at the velocity relative to the air that all drags
induce. ``nonlocal = False`` sets D = 0, which is RFT exactly. Units: SI.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.sparse.linalg import LinearOperator, gmres

from gossamer_plugins.rft.term import resistance_coefficients

EULER_GAMMA = 0.5772156649015329
INNER_RESTART = 60
# A solve that needs more GMRES iterations than this on a reused near-field LU (or, where the fresh LU at its
# own state needed more, STALE_SHARE times its iterations per decade of rtol) factors a fresh one.
LU_FRESH_ITERATIONS = 12
STALE_SHARE = 1.25
# A near-field LU with more than FILL_LIMIT times the entries of its matrix couples most threads to each other
# (100 threads in their terminal cone: 7.6 times, 13 s and 54 ms a solve against the threads' own LU's 0.08 s
# and 3.3 ms, for 24 against 25 iterations); the threads' own LU then serves, RETRY_AFTER factorisations long.
FILL_LIMIT = 3.0
RETRY_AFTER = 20
INNER_RESTARTS = 3   # GMRES cycles of INNER_RESTART iterations at most (past them it stagnates at round-off)
# Solves that accept this relative error or more sum the point Stokeslets in single precision (2e-7 of the sum).
SINGLE_RTOL = 1e-6


class NearPairs:
    """The near pairs of a state (target k, source j with a cell, |x_k - x_j| < outer) and their matrices.

    target is sorted, with ``start`` its CSR offsets; W (n_pairs, 3, 3)
    (kernels.pair_matrices); closest, closest_node (n,):
    each node's distance to the nearest cell of another node within outer
    (inf, -1: none) and that node.
    """

    def __init__(self, x, neighbours, share, inner, outer):
        from scipy.spatial import cKDTree

        from gossamer_plugins.slender_body.kernels import pair_matrices

        n = x.shape[0]
        self.neighbours, self.share, self.inner, self.outer = neighbours, share, inner, outer
        self.high_low = None   # x as float32 high and low parts (coulomb.direct.high_low), on first use
        pairs = cKDTree(x).query_pairs(outer, output_type="ndarray")
        target = np.concatenate([pairs[:, 0], pairs[:, 1]])
        source = np.concatenate([pairs[:, 1], pairs[:, 0]])
        has_cell = (neighbours >= 0).any(axis=1)
        keep = has_cell[source]
        target, source = target[keep].astype(np.int64), source[keep].astype(np.int64)
        order = np.argsort(target * n + source)   # by target, then source: the keys are distinct
        self.target, self.source = target[order], source[order]
        self.start = np.searchsorted(self.target, np.arange(n + 1)).astype(np.int64)
        self.W = np.empty((self.target.size, 3, 3))
        distance = np.empty(self.target.size)
        pair_matrices(np.ascontiguousarray(x), self.target, self.source, neighbours, share, inner, outer, self.W,
                      distance)
        self.closest = np.full(n, np.inf)
        self.closest_node = np.full(n, -1, dtype=np.int64)
        if self.target.size:
            best = np.minimum.reduceat(distance, self.start[:-1].clip(max=self.target.size - 1))
            has = np.diff(self.start) > 0
            self.closest[has] = best[has]
            # The node of each target's closest pair: the first pair reaching the minimum.
            hit = distance == np.repeat(self.closest, np.diff(self.start))
            index = np.flatnonzero(hit)
            owner = self.target[index]
            _, at = np.unique(owner, return_index=True)
            self.closest_node[owner[at]] = self.source[index[at]]

    def action(self, x, G, F, dx, single=False):
        """8 pi mu times the velocity drags G induce at each node plus its derivative d/dx dx at drags F
        (n, 3): one pass over all pairs (kernels.stokeslet_action_sum), then the near pairs' parts.

        ``single``: the point sums in single precision (about 2e-7 of their largest terms).
        """
        from gossamer_plugins.coulomb.direct import high_low
        from gossamer_plugins.slender_body.kernels import (apply_pairs, pair_derivatives, stokeslet_action_sum,
                                                           stokeslet_action_sum_single)

        G, F = np.ascontiguousarray(G, dtype=float), np.ascontiguousarray(F, dtype=float)
        dx = np.ascontiguousarray(dx, dtype=float)
        g_max, f_max, u_max = (float(np.abs(a).max()) for a in (G, F, dx))
        if single and g_max > 0.0 and f_max * u_max > 0.0:
            if self.high_low is None:
                self.high_low = high_low(x, np.float32)
            high, low, span = self.high_low
            sums = np.empty((6, x.shape[0]))
            scaled = [np.ascontiguousarray((a / m).T, dtype=np.float32) for a, m in ((G, g_max), (F, f_max),
                                                                                      (dx, u_max))]
            stokeslet_action_sum_single(*high, *low, *scaled[0], *scaled[1], *scaled[2], sums)
            out = (sums[:3] * (g_max / span) + sums[3:] * (f_max * u_max / span ** 2)).T
        else:
            out = np.empty((3, x.shape[0]))
            stokeslet_action_sum(*np.ascontiguousarray(x.T), *np.ascontiguousarray(G.T), *np.ascontiguousarray(F.T),
                                 *np.ascontiguousarray(dx.T), out)
            out = out.T
        out = np.ascontiguousarray(out)
        if self.target.size:
            apply_pairs(self.start, self.source, self.W, G, out)
            pair_derivatives(np.ascontiguousarray(x), dx, self.start, self.source, self.neighbours, self.share,
                             self.inner, self.outer, F, out)
        return out

    def induced(self, x, F, single=False):
        """8 pi mu times the velocity all drags F induce at each node (n, 3) (kernels).

        ``single``: the point Stokeslets in single precision (kernels.stokeslet_sum_single), about
        2e-7 of the largest; the near pairs' corrections stay in double precision.
        """
        from gossamer_plugins.coulomb.direct import high_low
        from gossamer_plugins.slender_body.kernels import apply_pairs, stokeslet_sum, stokeslet_sum_single

        F = np.ascontiguousarray(F, dtype=float)
        out = np.empty((3, x.shape[0]))
        f_max = float(np.abs(F).max())
        if single and f_max > 0.0:
            if self.high_low is None:
                self.high_low = high_low(x, np.float32)
            high, low, span = self.high_low
            stokeslet_sum_single(*high, *low, *np.ascontiguousarray((F / f_max).T, dtype=np.float32), out)
            out *= f_max / span
        else:
            stokeslet_sum(*np.ascontiguousarray(x.T), *np.ascontiguousarray(F.T), out)
        out = np.ascontiguousarray(out.T)
        apply_pairs(self.start, self.source, self.W, F, out)
        return out


def apply_blocks(R, v):
    """R_k v_k for every node: (n, 3, 3) times (n, 3)."""
    return np.matmul(R, v[:, :, None])[:, :, 0]


class Mobility:
    """The slender-body mobility of nodes on threads (chains), optionally joined at a hub with a body.

    prev, next: (n,) each node's neighbour along its thread towards the
    thread's start and end (-1: none; the hub has none); s, lo, hi: (n,)
    its arc position and cell bounds along its thread (m, reference
    state); thread_lo, thread_hi: (n,) the ends of its thread's part that
    its nodes carry (the hub carries the half edges before thread_lo);
    hub: the hub node (-1: none), with hub_first its threads' first nodes,
    hub_length the cells' length at the hub (m) and body_drag the body's
    Stokes coefficient 6 pi mu r_s (N s/m). edge: the reference edge length
    that scales the blend distances inner and outer (in edges).
    """

    def __init__(self, prev, next_, s, lo, hi, thread_lo, thread_hi, viscosity, radius, length,
                 edge, inner=2.0, outer=3.0, hub=-1, hub_first=(), hub_length=0.0, body_drag=0.0,
                 nonlocal_=True):
        self.prev, self.next = np.asarray(prev, dtype=np.int64), np.asarray(next_, dtype=np.int64)
        self.n = self.prev.size
        self.mu, self.radius = viscosity, radius
        self.eta_par, self.eta_perp = resistance_coefficients(viscosity, length, radius)
        self.hub, self.hub_first = hub, np.asarray(hub_first, dtype=np.int64)
        self.body_drag = body_drag
        self.nonlocal_ = nonlocal_
        self.inner, self.outer = inner * edge, outer * edge
        s, lo, hi = (np.asarray(a, dtype=float) for a in (s, lo, hi))
        self.dl = hi - lo
        if hub >= 0:
            self.dl[hub] = hub_length
        self.neighbours = np.ascontiguousarray(np.stack([self.prev, self.next], axis=1))
        on_thread = np.ones(self.n, dtype=bool)
        if hub >= 0:
            on_thread[hub] = False
            self.neighbours[hub] = -1
        with np.errstate(divide="ignore", invalid="ignore"):
            share = np.stack([(s - lo) / self.dl, (hi - s) / self.dl], axis=1)
        self.share = np.ascontiguousarray(np.where(self.neighbours >= 0, share, 0.0))
        self.on_thread = on_thread
        self.delta = radius * math.sqrt(math.e) / 2.0
        self._near = None
        self.local_log = self.cell_logs(s, lo, hi, np.asarray(thread_lo, float), np.asarray(thread_hi, float))
        eight = 8.0 * math.pi * viscosity
        L = self.local_log
        self.alpha_perp = np.where(on_thread, (2.0 + L) / eight - 1.0 / self.eta_perp, 0.0) / self.dl
        self.alpha_par = np.where(on_thread, 2.0 * L / eight - 1.0 / self.eta_par, 0.0) / self.dl
        self.preconditioner = None   # (P, LU) of near_operator at some earlier state, and that state's x
        self.fresh_per_decade = 0.0  # GMRES iterations per decade of rtol of the last solve on a fresh LU
        self.own_threads_left = 0    # factorisations left with the threads' own LU (FILL_LIMIT)
        self.chain = self.chains()

    def chains(self) -> np.ndarray:
        """Each node's thread: the first node of its chain (-1 at the hub)."""
        chain = np.full(self.n, -1, dtype=np.int64)
        for first in np.flatnonzero(self.on_thread & ((self.prev < 0) | (self.prev == self.hub))):
            node = first
            while node >= 0:
                chain[node] = first
                node = self.next[node]
        return chain

    def cell_logs(self, s, lo, hi, thread_lo, thread_hi):
        """L_k = Lambda_k + c_k of each thread node (module docstring); 0 at the hub."""
        with np.errstate(divide="ignore", invalid="ignore"):
            left, right = s - lo, hi - s
            lam = (np.where(left > 0, np.log(left / self.delta), 0.0)
                   + np.where(right > 0, np.log(right / self.delta), 0.0))
            exact = (np.where(lo > thread_lo, np.log((s - thread_lo) / left), 0.0)
                     + np.where(hi < thread_hi, np.log((thread_hi - s) / right), 0.0))
        # The discrete sum on each straight reference thread alone: nodes at s along e_z, unit line density.
        discrete = np.zeros(self.n)
        for first in np.flatnonzero(self.on_thread & ((self.prev < 0) | (self.prev == self.hub))):
            chain = [first]
            while self.next[chain[-1]] >= 0:
                chain.append(self.next[chain[-1]])
            nodes = np.array(([self.hub] if self.hub >= 0 and self.prev[first] == self.hub else []) + chain)
            local = np.full(self.n, -1)
            local[nodes] = np.arange(nodes.size)
            x = np.zeros((nodes.size, 3))
            x[:, 2] = np.where(nodes == self.hub, 0.0, s[nodes])
            F = np.zeros((nodes.size, 3))
            F[:, 2] = np.where(nodes == self.hub, 0.0, self.dl[nodes])
            neighbours = np.where(self.neighbours[nodes] >= 0, local[np.maximum(self.neighbours[nodes], 0)], -1)
            near = NearPairs(x, np.ascontiguousarray(neighbours), np.ascontiguousarray(self.share[nodes]),
                             self.inner, self.outer)
            discrete[chain] = near.induced(x, F)[nodes != self.hub, 2] / 2.0
        # A free end's node: the mean over its cell's points (module docstring).
        end = self.on_thread & ((left <= 0) | (right <= 0))
        lam += np.where(end, np.log(np.where(end, np.maximum(left, right), self.delta) / self.delta) - 1.0, 0.0)
        return np.where(self.on_thread, lam + exact - discrete, 0.0)

    def near_pairs(self, x):
        """The NearPairs of x: kept for the last real state (the inner GMRES applies D at one state many times)."""
        cached = self._near
        if cached is None or not np.array_equal(cached[0], x):
            self._near = cached = (x.copy(), NearPairs(x, self.neighbours, self.share, self.inner, self.outer))
        return cached[1]

    def tangents(self, x, dx=None):
        """Node tangents (n, 3): the normalised sum of the unit tangents of the edges at each node (at the
        hub, of its threads' first edges); with dx, (tangents, their derivative along dx)
        (kernels.node_tangents)."""
        from gossamer_plugins.slender_body.kernels import node_tangents

        x = np.ascontiguousarray(x, dtype=float)
        d = np.zeros_like(x) if dx is None else np.ascontiguousarray(dx, dtype=float)
        t, dt = np.empty_like(x), np.empty_like(x)
        node_tangents(x, d, self.prev, self.next, self.hub, self.hub_first, t, dt)
        return t if dx is None else (t, dt)

    def resistance(self, t):
        """R_k = dl_k (eta_perp I + (eta_par - eta_perp) t t^T), plus the body's drag at the hub (N s/m)."""
        R = (self.dl * (self.eta_par - self.eta_perp))[:, None, None] * t[:, :, None] * t[:, None, :]
        R += (self.dl * self.eta_perp)[:, None, None] * np.eye(3)
        if self.hub >= 0:
            R[self.hub] += self.body_drag * np.eye(3)
        return R

    def nonlocal_velocity(self, x, t, F, single=False):
        """D F (m/s): the nodes' velocities relative to the air that RFT leaves out, per unit of -drag
        (``single``: the point Stokeslets in single precision, NearPairs.induced)."""
        if not self.nonlocal_:
            return np.zeros(x.shape, dtype=x.dtype)
        return self.cell_velocity(t, F) + self.near_pairs(x).induced(x, F, single) / (8.0 * math.pi * self.mu)

    def cell_velocity(self, t, F, dt=None):
        """D_kk F_k (m/s), each cell's own part of D F at tangents t; with dt, its change along the tangents'
        change dt instead (alpha_par - alpha_perp)((dt.F) t + (t.F) dt)."""
        if dt is None:
            tF = np.sum(t * F, axis=1)
            return self.alpha_perp[:, None] * F + ((self.alpha_par - self.alpha_perp) * tF)[:, None] * t
        change = self.alpha_par - self.alpha_perp
        return (change * np.sum(dt * F, axis=1))[:, None] * t + (change * np.sum(t * F, axis=1))[:, None] * dt

    def action_velocity(self, x, t, G, F, dx, single=False):
        """D G + (dD/dx dx) F (m/s): the self part's derivative through the tangents (:meth:`tangents`), the
        pairs' (NearPairs.action; ``single``: its point sums in single precision)."""
        _, dt = self.tangents(x, dx)
        return (self.cell_velocity(t, G) + self.cell_velocity(t, F, dt)
                + self.near_pairs(x).action(x, G, F, dx, single) / (8.0 * math.pi * self.mu))

    def near_operator(self, x, t, R, between_threads=True):
        """(P, its sparse LU): P = I + R D_near, D_near = D on the cells and the near pairs only.

        The near pairs are what makes I + R D hard for GMRES (the threads of a bundle move as one); the far
        pairs left are smooth, so GMRES preconditioned by it needs a few iterations. P is a preconditioner
        only: it is kept from state to state while GMRES converges fast on it (``solve``).
        ``between_threads`` False keeps only the pairs along a thread and those with the hub.
        """
        import scipy.sparse as sp
        from scipy.sparse.linalg import splu

        near = self.near_pairs(x)
        n, k, j = self.n, near.target, near.source
        if not between_threads:
            keep = (self.chain[k] == self.chain[j]) | (self.chain[k] < 0) | (self.chain[j] < 0)
            k, j, W = k[keep], j[keep], near.W[keep]
        else:
            W = near.W
        r = x[k] - x[j]
        dist = np.sqrt(np.sum(r * r, axis=1))
        point = (np.eye(3) / dist[:, None, None] + r[:, :, None] * r[:, None, :] / dist[:, None, None] ** 3)
        pair = np.matmul(R[k], (point + W) / (8.0 * math.pi * self.mu))
        diag = (self.alpha_perp[:, None, None] * np.eye(3)
                + (self.alpha_par - self.alpha_perp)[:, None, None] * t[:, :, None] * t[:, None, :])
        diag = np.eye(3) + np.matmul(R, diag)
        rows = np.concatenate([np.repeat(np.arange(n), 9), np.repeat(k, 9)]) * 3 + \
            np.tile(np.repeat(np.arange(3), 3), n + k.size)
        cols = np.concatenate([np.repeat(np.arange(n), 9), np.repeat(j, 9)]) * 3 + \
            np.tile(np.tile(np.arange(3), 3), n + k.size)
        P = sp.csc_matrix((np.concatenate([diag.ravel(), pair.ravel()]), (rows, cols)), shape=(3 * n, 3 * n))
        try:
            return P, splu(P)
        except RuntimeError as error:   # exactly singular: nodes on top of each other's cells
            raise ArithmeticError(f"the slender-body near field has no LU ({error})") from None

    def near_lu(self, x, t, R):
        """The sparse LU of the near field at x, factored unless the one kept is of this state: the whole
        near field's, or the threads' own where that one fills in (FILL_LIMIT)."""
        if self.preconditioner is None or not np.array_equal(self.preconditioner[2], x):
            self.fresh_per_decade = 0.0
            if self.own_threads_left > 0:
                self.own_threads_left -= 1
                P, lu = self.near_operator(x, t, R, between_threads=False)
            else:
                P, lu = self.near_operator(x, t, R)
                if lu.L.nnz + lu.U.nnz > FILL_LIMIT * P.nnz:
                    self.own_threads_left = RETRY_AFTER
                    P, lu = self.near_operator(x, t, R, between_threads=False)
            self.preconditioner = (P, lu, x.copy())
        return self.preconditioner[1]

    def kept_lu(self, x, t, R, fresh=False):
        """(LU, whether it is this state's): the near field's LU kept from the last drag solve (this state's or
        one that solve still converges on, :meth:`solve`), or this state's where none is kept or ``fresh``."""
        if fresh or self.preconditioner is None:
            self.near_lu(x, t, R)
        return self.preconditioner[1], bool(np.array_equal(self.preconditioner[2], x))

    def solve(self, x, t, R, b, start=None, rtol=1e-13, atol=0.0):
        """z with (I + R D) z = b (N), by GMRES from ``start``, right-preconditioned by the near part's LU, to
        a residual of rtol |b| or atol (N, 2-norm), the larger.

        The LU of an earlier state is reused until a solve needs more than LU_FRESH_ITERATIONS
        iterations (or STALE_SHARE times the fresh LU's per decade of rtol, where that is more), or fails
        on it (then once more on a fresh one). RFT (D = 0) gives z = b.
        """
        if not self.nonlocal_:
            return b.copy()
        rtol = max(rtol, atol / max(float(np.linalg.norm(b)), np.finfo(float).tiny))
        single = rtol >= SINGLE_RTOL

        def times(z):
            z = z.reshape(-1, 3)
            return (z + apply_blocks(R, self.nonlocal_velocity(x, t, z, single))).ravel()

        # Fresh: factored at this state, so there is nothing better to factor.
        fresh = self.preconditioner is not None and np.array_equal(self.preconditioner[2], x)
        if self.preconditioner is None:
            self.near_lu(x, t, R)
            fresh = True
        while True:
            P, lu, _ = self.preconditioner
            A = LinearOperator((3 * self.n, 3 * self.n), matvec=lambda y: times(lu.solve(y)), dtype=float)
            count = [0]
            y0 = None if start is None else P @ start.ravel()
            y, info = gmres(A, b.ravel(), x0=y0, rtol=rtol, atol=0.0, restart=INNER_RESTART,
                            maxiter=INNER_RESTARTS, callback=lambda _: count.__setitem__(0, count[0] + 1),
                            callback_type="pr_norm")
            z = lu.solve(y)
            miss = 0.0
            if info != 0:
                miss = np.linalg.norm(times(z) - b.ravel()) / max(np.linalg.norm(b), np.finfo(float).tiny)
            decades = max(1.0, -math.log10(rtol))
            if fresh and miss <= 1e3 * rtol:
                self.fresh_per_decade = count[0] / decades
            if miss <= 1e3 * rtol and count[0] <= max(LU_FRESH_ITERATIONS,
                                                       STALE_SHARE * self.fresh_per_decade * decades):
                return z.reshape(-1, 3)
            if not fresh:        # a stale preconditioner: factor this state's and solve again if need be
                self.near_lu(x, t, R)
                fresh = True
                if miss <= 1e3 * rtol:
                    return z.reshape(-1, 3)
                continue
            if miss > 1e3 * rtol:
                raise ArithmeticError(f"the slender-body system's GMRES reached only {miss:.2g} (relative) in "
                                      f"{count[0]} iterations")
            return z.reshape(-1, 3)

    def drag(self, x, w, start=None, rtol=1e-13, atol=0.0):
        """Drag F (n, 3) in N of nodes at x moving at w relative to the air: F = -R (w + D F), to :meth:`solve`'s
        rtol or atol.

        Returns (F, D F, tangents, R).
        """
        t = self.tangents(x)
        R = self.resistance(t)
        F = self.solve(x, t, R, -apply_blocks(R, w), start, rtol, atol)
        return F, self.nonlocal_velocity(x, t, F), t, R

    def drag_action(self, x, t, R, F, local, dx, rtol=1e-13):
        """dF - local for a displacement dx (n, 3), given the local part local = J_RFT(w + D F) dx.

        Differentiating F = -R (w + D F) at fixed w + D F in R gives
        (I + R D) dF = local - R (dD/dx dx) F, so z = dF - local solves
        (I + R D) z = -R ((dD/dx dx) F + D local).
        """
        if not self.nonlocal_:
            return np.zeros_like(F)
        rhs = -self.action_residual(x, t, R, F, local, dx, np.zeros_like(F), rtol)
        return self.solve(x, t, R, rhs, None, rtol)

    def action_residual(self, x, t, R, F, local, dx, z, rtol=0.0):
        """(I + R D) z + R ((dD/dx dx) F + D local) (N): zero for the z of :meth:`drag_action`.

        One pass over all pairs, in single precision where ``rtol``, the relative error accepted, is
        SINGLE_RTOL or more.
        """
        if not self.nonlocal_:
            return z.copy()
        return z + apply_blocks(R, self.action_velocity(x, t, z + local, F, dx, rtol >= SINGLE_RTOL))
