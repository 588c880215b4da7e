"""Resistive Force Theory drag on thread nodes (paper, Eq. RFT; Gray & Hancock 1955).

    F_k = -dl_k [eta_perp v_k + (eta_par - eta_perp) t_k t_k^T v_k]          (N)

with v_k = (x_k - x_k_old)/dt - u_air (m/s), dl_k the Voronoi length (m),
eta_par = 2 pi mu/(ln(l_t/r_t) - 1/2), eta_perp = 4 pi mu/(ln(l_t/r_t) + 1/2)
(Pa s) and t_k the node tangent: the normalised sum of the unit tangents of the
edges meeting at the node (a tip has one edge). By default the spider node
also takes the RFT drag of the half edges next to it (dl_0 = n_t l_t/(2 N_t),
tangent from the mean of the first edges), so each thread is dragged over its
whole length l_t, besides the Stokes drag of the body; ``include_spider =
false`` leaves those half edges undragged (an O(1/N_t) deficit). The Jacobian is exact, including dt_k/dx of
the neighbours; with ``lagged_tangent`` the tangents come from q_old, the force
is linear in q and its (exact) Jacobian is the velocity part alone.

``evaluate`` runs the compiled kernel ``kernels.rft_forces``, one fused loop
per block.
"""

import numpy as np

from gossamer import ForceTerm, Key, hookimpl

# Compiled kernels are imported where they are used: loading the plugins then builds nothing in numba,
# so the vector width can still follow the case (gossamer.core.vector_width).


def resistance_coefficients(viscosity: float, length: float, radius: float) -> tuple[float, float]:
    """eta_par = 2 pi mu/(ln(l/a) - 1/2) and eta_perp = 4 pi mu/(ln(l/a) + 1/2) in Pa s (paper, Eq. RFT)."""
    log = np.log(length / radius)
    return float(2.0 * np.pi * viscosity / (log - 0.5)), float(4.0 * np.pi * viscosity / (log + 0.5))


def drag_left_out(scene) -> str | None:
    """Why the local drag terms (RFT, Stokes) sit out: no [air], or the slender-body term takes their place."""
    if not scene.case.has("air"):
        return "no [air] section"
    if scene.case["air"]["hydrodynamics"] == "slender_body":
        return "[air] hydrodynamics = \"slender_body\" (the slender_body term includes it)"
    return None


def drag_blocks(scene, include_spider: bool):
    """The stencil blocks of the node drag: internal nodes [x_prev, x_k, x_next], tips [x_prev, x_k], spider.

    Returns (blocks, dl, compiled): each block as (node table (n, m), slot of the loaded node, edges as
    (head slot, tail slot)); its nodes' Voronoi lengths (m); and per block the kernel's arguments (contiguous
    node table, slot, head and tail slots of the edges, dl).
    """
    tail, head = scene.edge_nodes[:, 0], scene.edge_nodes[:, 1]
    edge_in = np.full(scene.n_nodes, -1)
    edge_in[head] = np.arange(scene.n_edges)
    edge_out = np.full(scene.n_nodes, -1)
    edge_out[tail[tail != 0]] = np.flatnonzero(tail != 0)
    is_tip = np.zeros(scene.n_nodes, dtype=bool)
    is_tip[scene.tip_nodes] = True
    inner = np.flatnonzero(~is_tip & (np.arange(scene.n_nodes) > 0))
    tips = scene.tip_nodes
    blocks = [
        (np.stack([tail[edge_in[inner]], inner, head[edge_out[inner]]], axis=1), 1, [(1, 0), (2, 1)]),
        (np.stack([tail[edge_in[tips]], tips], axis=1), 1, [(1, 0)]),
    ]
    if include_spider:
        first = head[tail == 0]
        blocks.append((np.concatenate(([0], first))[None, :], 0, [(j + 1, 0) for j in range(first.size)]))
    dl = [scene.voronoi_length[nodes[:, slot]] for nodes, slot, _ in blocks]
    compiled = [(np.ascontiguousarray(nodes, dtype=np.int64), slot,
                 np.array([h for h, _ in edges], dtype=np.int64),
                 np.array([t for _, t in edges], dtype=np.int64), np.ascontiguousarray(d, dtype=float))
                for (nodes, slot, edges), d in zip(blocks, dl)]
    return blocks, dl, compiled


class RFTDrag(ForceTerm):
    """Anisotropic drag; blocks: internal nodes [x_prev, x_k, x_next], tips [x_prev, x_k], spider."""

    name = "rft_drag"
    description = "Resistive Force Theory drag on the threads (Gray & Hancock)"
    order = 30
    translation_invariant = True
    options = {
        "lagged_tangent": Key("bool", False, "-", "node tangents from the previous step (explicit in t_k)"),
        "include_spider": Key("bool", True, "-", "RFT on the half edges at the spider (node 0, mean first-edge tangent)"),
    }

    @classmethod
    def left_out(cls, scene):
        return drag_left_out(scene)

    def __init__(self, scene, config=None):
        super().__init__(scene, config)
        air, th = scene.case["air"], scene.case["threads"]
        self.eta_par, self.eta_perp = resistance_coefficients(air["viscosity"], th["length"], th["radius"])
        self.u_air = np.asarray(air["velocity"], dtype=float)
        self._u_air = self.u_air.reshape(1, 3)
        self.blocks, self.dl, self._compiled = drag_blocks(scene, self.config["include_spider"])

    def stencils(self):
        return [self.scene.node_dofs(nodes).reshape(len(nodes), -1) for nodes, _, _ in self.blocks]

    @staticmethod
    def tangent(X, edges, jacobian):
        """Node tangent t = s/|s|, s = sum of unit edge tangents, and dt/dX (n, 3, m, 3), in numpy.

        For plugins that need the tangents of the drag (the compiled kernel computes them inline).
        """
        h, tl = np.array(edges).T
        e = X[:, h] - X[:, tl]                                   # (n, n_e, 3)
        le = np.linalg.norm(e, axis=2)
        te = e / le[..., None]
        s = te.sum(axis=1)
        ls = np.linalg.norm(s, axis=1)
        t = s / ls[:, None]
        if not jacobian:
            return t, None
        eye = np.eye(3)
        A = (eye - te[..., :, None] * te[..., None, :]) / le[..., None, None]     # dte/de
        P = (eye - t[:, :, None] * t[:, None, :]) / ls[:, None, None]           # dt/ds
        G = np.zeros((len(edges), X.shape[1]))                                    # de/dX incidence
        G[np.arange(len(edges)), h] += 1.0
        G[np.arange(len(edges)), tl] -= 1.0
        return t, np.einsum("nab,njbc,js->nasc", P, A, G)

    def evaluate(self, q, step, jacobian=True):
        from gossamer_plugins.rft import kernels as rk

        x = np.ascontiguousarray(self.scene.positions(q))
        x_old = np.ascontiguousarray(self.scene.positions(step.q_old))
        lagged = self.config["lagged_tangent"]
        d_eta = self.eta_par - self.eta_perp
        out = []
        for nodes, c, heads, tails, dl in self._compiled:
            F, J = rk.rft_forces(x, x_old, x_old if lagged else x, nodes, c, heads, tails, dl, float(step.dt),
                                 self._u_air, self.eta_perp, d_eta, not lagged, jacobian)
            out.append((F, J if jacobian else None))
        return out


@hookimpl
def gossamer_register_forces(registry):
    registry.add_force(RFTDrag)
