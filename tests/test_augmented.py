"""gossamer.solve.augmented: solves with a term's inner unknowns beside the displacements, against a dense solve.

The dense operator is the assembled Jacobian plus the matrix-free actions (each an inner solve to 1e-12)
column by column; the augmented solve runs GMRES to 1e-10 on the displacements and the slender-body
mobility's unknowns together, with Coulomb's far pairs (matrix-free, no system of their own) applied
directly. Measured: 2.3e-13 (all free rows) and 3.5e-11 (position rows) apart, relative, in 13 products: GMRES
meets 1e-10 on the residual, and the solution errs by at most that times the system's conditioning; the bound
is GMRES's own 1e-10.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.sparse.linalg import splu

from gossamer import case_from_dict
from gossamer.testing import perturbed_states, step_context


def two_threads():
    """Two uniformly charged threads of 8 nodes with slender-body drag, Coulomb's far pairs matrix-free."""
    from gossamer.drivers.simulation import Simulation

    raw = {"threads": {"count": 2, "nodes": 8, "length": 0.5, "spacing": 5e-3},
           "charge": {"total": 2.5e-9, "distribution": "uniform"},
           "air": {"hydrodynamics": "slender_body"}, "plugins": {"coulomb": {"jacobian": "matrix_free"}},
           "output": {"vtk": False, "progress": 0.0}}
    return Simulation(case_from_dict(raw), None, echo=False)


@pytest.mark.parametrize("rows", ["all", "positions"])
def test_the_augmented_solve_is_the_solve_with_the_whole_jacobian(rows):
    from gossamer.solve.augmented import AugmentedSolve

    sim = two_threads()
    asm, scene = sim.assembler, sim.scene
    assert sorted(t.name for t in asm.action_terms) == ["coulomb", "slender_body"]
    q = perturbed_states(scene, "bent", seed=1)
    step = step_context(scene, q)
    _, values = asm.residual_and_jacobian(q, step)
    keep = np.arange(asm.n_free) if rows == "all" else np.flatnonzero(scene.position_dof[asm.free])
    sparse = asm.jacobian_matrix(values)[keep][:, keep].tocsc()
    action = np.stack([asm.jacobian_action(q, step, e) for e in np.eye(asm.n_free)[:, :]], axis=1)
    dense = sparse.toarray() + action[np.ix_(keep, keep)]
    b = np.random.default_rng(4).standard_normal(keep.size)
    exact = np.linalg.solve(dense, b)

    systems = asm.action_systems(q, step)
    assert [system is None for _, system in systems] == [t.name == "coulomb" for t, _ in systems]
    solve = AugmentedSolve(asm, q, step, systems, lambda x: sparse @ x, splu(sparse).solve, keep)
    du, miss = solve.solve(b, rtol=1e-10)
    assert miss == 0.0
    assert np.linalg.norm(du - exact) / np.linalg.norm(exact) < 1e-10
    assert 0 < solve.products <= 32


def test_the_change_between_two_steps_applies_only_the_terms_that_damp():
    """AugmentedSolve.change (the stability check's damping on the augmented space) against the difference of
    the two steps' whole augmented products: Coulomb's action, which does not depend on dt, is left out and
    cancels there; the slender-body system's action and constraint enter at both steps. Measured: 2.9e-16
    apart, relative (the cancellation's rounding)."""
    from gossamer.solve.augmented import AugmentedSolve

    sim = two_threads()
    asm, scene = sim.assembler, sim.scene
    q = perturbed_states(scene, "bent", seed=2)
    first, second = step_context(scene, q, dt=1e-3), step_context(scene, q, dt=5e-4)
    rows = np.arange(asm.n_free)
    sparse = {id(step): asm.jacobian_matrix(asm.residual_and_jacobian(q, step)[1]) for step in (first, second)}
    at = [AugmentedSolve(asm, q, step, asm.action_systems(q, step), lambda x, m=sparse[id(step)]: m @ x, None, rows)
          for step in (first, second)]
    u = np.random.default_rng(5).standard_normal(at[0].size)
    whole = at[1].matvec(u) - at[0].matvec(u)
    change = at[0].change(at[1], u, lambda x: (sparse[id(second)] - sparse[id(first)]) @ x)
    assert np.linalg.norm(whole) > 0
    assert np.linalg.norm(change - whole) / np.linalg.norm(whole) < 3e-15


def test_a_failure_inside_newtons_augmented_solve_fails_the_solve_and_keeps_its_cause(monkeypatch):
    """A RunFailure raised by a system inside Newton's linear solve (AugmentedKSP) is not lost in PETSc: the
    solve stops unconverged with that failure as its error (the step is then rejected, as for a failed
    evaluation), and the next solve runs again."""
    from gossamer import RunFailure
    from gossamer_plugins.slender_body.term import SlenderBodySystem

    sim = two_threads()
    integ = sim.integrator
    constraint = SlenderBodySystem.constraint
    calls = []

    def failing(self, dq, z):
        calls.append(1)
        if len(calls) == 3:
            raise RunFailure("a test failure inside the constraint")
        return constraint(self, dq, z)

    monkeypatch.setattr(SlenderBodySystem, "constraint", failing)
    _, result = sim.solver.solve(integ.q.copy(), integ.context(1e-3))
    assert not result.converged and isinstance(result.error, RunFailure)
    assert "a test failure" in str(result.error)
    _, again = sim.solver.solve(integ.q.copy(), integ.context(1e-3))
    assert again.converged and again.error is None
