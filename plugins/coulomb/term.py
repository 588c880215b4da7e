"""Coulomb repulsion between charged nodes (paper, Eq. Coulomb_Appendix).

For every pair i < k of charged nodes, with r = x_i - x_k (m) and charges in C,
    F_i = k_e q_i q_k r/|r|^3 = -F_k   (N, like charges repel),
and dF_i/dx_i = K = k_e q_i q_k (I/|r|^3 - 3 r r^T/|r|^5), dF_i/dx_k = -K.
The paper states k_e = 9e9 N m^2/C^2 (rounded); the default here is the CODATA
value 8.9875517923e9. The spider (node 0, Q_s) takes part only when
[charge] spider_in_coulomb is true, as the paper's sum excludes i = 0.
"""

import numpy as np

from gossamer import CaseError, Key, MatrixFreeTerm, RunFailure, hookimpl
from gossamer.core.case import at_least, in_range, non_negative, positive
from gossamer.core.constants import COULOMB_CONSTANT
from gossamer.core.vector_width import refined_inverse_distance

# Compiled kernels are imported where they are used: loading the plugins then builds nothing in numba,
# so the vector width can still follow the case (gossamer.core.vector_width).

# 'auto' keeps every pair in the Jacobian up to this many charged nodes, and this many on one thread:
# the pairs along a thread fill its band in the LU (benchmarks/thresholds.md).
EXACT_UP_TO = 100
EXACT_PER_THREAD = 25
# Callers of jacobian_action that accept this relative error or more get the single-precision pass.
SINGLE_RTOL = 1e-6
# far_action = "auto" tries the tree from this many charged nodes (below, the direct pass is cheaper).
TREE_FROM = 2_000
# The tree serves callers that accept this relative error or more: GMRES at its default ksp_rtol of 1e-4
# asks for a tenth of it. The tree's action errs by about 1e-4 at theta 0.6 on a hundred threads, GMRES's own
# tolerance, which it then reaches about (docs/engine.md); a tighter ksp_rtol gets the direct pass.
TREE_RTOL = 1e-5


def coulomb_nodes(scene):
    """Nodes that take part: charged thread nodes, and the spider if switched in."""
    nodes = scene.charged_nodes
    if not (scene.case.has("charge") and scene.case["charge"]["spider_in_coulomb"]):
        nodes = nodes[nodes != 0]
    return nodes


