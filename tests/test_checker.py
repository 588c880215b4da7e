"""The public Jacobian checker (gossamer.testing.check_term) catches wrong Jacobians of every kind.

Each wrong term below differs from a right one in its Jacobian only: a made-up Jacobian of a constant
force (whose true derivative is zero, the blind spot of a purely relative test), the lift in a uniform
field with 1e3 added to its (zero) derivative, and a Jacobian 1 % off. The right ones pass.
"""

from __future__ import annotations

import numpy as np
import pytest

from gossamer import ForceTerm
from gossamer.testing import check_term
from gossamer_plugins.electrostatic_lift import ElectrostaticLift

CASE = {"threads": {"count": 2, "nodes": 6, "length": 0.05}, "charge": {"total": 2e-9, "distribution": "uniform"},
        "field": {"model": "uniform", "E0": 1e4}}


class ConstantPull(ForceTerm):
    """1 uN along x on every thread node; ``declared`` is the Jacobian it claims (N/m, times I)."""

    name = "constant_pull"
    automatic = False
    declared = 0.0

    def __init__(self, scene, config=None):
        super().__init__(scene, config)
        self.dofs = scene.node_dofs(np.arange(1, scene.n_nodes))

    def stencils(self):
        return [self.dofs]

    def evaluate(self, q, step, jacobian=True):
        n = len(self.dofs)
        F = np.tile([1e-6, 0.0, 0.0], (n, 1))
        return [(F, np.broadcast_to(self.declared * np.eye(3), (n, 3, 3)).copy() if jacobian else None)]


class MadeUpJacobian(ConstantPull):
    name = "made_up_jacobian"
    declared = 1e3


class LiftWithExtra(ElectrostaticLift):
    """The lift in a uniform field (dE/dz = 0) with 1e3 N/m added to its Jacobian."""

    name = "lift_with_extra"

    def evaluate(self, q, step, jacobian=True):
        (F, J), = super().evaluate(q, step, jacobian)
        return [(F, J + 1e3 if J is not None else None)]


class Cubic(ForceTerm):
    """F_z = -k z^3 (k = 1e3 N/m^3) on every thread node; ``factor`` scales its Jacobian -3 k z^2."""

    name = "cubic"
    automatic = False
    factor = 1.0

    def __init__(self, scene, config=None):
        super().__init__(scene, config)
        self.z = scene.node_dofs(np.arange(1, scene.n_nodes))[:, 2]

    def stencils(self):
        return [self.z[:, None]]

    def evaluate(self, q, step, jacobian=True):
        z = q[self.z]
        return [((-1e3 * z ** 3)[:, None], (self.factor * -3e3 * z ** 2)[:, None, None] if jacobian else None)]


class CubicOnePercentOff(Cubic):
    name = "cubic_one_percent_off"
    factor = 1.01


@pytest.mark.parametrize("right", [ConstantPull, ElectrostaticLift, Cubic])
def test_right_jacobians_pass(right):
    assert check_term(right, CASE)


@pytest.mark.parametrize("wrong, name", [(MadeUpJacobian, "made_up_jacobian"), (LiftWithExtra, "lift_with_extra"),
                                         (CubicOnePercentOff, "cubic_one_percent_off")])
def test_wrong_jacobians_fail_naming_the_term_the_block_and_the_state(wrong, name):
    with pytest.raises(AssertionError) as error:
        check_term(wrong, CASE)
    message = str(error.value)
    assert message.startswith(f"force term '{name}' fails the Jacobian check")
    assert "straight: block 0 FD error" in message and "bent: block 0" in message and "twisted: block 0" in message
