"""Weight of the spider and the threads, W = -m g e_z (paper, Eqs. 1-2)."""

import numpy as np

from gossamer import ForceTerm, hookimpl


class Gravity(ForceTerm):
    """Lumped weight on every node: -m_i g along z; constant, so no Jacobian."""

    name = "gravity"
    description = "weight of spider and thread nodes, -m g e_z"
    has_jacobian = False
    order = 0
    translation_invariant = True

    @classmethod
    def left_out(cls, scene):
        return "g = 0" if scene.case["gravity"]["g"] == 0.0 else None

    def __init__(self, scene, config=None):
        super().__init__(scene, config)
        self.z_dofs = scene.node_dofs(np.arange(scene.n_nodes))[:, 2]
        self.weight = -scene.mass[self.z_dofs] * scene.case["gravity"]["g"]

    def stencils(self):
        return [self.z_dofs[:, None]]

    def evaluate(self, q, step, jacobian=True):
        return [(self.weight[:, None], None)]


@hookimpl
def gossamer_register_forces(registry):
    registry.add_force(Gravity)
