"""gossamer.solve.mixed: Newton on the displacements and the slender-body drags together.

The Jacobian Newton applies on (du, dy) (MixedOperator: the term's ActionSystem with z = dy - L dq)
against central differences of Newton's own function (the residual rows and the drags' equations
inner_residual) at the state Newton sees: a bent two-thread network with charge, drags 5 % off their
solution. The differences' error (relative, max norm) falls fourfold when h halves from 1e-3 of the
direction (2.0e-8, 5.1e-9) and is 2.0e-10 at h = 1e-4, below which round-off grows; bound 1e-9.
"""

from __future__ import annotations

import numpy as np
import pytest

from gossamer import case_from_dict
from gossamer.testing import perturbed_states, step_context


def simulation(**time):
    from gossamer.drivers.simulation import Simulation

    raw = {"threads": {"count": 2, "nodes": 8, "length": 0.5, "spacing": 5e-3},
           "charge": {"total": 2.5e-9, "distribution": "uniform"},
           "air": {"hydrodynamics": "slender_body", "velocity": [0.05, 0.0, 0.2]},
           "output": {"vtk": False, "progress": 0.0}, **({"time": time} if time else {})}
    return Simulation(case_from_dict(raw), None, echo=False)


def newton_function(solver, state):
    vec = solver.x.duplicate()
    out = solver.f.duplicate()
    vec.setArray(state)
    solver._function(None, vec, out)
    return out.getArray(readonly=True).copy()


@pytest.mark.parametrize("kind", ["bent", "twisted"])
def test_the_mixed_jacobian_is_the_derivative_of_newtons_function(kind):
    """The module docstring's check, on a bent and a twisted state."""
    sim = simulation()
    solver, asm, scene = sim.solver, sim.assembler, sim.scene
    assert solver.inner is not None and solver.inner.size == 3 * scene.n_nodes
    q = perturbed_states(scene, kind, seed=3)
    step = step_context(scene, q)
    solver.step, solver.q_old, solver._error = step, step.q_old, None
    rng = np.random.default_rng(7)
    free = asm.free
    drags = solver.inner.start(q, step)
    state = np.concatenate([q[free] - step.q_old[free], drags * (1.0 + 0.05 * rng.standard_normal(drags.size))])
    x = solver.x.duplicate()
    x.setArray(state)
    solver._cached = None
    solver._jacobian(None, x, solver.A, None)
    direction = rng.standard_normal(state.size)
    direction[: asm.n_free] *= 1e-3 * scene.reference_length
    direction[asm.n_free:] *= np.abs(drags).max()
    d, out = solver.x.duplicate(), solver.x.duplicate()
    d.setArray(direction)
    solver.A.mult(d, out)
    analytic = out.getArray(readonly=True).copy()
    errors = []
    for h in (1e-3, 5e-4, 1e-4):
        numeric = (newton_function(solver, state + h * direction)
                   - newton_function(solver, state - h * direction)) / (2.0 * h)
        errors.append(np.abs(numeric - analytic).max() / np.abs(analytic).max())
    solver.inner.release()
    assert solver._error is None
    assert errors[0] / errors[1] == pytest.approx(4.0, rel=0.1) and errors[2] < 1e-9


def test_newton_solves_for_the_drags_and_no_evaluation_inside_it_solves_for_them(monkeypatch):
    """With the drags among Newton's unknowns a march solves the mobility relation only outside Newton
    (the first drags, and output), and ends where the march that solves it in every evaluation ends. Measured:
    2 drag solves against 76, and both converged Newton solves 9.7e-11 m apart; bound 3e-10 l_t (1.5e-10 m)."""
    import gossamer.solve.newton as newton
    from gossamer_plugins.slender_body.mobility import Mobility

    solves = []
    drag = Mobility.drag
    monkeypatch.setattr(Mobility, "drag", lambda self, *a, **k: solves.append(1) or drag(self, *a, **k))
    mixed = simulation(t_end=0.02)
    assert mixed.run()["status"] == "finished"
    mixed_solves = len(solves)
    monkeypatch.setattr(newton, "INNER_UNKNOWNS", False)
    solves.clear()
    solved = simulation(t_end=0.02)
    assert solved.solver.inner is None and solved.run()["status"] == "finished"
    assert mixed_solves < 0.2 * len(solves)
    assert np.abs(mixed.integrator.q - solved.integrator.q).max() <= 3e-10 * 0.5


def test_a_failed_newton_solve_leaves_the_drags_it_started_from():
    """A rejected step is retried from the drags of the last accepted state, not from the failed solve's last
    iterate (a diverged one made every retry's first linear solve fail, whatever its dt); a converged solve
    leaves its own drags as the next step's start."""
    from gossamer.drivers.simulation import Simulation

    raw = {"threads": {"count": 2, "nodes": 8, "length": 0.5, "spacing": 5e-3},
           "charge": {"total": 2.5e-9, "distribution": "uniform"},
           "air": {"hydrodynamics": "slender_body", "velocity": [0.05, 0.0, 0.2]},
           "solver": {"max_iterations": 1}, "output": {"vtk": False, "progress": 0.0}}
    sim = Simulation(case_from_dict(raw), None, echo=False)
    integ, solver = sim.integrator, sim.solver
    (term,) = solver.inner.terms
    dt = 1e-3
    before = term.inner_unknowns(integ.q, integ.context(dt)).copy()
    _, record, _ = integ.attempt(dt)
    assert not record.accepted and record.iterations == 1
    assert np.allclose(term.inner_unknowns(integ.q, integ.context(dt)), before, rtol=1e-14, atol=0.0)

    sim = simulation()
    integ, solver = sim.integrator, sim.solver
    (term,) = solver.inner.terms
    q_new, record, step = integ.attempt(dt)
    assert record.accepted
    final = solver.x.getArray(readonly=True)[sim.assembler.n_free:] * sim.scene.reference_force
    assert not np.allclose(final, before, rtol=1e-6)
    assert np.allclose(term.inner_unknowns(q_new, step), final, rtol=1e-14, atol=0.0)


def test_a_solve_going_on_from_its_guess_takes_its_start_drags_again():
    """After a non-finite iterate the solve goes on from its guess (the fallback to the full LU): its drags are
    the ones it started from, not the last iterate's that the term holds then."""
    sim = simulation()
    integ, solver = sim.integrator, sim.solver
    step = integ.context(1e-3)
    first = solver.start(integ.q, step)
    solver.inner.give(np.full(solver.inner.size, np.nan))   # the drags of a failed iterate, as Newton gave them
    solver.x.setArray(np.full(first.size, np.nan))
    solver.go_on_from_last_iterate(integ.q, step)
    assert np.array_equal(solver.x.getArray(readonly=True), first)
    solver.inner.release()
