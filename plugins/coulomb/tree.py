"""A Barnes-Hut tree for the far pairs' Coulomb Jacobian action: O(n log n) per action instead of O(n^2).

The action on a displacement d (``direct``) is, per charged node i,
    (dF d)_i = k_e q_i sum_k [q_k T(x_i - x_k) d_i - T(x_i - x_k) p_k],
with p_k = q_k d_k and T(r) = I/|r|^3 - 3 r r^T/|r|^5 = -H(r), H the Hessian
of 1/|r|. A kd-tree halves the nodes at the median of their widest axis
(in multiples of 16 nodes) down to leaves of at most ``leaf`` nodes. A target leaf takes a source cell
of centre c and radius rho whole when |c_t - c| > (rho_t + rho)/theta, by
the Taylor series of H about c to second order (s_k = x_k - c, R = x_i - c):
    sum_k q_k H(R - s_k)   = Q H - H'.D + H'':M/2,
    sum_k H(R - s_k) p_k   = H P0 - H':P1 + H'':P2/2,
with the charge moments Q = sum q_k, D = sum q_k s_k, M = sum q_k s_k s_k
and the dipole moments P0 = sum p_k, P1 = sum p_k s_k, P2 = sum p_k s_k s_k
(H', H'': the third and fourth derivatives of 1/|R|); pair by pair
otherwise, in single precision. The truncation errs by about theta^3 of a
cell's share (tests/test_coulomb_tree.py).
Units as the direct kernels: x in m, q in C, the action in N per unit of d.
"""

import numpy as np
from numba import njit, prange

from gossamer_plugins.coulomb.direct import PARALLEL, high_low, pair_share



