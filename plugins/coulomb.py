"""Coulomb repulsion between charged nodes (paper, Eq. Coulomb_Appendix).

For every pair i < k of charged nodes, with r = x_i - x_k (m) and charges in C,
    F_i = k_e q_i q_k r/|r|^3 = -F_k   (N, like charges repel),
and dF_i/dx_i = K = k_e q_i q_k (I/|r|^3 - 3 r r^T/|r|^5), dF_i/dx_k = -K.
The paper states k_e = 9e9 N m^2/C^2 (rounded); the default here is the CODATA
value 8.9875517923e9. The spider (node 0, Q_s) takes part only when
[charge] spider_in_coulomb is true, as the paper's sum excludes i = 0.
"""

import numpy as np

from gossamer import CaseError, ForceTerm, Key, RunFailure, hookimpl
from gossamer.case import at_least, non_negative, positive


def coulomb_nodes(scene):
    """Nodes that take part: charged thread nodes, and the spider if switched in."""
    nodes = scene.charged_nodes
    if not (scene.case.has("charge") and scene.case["charge"]["spider_in_coulomb"]):
        nodes = nodes[nodes != 0]
    return nodes


class Coulomb(ForceTerm):
    """Pairwise inverse-square repulsion; one 6-DOF stencil [x_i, x_k] per pair i < k.

    With ``jacobian = "near"`` the pairs are split into a near block (positions
    along their threads within ``near_nodes``; exact Jacobian) and a far block
    (forces only): the residual stays exact and Newton becomes an inexact
    Newton method, trading a few iterations for a sparse Jacobian.
    """

    name = "coulomb"
    description = "Coulomb repulsion k_e q_i q_k r/|r|^3 between charged nodes"
    order = 40
    options = {
        "coulomb_constant": Key("float", 8.9875517923e9, "N m^2/C^2",
                                "Coulomb constant k_e (the paper rounds it to 9e9)", positive),
        "min_distance": Key("float", 0.0, "m",
                            "refuse states with two charged nodes closer than this (0: two thread radii, "
                            "where the threads would touch)", non_negative),
        "jacobian": Key("str", "auto", "-", "exact: every pair in the Jacobian; near: only pairs within "
                        "near_nodes along the threads (inexact Newton, exact residual); auto: exact up to "
                        "100 charged nodes", None, ("auto", "exact", "near")),
        "near_nodes": Key("int", 3, "-", "near Jacobian: pairs whose positions along their threads differ "
                          "by at most this many nodes", at_least(0)),
    }

    @classmethod
    def left_out(cls, scene):
        return "fewer than two charged nodes" if coulomb_nodes(scene).size < 2 else None

    def __init__(self, scene, config=None):
        super().__init__(scene, config)
        nodes = coulomb_nodes(scene)
        a, b = np.triu_indices(nodes.size, k=1)
        pair = np.stack([nodes[a], nodes[b]], axis=1)                # (n_pairs, 2) with i < k
        mode = self.config["jacobian"]
        if mode == "near" or (mode == "auto" and nodes.size > 100):
            # Position along the thread (the spider counts as position -1): near pairs first.
            along = np.where(pair == 0, -1, (pair - 1) % scene.nodes_per_thread)
            near = np.abs(along[:, 0] - along[:, 1]) <= self.config["near_nodes"]
            pair = np.concatenate([pair[near], pair[~near]])
            self.n_near = int(near.sum())
        else:
            self.n_near = len(pair)
        self.pair = pair
        self.qq = self.config["coulomb_constant"] * scene.charge[pair[:, 0]] * scene.charge[pair[:, 1]]
        self.dofs = np.concatenate([scene.node_dofs(pair[:, 0]), scene.node_dofs(pair[:, 1])], axis=1)
        self.min_distance = self.config["min_distance"] or 2.0 * scene.case["threads"]["radius"]
        x0 = scene.positions(scene.q0)
        start = np.linalg.norm(x0[pair[:, 0]] - x0[pair[:, 1]], axis=1)
        if start.size and start.min() < self.min_distance:
            raise CaseError(scene.case_source, "threads.spacing",
                            f"charged nodes start {start.min():.3g} m apart, closer than min_distance "
                            f"{self.min_distance:g} m (two thread radii by default)",
                            "space the threads further apart or set [plugins.coulomb] min_distance")

    def stencils(self):
        if self.n_near == len(self.pair):
            return [self.dofs]
        return [self.dofs[: self.n_near], self.dofs[self.n_near:]]

    def block_has_jacobian(self, index: int) -> bool:
        """The far pairs of the near Jacobian (block 1) carry forces only."""
        return index == 0

    def evaluate(self, q, step, jacobian=True):
        x = self.scene.positions(q)
        xi, xk = x[self.pair[:, 0]], x[self.pair[:, 1]]
        r = xi - xk
        dist = np.linalg.norm(r, axis=1)
        too_close = dist < self.min_distance
        if np.any(too_close):
            p = int(np.flatnonzero(too_close)[0])
            i, k = self.pair[p]
            raise RunFailure(
                f"coulomb: charged nodes {i} at {xi[p].tolist()} m and {k} at {xk[p].tolist()} m are "
                f"{dist[p]:.3g} m apart (min_distance {self.min_distance:g} m) at "
                f"t = {step.t_new:.6g} s. Fix: lower [plugins.coulomb] min_distance, or reduce dt/charges")
        inv3 = 1.0 / dist ** 3
        Fi = (self.qq * inv3)[:, None] * r
        F = np.concatenate([Fi, -Fi], axis=1)
        J = None
        m = self.n_near
        if jacobian:
            rn, inv3n = r[:m], inv3[:m]
            K = self.qq[:m, None, None] * (inv3n[:, None, None] * np.eye(3)
                                           - 3.0 * (inv3n / dist[:m] ** 2)[:, None, None] * rn[:, :, None] * rn[:, None, :])
            J = np.empty((m, 6, 6))
            J[:, :3, :3] = K
            J[:, 3:, 3:] = K
            J[:, :3, 3:] = -K
            J[:, 3:, :3] = -K
        if m == len(self.pair):
            return [(F, J)]
        return [(F[:m], J), (F[m:], None)]


@hookimpl
def gossamer_register_forces(registry):
    registry.add_force(Coulomb)
