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


@pytest.mark.parametrize("state, slope", [("straight", 0.06), ("bent", 0.06), ("twisted", 0.45)])
def test_the_rods_jacobian_at_carried_frames_errs_in_proportion_to_the_frames_lag(state, slope):
    """What a Newton iterate sees: frames committed at q_old, the Jacobian of the frames held fixed.

    The stretching block has no frames and stays exact; the bending and twisting block errs by about
    0.04 (straight, bent) and 0.30 (twisted) times |q - q_old| per edge length (measured at 1 % and 3 % of
    an edge); the bounds are 1.5 times that. For the threads' string-like states this leaves Newton
    quadratic down to the residual's round-off floor (docs/engine.md, 'Newton solve').
    """
    from gossamer.testing import StepContext, check_blocks, perturbed_states, scene_for
    from gossamer_plugins.rod.term import ElasticRod

    scene = scene_for(CASE)
    dl = scene.reference_length / scene.nodes_per_thread
    for lag in (0.01, 0.03):
        q = perturbed_states(scene, state, seed=0)
        q_old = q - lag * dl * np.random.default_rng(1).standard_normal(q.size)
        stretch, bend = check_blocks(ElasticRod(scene, {}), q, StepContext(0.0, 1e-3, q_old, np.zeros_like(q)),
                                     frames="carried")
        assert stretch.fd_error < 1e-9 and stretch.taylor_rate > 1.95
        assert bend.fd_error < slope * lag, (lag, bend.fd_error)
        assert bend.fd_error > 0.1 * slope * lag    # the lag shows: the frames are really carried


@pytest.mark.parametrize("config", [{"twist": False}, {"bending": False}, {"twist": False, "bending": False}],
                         ids=["no_twist", "no_bending", "springs"])
def test_the_rod_without_twist_or_bending_keeps_an_exact_jacobian(config):
    from gossamer_plugins.rod.term import ElasticRod

    assert check_term(ElasticRod, CASE, config=config)


def test_gravity_has_no_jacobian_and_the_checker_holds_it_to_that():
    from gossamer_plugins.gravity import Gravity

    reports = check_term(Gravity, CASE)
    assert all(r.fd_error == 0.0 for _, r in reports)