@njit(cache=True)
def build_tree(x, leaf):
    """kd-tree over the rows of x (n, 3): (order, lo, hi, child, centre, radius).

    Cell j holds the nodes order[lo[j]:hi[j]]; its children are child[j] and
    child[j] + 1 (child -1 for a leaf). Cells are numbered breadth first, so
    a parent comes before its children. Centre: the nodes' mean (m), radius:
    the largest distance from it (m).
    """
    n = x.shape[0]
    order = np.arange(n)
    cap = 4 * (n // max(1, leaf // 2) + 2)
    lo = np.empty(cap, np.int64)
    hi = np.empty(cap, np.int64)
    child = np.full(cap, -1, np.int64)
    lo[0], hi[0] = 0, n
    count, j = 1, 0
    while j < count:
        a, b = lo[j], hi[j]
        if b - a > leaf:
            widest, axis = -1.0, 0
            for u in range(3):
                low, high = np.inf, -np.inf
                for m in range(a, b):
                    v = x[order[m], u]
                    low, high = min(low, v), max(high, v)
                if high - low > widest:
                    widest, axis = high - low, u
            members = order[a:b].copy()
            order[a:b] = members[np.argsort(x[members, axis], kind="mergesort")]
            # Halves in multiples of 16 nodes where possible: full vectors in the leaves' loops.
            middle = a + max(16, ((b - a) // 2 + 8) // 16 * 16) if b - a > 32 else (a + b) // 2
            child[j] = count
            lo[count], hi[count] = a, middle
            lo[count + 1], hi[count + 1] = middle, b
            count += 2
        j += 1
    centre = np.zeros((count, 3))
    radius = np.zeros(count)
    for j in range(count):
        a, b = lo[j], hi[j]
        for m in range(a, b):
            for u in range(3):
                centre[j, u] += x[order[m], u]
        for u in range(3):
            centre[j, u] /= b - a
        r2 = 0.0
        for m in range(a, b):
            s2 = 0.0
            for u in range(3):
                s = x[order[m], u] - centre[j, u]
                s2 += s * s
            r2 = max(r2, s2)
        radius[j] = np.sqrt(r2)
    return order, lo[:count].copy(), hi[:count].copy(), child[:count].copy(), centre, radius


@njit(cache=True)
def interaction_lists(lo, hi, child, centre, radius, theta):
    """Per target leaf, the cells taken whole (far) and the leaves taken pair by pair (near).

    Returns (leaves, far_start, far, near_start, near): leaf t = leaves[l] takes
    far[far_start[l]:far_start[l + 1]] and near[near_start[l]:near_start[l + 1]].
    """
    count = lo.shape[0]
    leaves = np.nonzero(child < 0)[0]
    far_start = np.zeros(leaves.size + 1, np.int64)
    near_start = np.zeros(leaves.size + 1, np.int64)
    far_list = [np.int64(0) for _ in range(0)]
    near_list = [np.int64(0) for _ in range(0)]
    stack = np.empty(count, np.int64)
    for l in range(leaves.size):
        t = leaves[l]
        stack[0], top = 0, 1
        while top > 0:
            top -= 1
            s = stack[top]
            gap2 = 0.0
            for u in range(3):
                g = centre[t, u] - centre[s, u]
                gap2 += g * g
            reach = (radius[t] + radius[s]) / theta
            if s != t and gap2 > reach * reach:
                far_list.append(s)
            elif child[s] < 0:
                near_list.append(s)
            else:
                stack[top] = child[s]
                stack[top + 1] = child[s] + 1
                top += 2
        far_start[l + 1] = len(far_list)
        near_start[l + 1] = len(near_list)
    far = np.empty(len(far_list), np.int64)
    for m in range(far.size):
        far[m] = far_list[m]
    near = np.empty(len(near_list), np.int64)
    for m in range(near.size):
        near[m] = near_list[m]
    return leaves, far_start, far, near_start, near


@njit(cache=True)
def near_sources(lo, hi, near_start, near):
    """Per target leaf, the nodes of its near leaves in one run: (src_start, src).

    Leaf l's sources are src[src_start[l]:src_start[l + 1]] (tree order).
    """
    leaves = near_start.size - 1
    src_start = np.zeros(leaves + 1, np.int64)
    for l in range(leaves):
        total = 0
        for f in range(near_start[l], near_start[l + 1]):
            total += hi[near[f]] - lo[near[f]]
        src_start[l + 1] = src_start[l] + total
    src = np.empty(src_start[-1], np.int64)
    for l in range(leaves):
        at = src_start[l]
        for f in range(near_start[l], near_start[l + 1]):
            for m in range(lo[near[f]], hi[near[f]]):
                src[at] = m
                at += 1
    return src_start, src


@njit(cache=True)
def gather(values, src):
    """values[src] as a contiguous array (values 1-d)."""
    out = np.empty(src.size, values.dtype)
    for k in range(src.size):
        out[k] = values[src[k]]
    return out


@njit(**PARALLEL)
def near_action(leaves, lo, hi, src_start, src, targets, sources, dx, dy, dz, one):
    """Per node (n, 3), the near leaves' share sum_k q_k T(x_i - x_k) (d_i - d_k), i != k (tree order).

    ``targets``: the nodes' positions as high and low parts (hx, hy, hz, lx,
    ly, lz); ``sources``: the same and the charges, gathered for each target
    leaf into one contiguous run (src from :func:`near_sources`), so the pair
    loop vectorises; d (dx, dy, dz) per node. All of the precision of ``one``
    (as ``direct.all_pairs_action``); sums over one target's
    sources in that precision, the result in double.
    """
    hx, hy, hz, lx, ly, lz = targets
    gx, gy, gz, gxl, gyl, gzl, gq = sources
    n = hx.shape[0]
    zero, three = one - one, one + one + one
    gdx, gdy, gdz = gather(dx, src), gather(dy, src), gather(dz, src)
    out = np.zeros((n, 3))
    for l in prange(leaves.size):  # each target leaf by one thread: the same sums for any thread count
        first, last = src_start[l], src_start[l + 1]
        kx, ky, kz, kxl, kyl, kzl = gx[first:last], gy[first:last], gz[first:last], gxl[first:last], gyl[first:last], gzl[first:last]
        kdx, kdy, kdz, kq = gdx[first:last], gdy[first:last], gdz[first:last], gq[first:last]
        for m in range(lo[leaves[l]], hi[leaves[l]]):
            xi, yi, zi, xl, yl, zl = hx[m], hy[m], hz[m], lx[m], ly[m], lz[m]
            ui, vi, wi = dx[m], dy[m], dz[m]
            ax = ay = az = zero
            for k in range(last - first):
                rx = (xi - kx[k]) + (xl - kxl[k])
                ry = (yi - ky[k]) + (yl - kyl[k])
                rz = (zi - kz[k]) + (zl - kzl[k])
                r2 = rx * rx + ry * ry + rz * rz
                # Zero for the target itself, through a select: nodes apart are never at one point (the
                # forces refuse closer than min_distance), so r2 = 0 is the pair i = k.
                inv = one / np.sqrt(r2) if r2 > zero else zero
                tx, ty, tz = pair_share(rx, ry, rz, ui - kdx[k], vi - kdy[k], wi - kdz[k], kq[k], inv, three)
                ax += tx
                ay += ty
                az += tz
            out[m, 0], out[m, 1], out[m, 2] = ax, ay, az
    return out


@njit(cache=True)
def dipole_moments(xs, ps, lo, hi, child, centre):
    """Per cell: P0 (3), P1 (3, 3: p_a s_b) and P2 (3, 3, 3: p_a s_b s_c) of the dipoles ps (n, 3) about its centre.

    Leaves sum their nodes; a parent shifts its children's moments by
    e = c_child - c_parent (s -> s + e): P1 += P0 e, P2_abc += P1_ab e_c +
    P1_ac e_b + P0_a e_b e_c. Children come after their parent, so cells go
    from the last to the first.
    """
    count = lo.shape[0]
    P0 = np.zeros((count, 3))
    P1 = np.zeros((count, 3, 3))
    P2 = np.zeros((count, 3, 3, 3))
    for j in range(count - 1, -1, -1):
        if child[j] < 0:
            for m in range(lo[j], hi[j]):
                s0, s1, s2 = xs[m, 0] - centre[j, 0], xs[m, 1] - centre[j, 1], xs[m, 2] - centre[j, 2]
                s = (s0, s1, s2)
                for a in range(3):
                    p = ps[m, a]
                    P0[j, a] += p
                    for b in range(3):
                        ps_b = p * s[b]
                        P1[j, a, b] += ps_b
                        for c in range(3):
                            P2[j, a, b, c] += ps_b * s[c]
            continue
        for k in (child[j], child[j] + 1):
            e = (centre[k, 0] - centre[j, 0], centre[k, 1] - centre[j, 1], centre[k, 2] - centre[j, 2])
            for a in range(3):
                P0[j, a] += P0[k, a]
                for b in range(3):
                    P1[j, a, b] += P1[k, a, b] + P0[k, a] * e[b]
                    for c in range(3):
                        P2[j, a, b, c] += (P2[k, a, b, c] + P1[k, a, b] * e[c] + P1[k, a, c] * e[b]
                                           + P0[k, a] * e[b] * e[c])
    return P0, P1, P2


STATE_ROWS = 13   # per far cell: centre (3), Q, D (3), M (xx, xy, xz, yy, yz, zz)
DIPOLE_ROWS = 30  # per far cell: P0 (3), P1 (9, row-major), P2 (18: [b][cd] with c <= d)


@njit(cache=True)
def far_state(far, centre, Q, D, M):
    """The far cells' centres and charge moments, one column per entry of the far lists (STATE_ROWS, n_far)."""
    st = np.empty((STATE_ROWS, far.size))
    for f in range(far.size):
        c = far[f]
        st[0, f], st[1, f], st[2, f] = centre[c, 0], centre[c, 1], centre[c, 2]
        st[3, f], st[4, f], st[5, f], st[6, f] = Q[c], D[c, 0], D[c, 1], D[c, 2]
        st[7, f], st[8, f], st[9, f] = M[c, 0, 0], M[c, 0, 1], M[c, 0, 2]
        st[10, f], st[11, f], st[12, f] = M[c, 1, 1], M[c, 1, 2], M[c, 2, 2]
    return st


@njit(cache=True)
def far_dipoles(far, P0, P1, P2):
    """The far cells' dipole moments, one column per entry of the far lists (DIPOLE_ROWS, n_far)."""
    pk = np.empty((DIPOLE_ROWS, far.size))
    for f in range(far.size):
        c = far[f]
        for a in range(3):
            pk[a, f] = P0[c, a]
            for b in range(3):
                pk[3 + 3 * a + b, f] = P1[c, a, b]
            pk[12 + 6 * a, f] = P2[c, a, 0, 0]
            pk[13 + 6 * a, f] = P2[c, a, 0, 1]
            pk[14 + 6 * a, f] = P2[c, a, 0, 2]
            pk[15 + 6 * a, f] = P2[c, a, 1, 1]
            pk[16 + 6 * a, f] = P2[c, a, 1, 2]
            pk[17 + 6 * a, f] = P2[c, a, 2, 2]
    return pk


@njit(**PARALLEL)
def tree_action(xs, qs, ds, lo, hi, child, centre, leaves, far_start, far, st, near_sum, k_e):
    """The all-pairs action (n, 3) in tree order: far cells by their moments, near leaves pair by pair.

    xs, qs, ds: positions (m), charges (C) and the displacement in tree order;
    st from :func:`far_state`; near_sum (n, 3): the near leaves' share
    sum_k q_k T (d_i - d_k) (:func:`near_action`). See the module docstring for
    the series. Each target's loop runs over its far cells' columns, so it
    vectorises.
    """
    n = xs.shape[0]
    ps = np.empty((n, 3))
    for m in range(n):
        for a in range(3):
            ps[m, a] = qs[m] * ds[m, a]
    P0, P1, P2 = dipole_moments(xs, ps, lo, hi, child, centre)
    pk = far_dipoles(far, P0, P1, P2)
    nf = far.size
    st1, pk1 = st.ravel(), pk.ravel()
    px, py, pz = xs[:, 0].copy(), xs[:, 1].copy(), xs[:, 2].copy()
    dx, dy, dz = ds[:, 0].copy(), ds[:, 1].copy(), ds[:, 2].copy()
    ox, oy, oz = near_sum[:, 0].copy(), near_sum[:, 1].copy(), near_sum[:, 2].copy()
    for l in prange(leaves.size):  # each target leaf by one thread: the same sums for any thread count
        t = leaves[l]
        a0, b0 = lo[t], hi[t]
        # The leaf's far columns as views: indices from 0 let the compiler vectorise the loop.
        first, last = far_start[l], far_start[l + 1]
        # One contiguous 1-d slice per row (C layout): the loop over the leaf's far cells vectorises.
        s0 = st1[0 * nf + first:0 * nf + last]
        s1 = st1[1 * nf + first:1 * nf + last]
        s2 = st1[2 * nf + first:2 * nf + last]
        s3 = st1[3 * nf + first:3 * nf + last]
        s4 = st1[4 * nf + first:4 * nf + last]
        s5 = st1[5 * nf + first:5 * nf + last]
        s6 = st1[6 * nf + first:6 * nf + last]
        s7 = st1[7 * nf + first:7 * nf + last]
        s8 = st1[8 * nf + first:8 * nf + last]
        s9 = st1[9 * nf + first:9 * nf + last]
        s10 = st1[10 * nf + first:10 * nf + last]
        s11 = st1[11 * nf + first:11 * nf + last]
        s12 = st1[12 * nf + first:12 * nf + last]
        p0 = pk1[0 * nf + first:0 * nf + last]
        p1 = pk1[1 * nf + first:1 * nf + last]
        p2 = pk1[2 * nf + first:2 * nf + last]
        p3 = pk1[3 * nf + first:3 * nf + last]
        p4 = pk1[4 * nf + first:4 * nf + last]
        p5 = pk1[5 * nf + first:5 * nf + last]
        p6 = pk1[6 * nf + first:6 * nf + last]
        p7 = pk1[7 * nf + first:7 * nf + last]
        p8 = pk1[8 * nf + first:8 * nf + last]
        p9 = pk1[9 * nf + first:9 * nf + last]
        p10 = pk1[10 * nf + first:10 * nf + last]
        p11 = pk1[11 * nf + first:11 * nf + last]
        p12 = pk1[12 * nf + first:12 * nf + last]
        p13 = pk1[13 * nf + first:13 * nf + last]
        p14 = pk1[14 * nf + first:14 * nf + last]
        p15 = pk1[15 * nf + first:15 * nf + last]
        p16 = pk1[16 * nf + first:16 * nf + last]
        p17 = pk1[17 * nf + first:17 * nf + last]
        p18 = pk1[18 * nf + first:18 * nf + last]
        p19 = pk1[19 * nf + first:19 * nf + last]
        p20 = pk1[20 * nf + first:20 * nf + last]
        p21 = pk1[21 * nf + first:21 * nf + last]
        p22 = pk1[22 * nf + first:22 * nf + last]
        p23 = pk1[23 * nf + first:23 * nf + last]
        p24 = pk1[24 * nf + first:24 * nf + last]
        p25 = pk1[25 * nf + first:25 * nf + last]
        p26 = pk1[26 * nf + first:26 * nf + last]
        p27 = pk1[27 * nf + first:27 * nf + last]
        p28 = pk1[28 * nf + first:28 * nf + last]
        p29 = pk1[29 * nf + first:29 * nf + last]
        for m in range(a0, b0):
            xm, ym, zm, ux, uy, uz = px[m], py[m], pz[m], dx[m], dy[m], dz[m]
            sum_x = sum_y = sum_z = 0.0
            for f in range(last - first):
                Rx, Ry, Rz = xm - s0[f], ym - s1[f], zm - s2[f]
                q0, D0, D1, D2 = s3[f], s4[f], s5[f], s6[f]
                M00, M01, M02, M11, M12, M22 = s7[f], s8[f], s9[f], s10[f], s11[f], s12[f]
                trM = M00 + M11 + M22
                p0x, p0y, p0z = p0[f], p1[f], p2[f]
                a00, a01, a02 = p3[f], p4[f], p5[f]
                a10, a11, a12 = p6[f], p7[f], p8[f]
                a20, a21, a22 = p9[f], p10[f], p11[f]
                trP1 = a00 + a11 + a22
                e000, e001, e002, e011, e012, e022 = p12[f], p13[f], p14[f], p15[f], p16[f], p17[f]
                e100, e101, e102, e111, e112, e122 = p18[f], p19[f], p20[f], p21[f], p22[f], p23[f]
                e200, e201, e202, e211, e212, e222 = p24[f], p25[f], p26[f], p27[f], p28[f], p29[f]
                # t_b = sum_c P2[b, c, c] (p |s|^2), v_a = sum_b P2[b, b, a] ((p.s) s)
                tx, ty, tz = e000 + e011 + e022, e100 + e111 + e122, e200 + e211 + e222
                vx, vy, vz = e000 + e101 + e202, e001 + e111 + e212, e002 + e112 + e222
                inv2 = 1.0 / (Rx * Rx + Ry * Ry + Rz * Rz)
                i3 = inv2 * np.sqrt(inv2)
                i5 = i3 * inv2
                i7 = i5 * inv2
                i9 = i7 * inv2
                Ru = Rx * ux + Ry * uy + Rz * uz
                RD = Rx * D0 + Ry * D1 + Rz * D2
                Du = D0 * ux + D1 * uy + D2 * uz
                MRx = M00 * Rx + M01 * Ry + M02 * Rz
                MRy = M01 * Rx + M11 * Ry + M12 * Rz
                MRz = M02 * Rx + M12 * Ry + M22 * Rz
                Mux = M00 * ux + M01 * uy + M02 * uz
                Muy = M01 * ux + M11 * uy + M12 * uz
                Muz = M02 * ux + M12 * uy + M22 * uz
                RMR = Rx * MRx + Ry * MRy + Rz * MRz
                RMu = Rx * Mux + Ry * Muy + Rz * Muz
                # G u = [Q H - H'.D + H'':M/2] u for u = d_i (the charges' field gradient on d_i)
                h2 = 3.0 * i5 * Ru
                gx = q0 * (h2 * Rx - i3 * ux)
                gy = q0 * (h2 * Ry - i3 * uy)
                gz = q0 * (h2 * Rz - i3 * uz)
                c3a = -15.0 * i7 * Ru * RD
                gx -= c3a * Rx + 3.0 * i5 * (Rx * Du + ux * RD + D0 * Ru)
                gy -= c3a * Ry + 3.0 * i5 * (Ry * Du + uy * RD + D1 * Ru)
                gz -= c3a * Rz + 3.0 * i5 * (Rz * Du + uz * RD + D2 * Ru)
                c4a = 105.0 * i9 * Ru * RMR - 15.0 * i7 * (Ru * trM + 2.0 * RMu)
                gx += 0.5 * (c4a * Rx - 15.0 * i7 * (2.0 * Ru * MRx + ux * RMR) + 3.0 * i5 * (ux * trM + 2.0 * Mux))
                gy += 0.5 * (c4a * Ry - 15.0 * i7 * (2.0 * Ru * MRy + uy * RMR) + 3.0 * i5 * (uy * trM + 2.0 * Muy))
                gz += 0.5 * (c4a * Rz - 15.0 * i7 * (2.0 * Ru * MRz + uz * RMR) + 3.0 * i5 * (uz * trM + 2.0 * Muz))
                # Y = H P0 - H':P1 + H'':P2/2 (the dipoles' share)
                RP0 = Rx * p0x + Ry * p0y + Rz * p0z
                yx = 3.0 * i5 * RP0 * Rx - i3 * p0x
                yy = 3.0 * i5 * RP0 * Ry - i3 * p0y
                yz = 3.0 * i5 * RP0 * Rz - i3 * p0z
                # P1 R (a: p index) and P1^T R
                P1Rx = a00 * Rx + a01 * Ry + a02 * Rz
                P1Ry = a10 * Rx + a11 * Ry + a12 * Rz
                P1Rz = a20 * Rx + a21 * Ry + a22 * Rz
                P1tRx = a00 * Rx + a10 * Ry + a20 * Rz
                P1tRy = a01 * Rx + a11 * Ry + a21 * Rz
                P1tRz = a02 * Rx + a12 * Ry + a22 * Rz
                RP1R = Rx * P1Rx + Ry * P1Ry + Rz * P1Rz
                yx -= -15.0 * i7 * RP1R * Rx + 3.0 * i5 * (Rx * trP1 + P1tRx + P1Rx)
                yy -= -15.0 * i7 * RP1R * Ry + 3.0 * i5 * (Ry * trP1 + P1tRy + P1Ry)
                yz -= -15.0 * i7 * RP1R * Rz + 3.0 * i5 * (Rz * trP1 + P1tRz + P1Rz)
                # S[b, a] = sum_c R_c P2[b, c, a];  A2_a = sum_b R_b S[b, a];  B2_a = sum_d R_d S[a, d]
                S00 = Rx * e000 + Ry * e001 + Rz * e002
                S01 = Rx * e001 + Ry * e011 + Rz * e012
                S02 = Rx * e002 + Ry * e012 + Rz * e022
                S10 = Rx * e100 + Ry * e101 + Rz * e102
                S11 = Rx * e101 + Ry * e111 + Rz * e112
                S12 = Rx * e102 + Ry * e112 + Rz * e122
                S20 = Rx * e200 + Ry * e201 + Rz * e202
                S21 = Rx * e201 + Ry * e211 + Rz * e212
                S22 = Rx * e202 + Ry * e212 + Rz * e222
                A2x = Rx * S00 + Ry * S10 + Rz * S20
                A2y = Rx * S01 + Ry * S11 + Rz * S21
                A2z = Rx * S02 + Ry * S12 + Rz * S22
                B2x = Rx * S00 + Ry * S01 + Rz * S02
                B2y = Rx * S10 + Ry * S11 + Rz * S12
                B2z = Rx * S20 + Ry * S21 + Rz * S22
                W = Rx * B2x + Ry * B2y + Rz * B2z
                Rt = Rx * tx + Ry * ty + Rz * tz
                Rv = Rx * vx + Ry * vy + Rz * vz
                w9, w7 = 105.0 * i9 * W, 15.0 * i7 * (Rt + 2.0 * Rv)
                yx += 0.5 * (w9 * Rx - w7 * Rx - 15.0 * i7 * (2.0 * A2x + B2x) + 3.0 * i5 * (tx + 2.0 * vx))
                yy += 0.5 * (w9 * Ry - w7 * Ry - 15.0 * i7 * (2.0 * A2y + B2y) + 3.0 * i5 * (ty + 2.0 * vy))
                yz += 0.5 * (w9 * Rz - w7 * Rz - 15.0 * i7 * (2.0 * A2z + B2z) + 3.0 * i5 * (tz + 2.0 * vz))
                # sum_k q_k T d_i - T p_k = -(G u) + Y, since T = -H
                sum_x += yx - gx
                sum_y += yy - gy
                sum_z += yz - gz
            ox[m] += sum_x
            oy[m] += sum_y
            oz[m] += sum_z
    out = np.empty((n, 3))
    for m in range(n):
        scale = k_e * qs[m]
        out[m, 0] = scale * ox[m]
        out[m, 1] = scale * oy[m]
        out[m, 2] = scale * oz[m]
    return out


# Per-unit costs of the cost rule (ns, this project's benchmark machine with 512-bit vectors,
# `benchmarks/tree_action.py`): one far cell at one target, one near pair, one pair of the direct
# single-precision pass (each pair visited once). The tree must come below TREE_MARGIN of the direct
# pass's estimate, which leaves its build and moments (3-14 ms at 10,000 nodes) to the margin.
FAR_EVAL_NS, NEAR_PAIR_NS, DIRECT_PAIR_NS = 11.0, 1.2, 1.0
TREE_MARGIN = 0.8


class TreeLinearisation:
    """The tree, its interaction lists and the charge moments at one set of positions x (n, 3).

    Built once per Newton iteration (the positions GMRES linearises at) and
    reused by every action there. The near pairs run in single precision on
    positions about their centre in units of their span, as high and low
    parts (as ``coulomb.single_precision_action``), unless ``single`` is
    false; the far cells in double precision. ``pays`` is the cost rule: the
    tree's far evaluations and near pairs at FAR_EVAL_NS and NEAR_PAIR_NS
    against TREE_MARGIN of the direct pass's n (n - 1)/2 pairs at
    DIRECT_PAIR_NS.
    """

    def __init__(self, x, charge, k_e, theta, leaf, single=True):
        self.x = x.copy()
        self.k_e = k_e
        order, lo, hi, child, centre, radius = build_tree(np.ascontiguousarray(x), leaf)
        leaves, far_start, far, near_start, near = interaction_lists(lo, hi, child, centre, radius, theta)
        xs, qs = np.ascontiguousarray(x[order]), np.ascontiguousarray(charge[order])
        # The charges' moments are the dipoles' of "dipoles" (q, 0, 0): Q = P0_x, D = P1_x., M = P2_x..
        charges = np.zeros_like(xs)
        charges[:, 0] = qs
        P0, P1, P2 = dipole_moments(xs, charges, lo, hi, child, centre)
        Q, D, M = P0[:, 0].copy(), np.ascontiguousarray(P1[:, 0]), np.ascontiguousarray(P2[:, 0])
        self.order, self.xs, self.qs, self.lo, self.hi, self.centre = order, xs, qs, lo, hi, centre
        self.child = child
        self.leaves, self.far_start, self.far = leaves, far_start, far
        self.state = far_state(far, centre, Q, D, M)
        self.near_runs = near_sources(lo, hi, near_start, near)   # (src_start, src)
        self.precision = np.float32 if single else np.float64
        self.q_max = np.abs(qs).max() or 1.0
        high, low, self.span = high_low(xs, self.precision)
        self.near_targets = (*high, *low)
        self.near_sources = tuple(gather(v, self.near_runs[1])
                                  for v in (*self.near_targets, (qs / self.q_max).astype(self.precision)))
        targets = hi[leaves] - lo[leaves]
        self.far_evals = int(np.dot(np.diff(far_start), targets))
        self.near_pairs = int(np.dot(np.diff(self.near_runs[0]), targets))
        n = x.shape[0]
        self.pays = (FAR_EVAL_NS * self.far_evals + NEAR_PAIR_NS * self.near_pairs
                     < TREE_MARGIN * DIRECT_PAIR_NS * 0.5 * n * (n - 1))

    def holds(self, x) -> bool:
        """Whether these are the positions x it was built at."""
        return np.array_equal(self.x, x)

    def action(self, d):
        """The all-pairs action (n, 3) on the displacement d (n, 3), in the nodes' order (N per unit of d)."""
        ds = np.ascontiguousarray(d[self.order])
        d_max = np.abs(ds).max()
        if not d_max > 0.0:
            return np.zeros_like(d) if d_max == 0.0 else np.full_like(d, np.nan)
        one = self.precision(1.0)
        near = near_action(self.leaves, self.lo, self.hi, *self.near_runs, self.near_targets, self.near_sources,
                           *np.ascontiguousarray((ds / d_max).T, dtype=self.precision), one)
        near *= self.q_max * d_max / self.span ** 3
        out = tree_action(self.xs, self.qs, ds, self.lo, self.hi, self.child, self.centre, self.leaves, self.far_start,
                          self.far, self.state, near, self.k_e)
        result = np.empty_like(out)
        result[self.order] = out
        return result
