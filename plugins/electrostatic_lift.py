"""Electrostatic lift F_l,k = (0, 0, q_k E(z_k)) on every charged node (paper, Eq. lift).

q_k in C (the spider's q_0 = Q_s included), E(z) in V/m from the scene's field
model evaluated at the new heights z_k (m), so the force is in N. The
Jacobian is dF_z/dz = q_k dE/dz (N/m).
"""

import numpy as np

from gossamer import ForceTerm, hookimpl


class ElectrostaticLift(ForceTerm):
    """q_k E(z_k) along z; one width-1 stencil (the z DOF) per charged node."""

    name = "electrostatic_lift"
    description = "electrostatic lift q E(z) e_z on charged nodes (spider included)"
    order = 41
    # E(z) depends on height; the terminal solve replaces the field by its uniform far field.
    translation_invariant = True

    @classmethod
    def left_out(cls, scene):
        if scene.field_model is None:
            return "no [field] section"
        if not np.any(scene.charge != 0.0):
            return "no charged node"
        return None

    def __init__(self, scene, config=None):
        super().__init__(scene, config)
        self.nodes = scene.charged_nodes
        self.charge = scene.charge[self.nodes]
        self.z_dofs = scene.node_dofs(self.nodes)[:, 2]
        self.field = scene.field_model

    def stencils(self):
        return [self.z_dofs[:, None]]

    def evaluate(self, q, step, jacobian=True):
        E, dEdz = self.field.value(q[self.z_dofs])
        F = (self.charge * E)[:, None]
        J = (self.charge * dEdz)[:, None, None] if jacobian else None
        return [(F, J)]


@hookimpl
def gossamer_register_forces(registry):
    registry.add_force(ElectrostaticLift)
