"""Discrete Elastic Rods: stretching of every edge, bending and twisting at internal thread nodes.

Energies (Bergou et al. 2008/2010; paper, Sec. II B): stretching
E_s = 1/2 EA dl (|e|/dl - 1)^2, bending E_b = 1/2 EI/l_k |kappa - kappa_bar|^2,
twisting E_t = 1/2 GJ/l_k (theta^k - theta^{k-1} + m_ref)^2, with EA = Y pi r^2,
EI = Y pi r^4/4, GJ = G pi r^4/2. Reference frames follow the edges by
time-parallel transport and are committed when a step is accepted; the
force is the exact gradient of the energy with frames carried that way
(the transport correction of ``kernels.bend_twist_forces``), so at a state whose frames are
adapted the Hessian is its exact derivative. The junction at the spider
carries no bending or twisting (paper, Sec. II B).

``evaluate`` and ``frames`` run the compiled kernels of ``kernels``.
"""

import numpy as np

from gossamer import ForceTerm, Key, hookimpl

# Compiled kernels are imported where they are used: loading the plugins then builds nothing in numba,
# so the vector width can still follow the case (gossamer.core.vector_width).


class ElasticRod(ForceTerm):
    """Stretch (6-DOF edge stencils) and bend + twist (11-DOF stencils) of all threads."""

    name = "elastic_rod"
    description = "DER stretching, bending and twisting of the threads (Bergou 2010)"
    order = 10
    translation_invariant = True
    options = {
        "twist": Key("bool", True, "-", "include twisting; false holds all twist angles at zero"),
        "bending": Key("bool", True, "-", "include bending (false: a chain of springs)"),
    }

    def __init__(self, scene, config=None):
        super().__init__(scene, config)
        th = scene.case["threads"]
        r = th["radius"]
        shear = th["shear_modulus"] or th["youngs_modulus"] / (2.0 * (1.0 + th["poisson_ratio"]))
        self.EA = th["youngs_modulus"] * np.pi * r ** 2
        self.EI = th["youngs_modulus"] * np.pi * r ** 4 / 4.0
        self.GJ = shear * np.pi * r ** 4 / 2.0
        self.rest = np.ascontiguousarray(scene.rest_length, dtype=float)
        edges = scene.edge_nodes
        self.edge_nodes = np.ascontiguousarray(edges, dtype=np.int64)
        self.stretch_dofs = np.concatenate([scene.node_dofs(edges[:, 0]), scene.node_dofs(edges[:, 1])], axis=1)

        nodes, pair = scene.bend_nodes, scene.bend_edges
        self.e_idx, self.f_idx = np.ascontiguousarray(pair[:, 0]), np.ascontiguousarray(pair[:, 1])
        self.bend_dofs = np.concatenate([
            scene.node_dofs(nodes[:, 0]), scene.twist_dofs(pair[:, 0])[:, None],
            scene.node_dofs(nodes[:, 1]), scene.twist_dofs(pair[:, 1])[:, None],
            scene.node_dofs(nodes[:, 2])], axis=1)
        self.bend_nodes = np.ascontiguousarray(nodes)
        self.twist_bar = np.zeros(len(nodes))
        self.l_k = 0.5 * (self.rest[self.e_idx] + self.rest[self.f_idx])
        self.kappa_bar = np.zeros((len(nodes), 2))
        if not self.config["twist"]:
            scene.fixed[scene.twist_dofs(np.arange(scene.n_edges))] = True

        tangent = self.tangents(scene.q0)
        self.a1 = initial_frames(scene, tangent)
        self.tangent = tangent
        self.ref_twist = np.zeros(len(nodes))
        self._trial = None

    def tangents(self, q):
        x = self.scene.positions(q)
        e = x[self.scene.edge_nodes[:, 1]] - x[self.scene.edge_nodes[:, 0]]
        return e / np.linalg.norm(e, axis=1, keepdims=True)

    def frames(self, q):
        """Reference frames transported in time to q, material frames and reference twist (compiled)."""
        from gossamer_plugins.rod import kernels as dc

        return dc.rod_frames(np.ascontiguousarray(self.scene.positions(q)), np.ascontiguousarray(self.scene.thetas(q)),
                             self.edge_nodes, self.a1, self.tangent, self.e_idx, self.f_idx, self.ref_twist)

    def stencils(self):
        return [self.stretch_dofs, self.bend_dofs]

    def evaluate(self, q, step, jacobian=True):
        from gossamer_plugins.rod import kernels as dc

        x = np.ascontiguousarray(self.scene.positions(q))
        theta = np.ascontiguousarray(self.scene.thetas(q))
        t, a1, m1, m2, ref_twist = dc.rod_frames(x, theta, self.edge_nodes, self.a1, self.tangent,
                                                 self.e_idx, self.f_idx, self.ref_twist)
        self._trial = (q, t, a1, ref_twist)
        F_s, J_s = dc.stretch_forces(x, self.edge_nodes, self.rest, self.EA, jacobian)
        F_b, J_b = dc.bend_twist_forces(x, theta, self.bend_nodes, self.e_idx, self.f_idx, m1, m2, ref_twist,
                                        self.tangent, self.kappa_bar, self.twist_bar, self.l_k, self.EI, self.GJ,
                                        self.config["bending"], self.config["twist"], jacobian)
        return [(F_s, J_s if jacobian else None), (F_b, J_b if jacobian else None)]

    def accept_step(self, q_new, step):
        t, a1, _, _, ref_twist = self.frames(q_new)
        self.tangent, self.a1, self.ref_twist = t, a1, ref_twist

    def state(self):
        return {"tangent": self.tangent, "a1": self.a1, "ref_twist": self.ref_twist}

    def restore(self, saved):
        self.tangent, self.a1, self.ref_twist = saved["tangent"], saved["a1"], saved["ref_twist"]


def initial_frames(scene, tangent):
    """Reference directors a1 with zero reference twist: space-parallel transport along each thread."""
    from gossamer_plugins.rod import kernels as dc

    first = np.arange(scene.n_threads) * scene.nodes_per_thread
    return dc.initial_directors(np.ascontiguousarray(tangent, dtype=float), first, scene.nodes_per_thread)


@hookimpl
def gossamer_register_forces(registry):
    registry.add_force(ElasticRod)
