"""Stokes drag on the spider body, F_0 = -6 pi mu r_s (v_0 - u_air) (paper, Sec. II B).

v_0 = (x_0 - x_0_old)/dt is the backward-Euler velocity of the spider node (m/s),
mu the air viscosity (Pa s), r_s the body radius (m), u_air the uniform
background air velocity (m/s); the force is in N.
"""

import numpy as np

from gossamer import ForceTerm, hookimpl


def stokes_coefficient(case) -> float:
    """6 pi mu r_s (N s/m): the spider body's Stokes drag per unit of velocity."""
    return 6.0 * np.pi * case["air"]["viscosity"] * case["spider"]["radius"]


class StokesDrag(ForceTerm):
    """Drag of a sphere at node 0; linear in x_0, Jacobian -6 pi mu r_s/dt I."""

    name = "stokes_drag"
    description = "Stokes drag on the spherical spider body, -6 pi mu r_s (v - u_air)"
    order = 31
    translation_invariant = True

    @classmethod
    def left_out(cls, scene):
        from gossamer_plugins.rft.term import drag_left_out

        return drag_left_out(scene)

    def __init__(self, scene, config=None):
        super().__init__(scene, config)
        air = scene.case["air"]
        self.coefficient = stokes_coefficient(scene.case)
        self.u_air = np.asarray(air["velocity"], dtype=float)
        self.dofs = scene.node_dofs([0])  # (1, 3)
        self._x0 = slice(int(self.dofs[0, 0]), int(self.dofs[0, 0]) + 3)  # the spider's DOFs are consecutive
        self._minus_eye = -np.eye(3)[None]

    def stencils(self):
        return [self.dofs]

    def evaluate(self, q, step, jacobian=True):
        x0 = self._x0
        v = (q[x0] - step.q_old[x0]) / step.dt - self.u_air
        F = (-self.coefficient * v)[None, :]
        J = self._minus_eye * (self.coefficient / step.dt) if jacobian else None
        return [(F, J)]


@hookimpl
def gossamer_register_forces(registry):
    registry.add_force(StokesDrag)