class Coulomb(MatrixFreeTerm):
    """Pairwise inverse-square repulsion between charged nodes.

    ``jacobian`` chooses how the all-pairs coupling enters Newton's method:
    - ``exact``: one 6-DOF stencil [x_i, x_k] per pair with its exact local
      Jacobian (dense coupling; for few charged nodes);
    - ``matrix_free``: the near pairs (positions along the threads within
      ``near_nodes`` on one thread, ``near_across`` between threads, and
      every pair between threads among their first ``spider_layers``
      positions) as exact pair stencils, the far pairs as one force per node from a compiled
      all-pairs kernel (every pair once, less the near ones), and their
      Jacobian applied matrix-free: Newton-Krylov
      with the exact Jacobian, the sparse part as preconditioner;
    - ``near``: as matrix_free but the far pairs leave the Jacobian
      altogether (inexact Newton, exact residual);
    - ``auto``: exact up to 100 charged nodes with at most 25 on one thread,
      matrix_free otherwise.
    """

    name = "coulomb"
    # The far pairs' Jacobian is the Hessian of the Coulomb energy; the tree's action (far_action) is so to
    # its error only, which a transpose-using SNES type then sees as well.
    action_symmetric = True
    description = "Coulomb repulsion k_e q_i q_k r/|r|^3 between charged nodes"
    order = 40
    translation_invariant = True
    options = {
        "coulomb_constant": Key("float", COULOMB_CONSTANT, "N m^2/C^2",
                                "Coulomb constant k_e (the paper rounds it to 9e9)", positive),
        "min_distance": Key("float", 0.0, "m",
                            "refuse states with two charged nodes closer than this (0: two thread radii, "
                            "where the threads would touch)", non_negative),
        "jacobian": Key("str", "auto", "-", "exact: every pair in the sparse Jacobian; matrix_free: near "
                        "pairs in it, far pairs applied matrix-free (Newton-Krylov); near: far pairs left "
                        "out of the Jacobian (inexact Newton); auto: exact up to 100 charged nodes with at "
                        "most 25 on one thread, else matrix_free", None, ("auto", "exact", "matrix_free", "near")),
        "near_nodes": Key("int", 1, "-", "near block: pairs on one thread whose positions along it differ "
                          "by at most this many nodes", at_least(0)),
        "near_across": Key("int", 0, "-", "near block: pairs on two neighbouring threads whose positions "
                           "along them differ by at most this many nodes (-1: none)", at_least(-1)),
        "near_threads": Key("int", 2, "-", "near block: each thread's this many nearest threads (start "
                            "layout) are its neighbours", at_least(0)),
        "spider_layers": Key("int", 2, "-", "near block: every pair on two threads whose positions along "
                             "them are both below this (the crowd at the spider, where all threads meet); "
                             "these pairs stay in the lean preconditioner", at_least(0)),
        "far_action": Key("str", "auto", "-", "the far pairs' Jacobian action for GMRES: direct (every pair, "
                          "single precision); tree (a Barnes-Hut tree to second order); auto: the tree from "
                          "2,000 charged nodes where its counted work is below the direct pass's, else direct",
                          None, ("auto", "direct", "tree")),
        "tree_theta": Key("float", 0.6, "-", "tree: a cell of radius rho is taken whole from distances above "
                          "(rho + rho_target)/theta; the error grows as theta^3 (at most 0.9: towards 1 the "
                          "series stops converging)", in_range(0.05, 0.9)),
        "tree_leaf": Key("int", 16, "-", "tree: nodes per leaf at most", at_least(2)),
    }

    @classmethod
    def left_out(cls, scene):
        return "fewer than two charged nodes" if coulomb_nodes(scene).size < 2 else None

    def __init__(self, scene, config=None):
        from gossamer_plugins.coulomb.near import along_threads, near_pairs, neighbour_threads

        super().__init__(scene, config)
        self.nodes = nodes = coulomb_nodes(scene)
        self.k_e = self.config["coulomb_constant"]
        self.charge = scene.charge[nodes].astype(float)
        self.thread = scene.node_thread[nodes].astype(np.int64)
        self.along = along_threads(scene, nodes).astype(np.int64)
        self.adjacent = neighbour_threads(scene, self.config["near_threads"])
        mode = self.config["jacobian"]
        if mode == "auto":
            on_threads = self.thread[self.thread >= 0]
            per_thread = np.bincount(on_threads).max() if on_threads.size else 0
            mode = "exact" if nodes.size <= EXACT_UP_TO and per_thread <= EXACT_PER_THREAD else "matrix_free"
        self.mode = mode
        self.has_action = mode == "matrix_free"
        if mode == "exact":
            local = np.stack(np.triu_indices(nodes.size, k=1), axis=1)
            self.near_same = self.near_across = nodes.size  # every pair is in the pair block
            self.spider_layers = 0
        else:
            self.near_same, self.near_across = self.config["near_nodes"], self.config["near_across"]
            self.spider_layers = self.config["spider_layers"]
            local = near_pairs(self.thread, self.along, self.near_same, self.near_across, self.adjacent,
                               self.spider_layers)
        self.local_pair = np.ascontiguousarray(local, dtype=np.int64)
        self.pair_a, self.pair_b = self.local_pair[:, 0].copy(), self.local_pair[:, 1].copy()
        self.pair = nodes[local]                                      # (n_pairs, 2) global nodes
        self.n_near = len(local)
        self.qq = self.k_e * self.charge[local[:, 0]] * self.charge[local[:, 1]]
        self.dofs = np.concatenate([scene.node_dofs(self.pair[:, 0]), scene.node_dofs(self.pair[:, 1])], axis=1)
        self.node_stencils = scene.node_dofs(nodes)
        self.min_distance = self.config["min_distance"] or 2.0 * scene.case["threads"]["radius"]
        self.refine = refined_inverse_distance()
        self.tree = None  # the far action's tree at the last positions (far_action "tree" or "auto")
        x0 = scene.positions(scene.q0)[nodes]
        d, _, _ = self.closest_pair(x0)
        if d < self.min_distance:
            raise CaseError(scene.case_source, "threads.spacing",
                            f"charged nodes start {d:.3g} m apart, closer than min_distance "
                            f"{self.min_distance:g} m (two thread radii by default)",
                            "space the threads further apart or set [plugins.coulomb] min_distance")

    @property
    def split(self) -> bool:
        """Whether the far pairs form a second, per-node block."""
        return self.mode != "exact"

    def closest_pair(self, x):
        """(distance, i, k) of the closest charged pair, nodes global; x holds the charged nodes.

        Each node's nearest other node from a kd-tree (scipy's cKDTree): O(n log n), where a scan of all
        pairs is O(n^2).
        """
        from scipy.spatial import cKDTree

        distance, index = cKDTree(x).query(x, k=2)
        i = int(np.argmin(distance[:, 1]))
        k = int(index[i, 1]) if index[i, 1] != i else int(index[i, 0])  # coincident nodes tie at distance 0
        return float(distance[i, 1]), self.nodes[i], self.nodes[k]

    def stencils(self):
        return [self.dofs, self.node_stencils] if self.split else [self.dofs]

    def block_has_jacobian(self, index: int) -> bool:
        """The far pairs (block 1) carry forces only; matrix_free applies their Jacobian."""
        return index == 0

    def lean_dropped(self, index: int):
        """matrix_free: the near pairs between two threads leave the lean preconditioner, but for the spider's crowd.

        Without them the LU factors of the threads stay apart (no fill across
        the layers: several times fewer factor entries), while GMRES needs a
        few more iterations. The pairs among the first ``spider_layers``
        positions of all threads stay: every thread starts at the spider, so
        there the threads crowd at any time, and the repulsion between them is
        the coupling GMRES misses most (benchmarks/thresholds.md).
        """
        if index != 0 or not self.has_action:
            return None
        from gossamer_plugins.coulomb.near import in_spider_crowd

        a, b = self.thread[self.pair_a], self.thread[self.pair_b]
        crowd = in_spider_crowd(a, self.along[self.pair_a], b, self.along[self.pair_b], self.spider_layers)
        return (a >= 0) & (b >= 0) & (a != b) & ~crowd

    def refuse(self, x, d, i, k, step):
        raise RunFailure(
            f"coulomb: charged nodes {i} at {x[i].tolist()} m and {k} at {x[k].tolist()} m are "
            f"{d:.3g} m apart (min_distance {self.min_distance:g} m) at "
            f"t = {step.t_new:.6g} s. Fix: lower [plugins.coulomb] min_distance, or reduce dt/charges")

    def evaluate(self, q, step, jacobian=True):
        from gossamer_plugins.coulomb.direct import all_pairs_forces
        from gossamer_plugins.coulomb.near import pair_forces

        x_all = self.scene.positions(q)
        x = np.ascontiguousarray(x_all[self.nodes])
        F, J, d, p = pair_forces(x, self.pair_a, self.pair_b, self.qq, jacobian)
        if d < self.min_distance:
            self.refuse(x_all, d, *self.pair[p], step)
        J = J if jacobian else None
        if not self.split:
            return [(F, J)]
        total, close = all_pairs_forces(*np.ascontiguousarray(x.T), self.charge, self.k_e, self.min_distance ** 2,
                                        self.refine)
        if close:  # a far pair (the near ones passed): find it
            d, i, k = self.closest_pair(x)
            if d < self.min_distance:
                self.refuse(x_all, d, i, k, step)
        return [(F, J), (total - self.node_sums(F), None)]

    def node_sums(self, F):
        """Per charged node (n, 3), the sum of the pair forces F (n_pairs, 6) acting on it."""
        n = self.nodes.size
        return np.stack([np.bincount(self.pair_a, F[:, u], n) + np.bincount(self.pair_b, F[:, 3 + u], n)
                         for u in range(3)], axis=1)

    def jacobian_action(self, q, step, dq, rtol=0.0):
        """(dF/dq) dq of the far pairs (block 1), per charged node (N per unit of dq); block 0 is in COO.

        Every pair once, less the near pairs (their share is ~eps of the
        near coupling, far below the Krylov tolerance). With ``rtol`` of at
        least SINGLE_RTOL the all-pairs pass runs in single precision
        (:func:`single_precision_action`); with at least TREE_RTOL on the tree of
        :mod:`gossamer_plugins.coulomb.tree` (``far_action``: always with "tree", where its cost rule says it pays
        with "auto").
        """
        from gossamer_plugins.coulomb.direct import all_pairs_action, single_precision_action
        from gossamer_plugins.coulomb.near import pair_action

        x = self.scene.positions(q)[self.nodes]
        d = dq[self.node_stencils]
        tree = self.tree_at(x) if rtol >= TREE_RTOL else None
        if tree is not None and (tree.pays or self.config["far_action"] == "tree"):
            total = tree.action(d)
        elif rtol >= SINGLE_RTOL:
            total = single_precision_action(x, self.charge, self.k_e, d)
        else:
            zero = np.zeros(x.shape[0])
            total = all_pairs_action(*np.ascontiguousarray(x.T), zero, zero, zero, self.charge, self.k_e,
                                     *np.ascontiguousarray(d.T), 1.0)
        return [None, total - pair_action(np.ascontiguousarray(x), self.pair_a, self.pair_b, self.qq,
                                          np.ascontiguousarray(d))]

    def method_note(self):
        """How GMRES gets the far pairs' action (matrix_free only)."""
        if not self.has_action:
            return None
        tree = f"a Barnes-Hut tree (theta {self.config['tree_theta']:g}, leaves of {self.config['tree_leaf']})"
        if not self.tree_tried:
            return "far pairs' action for GMRES: every pair (single precision)"
        if self.config["far_action"] == "tree":
            return f"far pairs' action for GMRES: {tree}"
        return f"far pairs' action for GMRES: {tree} where its counted work is below the direct pass's"

    @property
    def tree_tried(self) -> bool:
        """Whether the far action tries the tree: far_action "tree", or "auto" from TREE_FROM charged nodes.

        Below TREE_FROM the direct pass takes a fraction of a millisecond.
        """
        choice = self.config["far_action"]
        return choice == "tree" or (choice == "auto" and self.nodes.size >= TREE_FROM)

    def tree_at(self, x):
        """The far action's tree at positions x (built when they changed); None unless :attr:`tree_tried`."""
        if not self.tree_tried:
            return None
        if self.tree is None or not self.tree.holds(x):
            from gossamer_plugins.coulomb.tree import TreeLinearisation

            self.tree = TreeLinearisation(x, self.charge, self.k_e, self.config["tree_theta"],
                                          self.config["tree_leaf"])
        return self.tree

    def ring_rows(self, q, frames, relative, row_thread):
        """The far pairs' dF/dx on the marked threads' rows in thread frames (:func:`ring_far_rows`)."""
        if not self.has_action:
            return None
        from gossamer_plugins.coulomb.direct import ring_far_rows

        n_per = self.scene.nodes_per_thread
        out = np.zeros((frames.shape[0], 3 * n_per, 3 * n_per))
        x = np.ascontiguousarray(self.scene.positions(q)[self.nodes])
        return ring_far_rows(x, self.charge, self.thread, self.along, self.near_same, self.near_across,
                             self.adjacent, self.spider_layers, self.k_e, row_thread, frames, relative, out)


@hookimpl
def gossamer_register_forces(registry):
    registry.add_force(Coulomb)
