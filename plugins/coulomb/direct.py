"""Coulomb's direct far field: compiled all-pairs forces and Jacobian action without pair arrays.

O(n^2) time and O(n) memory over the n charged nodes (10,000 nodes have 5e7
pairs; as arrays they would take gigabytes). The all-pairs kernels include the
near pairs; the Coulomb term takes those out again with the pair kernels,
which it also uses for the near block's explicit stencils and exact local
Jacobians, so the preconditioner sees them.

With r = x_i - x_k and c = k_e q_i q_k (paper, Eq. Coulomb_Appendix):
    F_i = c r/|r|^3 = -F_k,
    K = dF_i/dx_i = c (I/|r|^3 - 3 r r^T/|r|^5),   dF_i/dx_k = -K,
so the action on a displacement d is  (dF d)_i = K (d_i - d_k) = -(dF d)_k.
Units: x in m, charges in C, forces in N, the action in N per unit of d.
"""

import numpy as np
from numba import njit, prange
from numba.extending import register_jitable

from gossamer_plugins.coulomb.near import is_near

# Reassociation and fused multiply-adds let the pair loops vectorise; no NaN/Inf assumptions
# (the closest-pair search starts from inf), and numpy's error model drops the division checks.
FAST = {"fastmath": {"nsz", "arcp", "contract", "afn", "reassoc"}, "error_model": "numpy", "cache": True}
PARALLEL = {**FAST, "parallel": True}
# The all-pairs passes split their tile rows into this many blocks, interleaved (block b takes tiles b, b + BLOCKS,
# ...), each summed by one thread into a buffer of its own, the buffers then added in block order: the result is
# the same whatever the number of threads (numba's, gossamer.core.threads).
BLOCKS = 16


def high_low(x, precision):
    """Positions x (n, 3) about their centre in units of their span, as high and low parts of ``precision``.

    Returns (high, low, span): x - centre = span (high + low), each part (3, n)
    contiguous per component. Single-precision pairs then err by eps |r|, not
    eps |x| (see :func:`all_pairs_action`).
    """
    centre = x.mean(axis=0)
    span = np.abs(x - centre).max() or 1.0
    scaled = (x - centre) / span
    high = scaled.astype(precision)
    low = (scaled - high).astype(precision)
    return np.ascontiguousarray(high.T), np.ascontiguousarray(low.T), span


# Partners per tile of the all-pairs passes: at most 256, so a tile's positions, charges and partner
# sums (double precision too) stay in L1.
TILE_MIN, TILE_MAX = 64, 256


@register_jitable
def tile_size(n):
    """Nodes per tile of the all-pairs passes over n nodes: n/32 in multiples of 16, within 64 and 256.

    A pass spends a row's reductions on each tile it visits, so long tiles pay
    once many rows share them; but a tile with itself is a row pass that visits
    its pairs twice, tile/n more pairs in all, so tiles grow with n (a 32nd at most
    from 2,048 nodes). At 10,000 nodes (`benchmarks/kernels.py`, 512-bit
    vectors) 256 against 64 took the single-precision action 42-46 against
    58-60 ms, the forces 57-59 against 68-73 ms; with 256-bit vectors 57
    against 68 and 82 against 84 ms.
    """
    return min(TILE_MAX, max(TILE_MIN, (n // 32) // 16 * 16))


@njit(inline="always")
def inverse_distance(r2, refine):
    """1/sqrt(r2); with ``refine`` from single precision's estimate and two Newton steps in double."""
    if refine:
        y = np.float64(np.float32(1.0) / np.sqrt(np.float32(r2)))
        y = y * (1.5 - 0.5 * r2 * y * y)
        return y * (1.5 - 0.5 * r2 * y * y)
    return 1.0 / np.sqrt(r2)


@njit(inline="always")
def pair_share(rx, ry, rz, ux, uy, uz, qq, inv, three):
    """K (d_i - d_k) of one pair, r = x_i - x_k and u = d_i - d_k: c3 u - 3 c3 (r.u)/|r|^2 r, c3 = qq/|r|^3.

    ``inv`` is 1/|r| (zero for a row's own pair, which then adds nothing); ``three`` in the pass's precision.
    """
    inv2 = inv * inv
    c3 = qq * inv2 * inv
    c5 = three * c3 * inv2 * (rx * ux + ry * uy + rz * uz)
    return c3 * ux - c5 * rx, c3 * uy - c5 * ry, c3 * uz - c5 * rz


@njit(**PARALLEL)
def block_total(sums, k_e):
    """k_e times the blocks' sums (blocks, 3, n), added in block order: (n, 3)."""
    blocks, _, n = sums.shape
    total = np.empty((n, 3))
    for i in prange(n):
        for a in range(3):
            s = 0.0
            for b in range(blocks):
                s += sums[b, a, i]
            total[i, a] = k_e * s
    return total


@njit(**PARALLEL)
def all_pairs_action(hx, hy, hz, lx, ly, lz, charge, k_e, dx, dy, dz, one):
    """The Jacobian action (dF/dx) d (n, 3) of every pair i != k, near ones included.

    In tiles of :func:`tile_size` nodes: each pair of distinct tiles (I < J) is visited
    once, its share reduced into row i's sum and stored into J's partner
    sums, which lie contiguous in a tile-long array, so the inner loop still
    vectorises; a tile with itself is a row pass (each pair twice, the
    pair's own row i = k adding zero through a select, not a branch).
    Against one row pass over all n (each pair twice), 74 against 82 ms in
    single precision and 129 against 186 ms in double at 10,000 nodes, 0.47
    against 0.53 and 0.87 against 1.20 ms at 800 (`benchmarks/kernels.py`).
    The near pairs are then taken out with :func:`pair_action`.

    All arrays have the precision of ``one`` (1.0 as float64 or float32),
    which sets the precision of the pairs and of the sums within a tile
    (a row's over one tile, a partner tile's over one tile's rows); the
    sums over tiles are in double precision. Each position comes as a high part h and a low part l
    (x = h + l, l = 0 in double precision), and a pair's r is (h_i - h_k) +
    (l_i - l_k): the rounding of the positions then errs by eps |r|, not
    eps |x|, so close pairs far from the origin keep single precision's
    accuracy (4e-7 against 5e-3 of the action for threads 100 um apart at
    0.3 m). Single precision is about 2x faster. Coincident distinct nodes
    give inf/NaN: the force evaluation at the same state has refused them
    already.
    """
    n = hx.shape[0]
    tile = tile_size(n)
    zero, three = one - one, one + one + one
    n_tiles = (n + tile - 1) // tile
    blocks = min(BLOCKS, n_tiles)
    sums = np.zeros((blocks, 3, n))
    for b in prange(blocks):
        sx, sy, sz = sums[b, 0], sums[b, 1], sums[b, 2]
        for start in range(b * tile, n, blocks * tile):
            stop = min(start + tile, n)
            # The tile with itself, as slices: indices from 0 let the compiler vectorise the row's loop.
            kx, ky, kz = hx[start:stop], hy[start:stop], hz[start:stop]
            kxl, kyl, kzl = lx[start:stop], ly[start:stop], lz[start:stop]
            kdx, kdy, kdz, kq = dx[start:stop], dy[start:stop], dz[start:stop], charge[start:stop]
            for i in range(start, stop):
                xi, yi, zi, ui, vi, wi, qi = hx[i], hy[i], hz[i], dx[i], dy[i], dz[i], charge[i]
                xl, yl, zl, own = lx[i], ly[i], lz[i], i - start
                ax = ay = az = zero
                for k in range(stop - start):
                    rx = (xi - kx[k]) + (xl - kxl[k])
                    ry = (yi - ky[k]) + (yl - kyl[k])
                    rz = (zi - kz[k]) + (zl - kzl[k])
                    ux, uy, uz = ui - kdx[k], vi - kdy[k], wi - kdz[k]
                    inv = one / np.sqrt(rx * rx + ry * ry + rz * rz) if k != own else zero
                    tx, ty, tz = pair_share(rx, ry, rz, ux, uy, uz, qi * kq[k], inv, three)
                    ax += tx
                    ay += ty
                    az += tz
                sx[i] += ax
                sy[i] += ay
                sz[i] += az
            for first in range(stop, n, tile):
                last = min(first + tile, n)
                # The partner tile as contiguous slices: loads and the partner sums' stores vectorise.
                kx, ky, kz = hx[first:last], hy[first:last], hz[first:last]
                kxl, kyl, kzl = lx[first:last], ly[first:last], lz[first:last]
                kdx, kdy, kdz, kq = dx[first:last], dy[first:last], dz[first:last], charge[first:last]
                px = np.zeros(last - first, dtype=hx.dtype)
                py, pz = np.zeros_like(px), np.zeros_like(px)
                for i in range(start, stop):
                    xi, yi, zi, ui, vi, wi, qi = hx[i], hy[i], hz[i], dx[i], dy[i], dz[i], charge[i]
                    xl, yl, zl = lx[i], ly[i], lz[i]
                    ax = ay = az = zero
                    for k in range(last - first):
                        rx = (xi - kx[k]) + (xl - kxl[k])
                        ry = (yi - ky[k]) + (yl - kyl[k])
                        rz = (zi - kz[k]) + (zl - kzl[k])
                        ux, uy, uz = ui - kdx[k], vi - kdy[k], wi - kdz[k]
                        inv = one / np.sqrt(rx * rx + ry * ry + rz * rz)
                        tx, ty, tz = pair_share(rx, ry, rz, ux, uy, uz, qi * kq[k], inv, three)
                        ax += tx
                        ay += ty
                        az += tz
                        px[k] -= tx
                        py[k] -= ty
                        pz[k] -= tz
                    sx[i] += ax
                    sy[i] += ay
                    sz[i] += az
                for k in range(last - first):
                    sx[first + k] += px[k]
                    sy[first + k] += py[k]
                    sz[first + k] += pz[k]
    return block_total(sums, k_e)


@njit(**PARALLEL)
def all_pairs_forces(px, py, pz, charge, k_e, limit2, refine=False):
    """Forces (n, 3) of every pair i != k, near ones included, and how many pairs are closer than sqrt(limit2).

    In tiles of :func:`tile_size` nodes, as :func:`all_pairs_action`: each pair of
    distinct tiles once, a tile with itself as a row pass; at 10,000 nodes
    89 against 156 ms for one row pass over all n, which visits each pair
    twice (`benchmarks/kernels.py`, 256-bit vectors), and 258 ms for a
    scratch pass over the upper triangle whose partner sums span the whole
    array.
    A closest-pair search would not vectorise (a floating-point min keeps
    its NaN order), so the pass counts the pairs closer than the limit
    instead, an integer sum; each pair (i, k) with r2 < limit2 counts
    twice. With ``refine`` the inverse distance starts from single
    precision's reciprocal square root and takes two Newton steps in double
    precision (relative error about 2e-7 -> 1e-13 -> 4e-16, the last
    double precision's rounding, for r^2 from 1e-14 to 1e6 m^2): that pays with
    512-bit vectors on most processors (``vector_width.refined_inverse_distance``). Distances beyond
    single precision's range (below 1e-19 m, where forces are refused
    anyway, or above 1e19 m) are not for it. The near pairs' share is taken
    out by the caller (their forces come from :func:`pair_forces`). Two
    distinct nodes at one point count as close for any limit2 > 0.
    """
    n = px.shape[0]
    tile = tile_size(n)
    n_tiles = (n + tile - 1) // tile
    blocks = min(BLOCKS, n_tiles)
    sums = np.zeros((blocks, 3, n))
    closes = np.zeros(blocks, np.int64)
    for b in prange(blocks):
        sx, sy, sz = sums[b, 0], sums[b, 1], sums[b, 2]
        close = 0
        for start in range(b * tile, n, blocks * tile):
            stop = min(start + tile, n)
            kx, ky, kz, kq = px[start:stop], py[start:stop], pz[start:stop], charge[start:stop]
            for i in range(start, stop):
                xi, yi, zi, qi, own = px[i], py[i], pz[i], charge[i], i - start
                ax = ay = az = 0.0
                for k in range(stop - start):
                    rx, ry, rz = xi - kx[k], yi - ky[k], zi - kz[k]
                    r2 = rx * rx + ry * ry + rz * rz
                    inv = inverse_distance(r2, refine) if k != own else 0.0
                    c3 = kq[k] * inv * inv * inv
                    ax += c3 * rx
                    ay += c3 * ry
                    az += c3 * rz
                    close += 1 if (r2 < limit2) & (k != own) else 0
                sx[i] += qi * ax
                sy[i] += qi * ay
                sz[i] += qi * az
            for first in range(stop, n, tile):
                last = min(first + tile, n)
                kx, ky, kz, kq = px[first:last], py[first:last], pz[first:last], charge[first:last]
                fx, fy, fz = np.zeros(last - first), np.zeros(last - first), np.zeros(last - first)
                for i in range(start, stop):
                    xi, yi, zi, qi = px[i], py[i], pz[i], charge[i]
                    ax = ay = az = 0.0
                    for k in range(last - first):
                        rx, ry, rz = xi - kx[k], yi - ky[k], zi - kz[k]
                        r2 = rx * rx + ry * ry + rz * rz
                        inv = inverse_distance(r2, refine)
                        inv3 = inv * inv * inv
                        c3 = kq[k] * inv3
                        ax += c3 * rx
                        ay += c3 * ry
                        az += c3 * rz
                        c3 = qi * inv3
                        fx[k] -= c3 * rx
                        fy[k] -= c3 * ry
                        fz[k] -= c3 * rz
                        close += 2 if r2 < limit2 else 0
                    sx[i] += qi * ax
                    sy[i] += qi * ay
                    sz[i] += qi * az
                for k in range(last - first):
                    sx[first + k] += kq[k] * fx[k]
                    sy[first + k] += kq[k] * fy[k]
                    sz[first + k] += kq[k] * fz[k]
        closes[b] = close
    return block_total(sums, k_e), closes.sum()


@njit(**FAST)
def ring_far_rows(x, charge, thread, along, near_same, near_across, adjacent, spider_layers, k_e,
                  row_thread, frames, relative, out):
    """dF/dx of the far pairs on the rows of some threads, in thread frames, summed into circulant blocks.

    For each node i on a thread t with ``row_thread[t]`` and each node k of
    another or the same thread that is not near i, with d = (thread_k - t)
    mod n_t and R_t = ``frames[t]`` (thread frame to global; ``relative[d]``
    = R_t^T R_{t+d}):
        out[0][3 a_i:, 3 a_i:] += R_t^T K R_t,   out[d][3 a_i:, 3 a_k:] -= R_t^T K R_{t+d},
    with K = dF_i/dx_i (module docstring) and a the position along a thread.
    Pairs with the spider (thread -1) add their K to out[0] only.
    out: (n_t, 3 n_per, 3 n_per), N/m.
    """
    n = x.shape[0]
    n_t = frames.shape[0]
    for i in range(n):
        t = thread[i]
        if t < 0 or not row_thread[t]:
            continue
        ri = 3 * along[i]
        f00, f10, f20 = frames[t, 0, 0], frames[t, 1, 0], frames[t, 2, 0]
        f01, f11, f21 = frames[t, 0, 1], frames[t, 1, 1], frames[t, 2, 1]
        f02, f12, f22 = frames[t, 0, 2], frames[t, 1, 2], frames[t, 2, 2]
        diag = np.zeros((3, 3))
        s_last = -1
        d = 0
        block = out[0]
        g00 = g10 = g20 = g01 = g11 = g21 = g02 = g12 = g22 = 0.0
        e00 = e01 = e02 = e10 = e11 = e12 = e20 = e21 = e22 = 0.0
        for k in range(n):
            if k == i or is_near(thread, along, i, k, near_same, near_across, adjacent, spider_layers):
                continue
            rx, ry, rz = x[i, 0] - x[k, 0], x[i, 1] - x[k, 1], x[i, 2] - x[k, 2]
            inv2 = 1.0 / (rx * rx + ry * ry + rz * rz)
            c3 = k_e * charge[i] * charge[k] * inv2 * np.sqrt(inv2)
            c5 = 3.0 * c3 * inv2
            u0 = f00 * rx + f10 * ry + f20 * rz
            u1 = f01 * rx + f11 * ry + f21 * rz
            u2 = f02 * rx + f12 * ry + f22 * rz
            diag[0, 0] += c3 - c5 * u0 * u0
            diag[0, 1] -= c5 * u0 * u1
            diag[0, 2] -= c5 * u0 * u2
            diag[1, 1] += c3 - c5 * u1 * u1
            diag[1, 2] -= c5 * u1 * u2
            diag[2, 2] += c3 - c5 * u2 * u2
            s = thread[k]
            if s < 0:
                continue
            if s != s_last:
                s_last = s
                d = s - t
                if d < 0:
                    d += n_t
                block = out[d]
                g00, g10, g20 = frames[s, 0, 0], frames[s, 1, 0], frames[s, 2, 0]
                g01, g11, g21 = frames[s, 0, 1], frames[s, 1, 1], frames[s, 2, 1]
                g02, g12, g22 = frames[s, 0, 2], frames[s, 1, 2], frames[s, 2, 2]
                e00, e01, e02 = relative[d, 0, 0], relative[d, 0, 1], relative[d, 0, 2]
                e10, e11, e12 = relative[d, 1, 0], relative[d, 1, 1], relative[d, 1, 2]
                e20, e21, e22 = relative[d, 2, 0], relative[d, 2, 1], relative[d, 2, 2]
            w0 = g00 * rx + g10 * ry + g20 * rz
            w1 = g01 * rx + g11 * ry + g21 * rz
            w2 = g02 * rx + g12 * ry + g22 * rz
            rk = 3 * along[k]
            c0, c1, c2 = c5 * u0, c5 * u1, c5 * u2
            block[ri, rk] -= c3 * e00 - c0 * w0
            block[ri, rk + 1] -= c3 * e01 - c0 * w1
            block[ri, rk + 2] -= c3 * e02 - c0 * w2
            block[ri + 1, rk] -= c3 * e10 - c1 * w0
            block[ri + 1, rk + 1] -= c3 * e11 - c1 * w1
            block[ri + 1, rk + 2] -= c3 * e12 - c1 * w2
            block[ri + 2, rk] -= c3 * e20 - c2 * w0
            block[ri + 2, rk + 1] -= c3 * e21 - c2 * w1
            block[ri + 2, rk + 2] -= c3 * e22 - c2 * w2
        diag[1, 0], diag[2, 0], diag[2, 1] = diag[0, 1], diag[0, 2], diag[1, 2]
        for a in range(3):
            for b in range(3):
                out[0, ri + a, ri + b] += diag[a, b]
    return out


def single_precision_action(x, charge, k_e, d):
    """All-pairs action (n, 3) in float32 (N per unit of d), on positions about their centre in units of their span.

    Centred and scaled, positions, charges and d are O(1), so nothing under-
    or overflows; positions go as float32 high and low parts. Against the
    double-precision pass: a few 1e-7 of the action, a few 1e-6 of the far
    pairs' share (tests/test_single_precision.py).
    """
    d_max = np.abs(d).max()
    if not d_max > 0.0:
        return np.zeros_like(d) if d_max == 0.0 else np.full_like(d, np.nan)
    q_max = np.abs(charge).max() or 1.0
    single = np.float32
    high, low, span = high_low(x, single)
    return all_pairs_action(*high, *low, (charge / q_max).astype(single), k_e * q_max * q_max * d_max / span ** 3,
                            *np.ascontiguousarray((d / d_max).T, dtype=single), single(1.0))
