"""The ring preconditioner (gossamer.solve.ring): block-circulant over the threads, the spider by its Schur complement.

Closed forms: at the start state the threads are rotations of one another,
so the Jacobian is exactly block-circulant in the thread frames and the ring
inverts it to round-off (tolerance 1e-9 against a condition number of ~1e4
at these sizes). Off symmetry the ring holds the average over the threads
of the rotated blocks; that average is checked against a dense numpy sum.
"""

from __future__ import annotations

import numpy as np
import pytest

from gossamer import PluginError, case_from_dict
from gossamer.solve.assembler import Assembler
from gossamer.solve import newton
from gossamer.solve.ring import RingPreconditioner
from gossamer.core.scene import thread_frames, thread_layout
from gossamer.drivers.simulation import Simulation
from gossamer.core.force_term import StepContext
from gossamer.testing import random_state, scene_for, step_context
from gossamer_plugins.coulomb.term import Coulomb
from gossamer_plugins.rod.term import ElasticRod
from gossamer_plugins.rft.term import RFTDrag


def ring_scene(count, nodes=8, spacing=2e-3):
    case = {"threads": {"count": count, "nodes": nodes, "length": 0.04, "spacing": spacing},
            "charge": {"total": 2e-9 * count, "distribution": "uniform"}, "air": {}, "field": {"model": "uniform"}}
    return scene_for(case)


def assembled(scene, near_across=0):
    terms = [ElasticRod(scene), RFTDrag(scene),
             Coulomb(scene, {"jacobian": "matrix_free", "near_nodes": 1, "near_across": near_across})]
    return Assembler(scene, terms)


def dense_jacobian(assembler, q, step, values):
    """The whole scaled Jacobian, COO part plus the matrix-free action on unit vectors."""
    n = assembler.n_free
    action = np.stack([assembler.jacobian_action(q, step, e) for e in np.eye(n)], axis=1)
    return assembler.jacobian_matrix(values).toarray() + action


@pytest.mark.parametrize("count", [1, 2, 5, 6])
def test_thread_frames_are_orthonormal_and_follow_the_layout(count):
    direction = np.array([0.0, 0.0, 1.0])
    frames = thread_frames(count, direction)
    np.testing.assert_allclose(np.einsum("tba,tbc->tac", frames, frames), np.broadcast_to(np.eye(3), frames.shape),
                               atol=1e-15)
    np.testing.assert_allclose(frames[:, :, 2], np.broadcast_to(direction, (count, 3)))
    np.testing.assert_allclose(np.linalg.det(frames), 1.0)
    if count > 1:
        offsets = thread_layout(count, 1e-3, direction)
        np.testing.assert_allclose(offsets / np.linalg.norm(offsets, axis=1)[:, None], frames[:, :, 0], atol=1e-15)


@pytest.mark.parametrize("count", [1, 3, 4, 7])
def test_ring_inverts_the_jacobian_of_the_symmetric_start(count):
    scene = ring_scene(count)
    assembler = assembled(scene, near_across=1)
    q = scene.q0.copy()
    step = StepContext(t_old=0.0, dt=1e-5, q_old=q.copy(), v_old=np.zeros_like(q))
    _, values = assembler.residual_and_jacobian(q, step)
    J = dense_jacobian(assembler, q, step, values)
    ring = RingPreconditioner(assembler, sample=2)
    ring.build(values, q)
    x = np.random.default_rng(3).standard_normal(assembler.n_free)
    assert np.linalg.norm(ring.solve(J @ x) - x) < 1e-9 * np.linalg.norm(x)
    # Off symmetry it is an approximation only: a bent state moves P^-1 J away from the identity.
    bent = random_state(scene, "bent", seed=4)
    _, bent_values = assembler.residual_and_jacobian(bent, step)
    ring.build(bent_values, bent)
    J_bent = dense_jacobian(assembler, bent, step, bent_values)
    if count > 1:
        assert np.linalg.norm(ring.solve(J_bent @ x) - x) > 1e-6 * np.linalg.norm(x)


def test_ring_blocks_are_the_thread_average_of_the_rotated_jacobian():
    scene = ring_scene(4, nodes=6)
    assembler = assembled(scene, near_across=1)
    q = random_state(scene, "bent", seed=5)
    step = step_context(scene, q, dt=1e-4)
    _, values = assembler.residual_and_jacobian(q, step)
    J = dense_jacobian(assembler, q, step, values)
    ring = RingPreconditioner(assembler, sample=4)               # every thread's rows: the exact average
    n_t, m, n_per = ring.n_t, ring.m, ring.n_per
    rotation = np.zeros((n_t, m, m))
    for t in range(n_t):
        rotation[t, : 3 * n_per, : 3 * n_per] = np.kron(np.eye(n_per), ring.frames[t])
        rotation[t, 3 * n_per:, 3 * n_per:] = np.eye(n_per)
    expected = np.zeros((n_t, m, m))
    for t in range(n_t):
        for d in range(n_t):
            s = (t + d) % n_t
            block = J[np.ix_(ring.thread_free[t], ring.thread_free[s])]
            expected[d] += rotation[t].T @ block @ rotation[s] / n_t
    blocks = np.zeros((n_t, m, m))
    from gossamer.solve.ring import average_coo
    average_coo(*ring.coo_where, values[ring.between], ring.frames, 1.0 / n_t, blocks)
    row_scale = assembler.row_scale[assembler.free[ring.thread_free[0, : 3 * n_per]]]
    far = ring.terms[0].ring_rows(q, ring.frames, ring.relative, ring.row_thread)
    blocks[:, : 3 * n_per, : 3 * n_per] -= far / (n_t * row_scale[:, None])
    np.testing.assert_allclose(blocks, expected, rtol=0, atol=1e-9 * np.abs(expected).max())


def test_a_term_without_ring_rows_is_a_plugin_error():
    scene = ring_scene(3)

    class NoRing(Coulomb):
        def ring_rows(self, q, frames, relative, row_thread):
            return None

    assembler = Assembler(scene, [ElasticRod(scene), NoRing(scene, {"jacobian": "matrix_free"})])
    ring = RingPreconditioner(assembler)
    q = scene.q0.copy()
    _, values = assembler.residual_and_jacobian(q, step_context(scene, q))
    with pytest.raises(PluginError, match="gives no ring_rows"):
        ring.build(values, q)


def raw_case(preconditioner):
    return {"threads": {"count": 4, "nodes": 20, "length": 0.5},
            "charge": {"total": 1e-8, "distribution": "uniform"}, "air": {}, "field": {"model": "morley"},
            "time": {"t_end": 0.05},
            "solver": {"ftol": 1e-10, "preconditioner": preconditioner},
            "output": {"vtk": False, "progress": 0.0}, "plugins": {"coulomb": {"jacobian": "matrix_free"}}}


def run(preconditioner):
    sim = Simulation(case_from_dict(raw_case(preconditioner)), echo=False)
    summary = sim.run()
    assert summary["status"] == "finished", summary["message"]
    return sim, summary


def test_ring_and_lean_runs_reach_the_same_states():
    # Tolerance as tests/test_preconditioner.py: ftol = 1e-10 over ~20 steps, paths agree to ~1e-7 m.
    lean_sim, lean = run("lean")
    ring_sim, ring = run("ring")
    n3 = 3 * lean_sim.scene.n_nodes
    assert np.max(np.abs(ring_sim.integrator.q[:n3] - lean_sim.integrator.q[:n3])) < 1e-6
    assert ring_sim.solver.ring_active                      # four threads stay on their square
    assert ring["linear_iterations"] <= ring["newton_iterations"] + ring["steps"]   # about one GMRES each
    assert ring["linear_iterations"] < lean["linear_iterations"]


def test_the_run_leaves_the_ring_for_the_lean_lu_for_good(monkeypatch):
    monkeypatch.setattr(newton, "RING_MAX_LINEAR", 0.5)     # one GMRES per Newton iteration is too many
    sim, summary = run("ring")
    assert not sim.solver.ring_active and sim.solver.snes_ring is not None
    assert sim.solver.options_ring["ksp_max_it"] == "2"                # GMRES on the ring: ceil(3 x 0.5)
    lean_sim, _ = run("lean")
    n3 = 3 * sim.scene.n_nodes
    assert np.max(np.abs(sim.integrator.q[:n3] - lean_sim.integrator.q[:n3])) < 1e-6


def test_ring_is_a_valid_choice_and_a_bad_one_names_it():
    from gossamer import CaseError

    with pytest.raises(CaseError, match="ring"):
        case_from_dict(raw_case("circulant"))


def test_a_fixed_thread_dof_refuses_the_ring_by_name(tmp_path):
    from gossamer import CaseError

    raw = raw_case("ring")
    raw["constraints"] = {"fixed_twist": [0]}
    with pytest.raises(CaseError, match=r"\[solver.preconditioner\] the ring preconditioner needs every thread DOF"):
        Simulation(case_from_dict(raw), tmp_path / "out", echo=False)
    assert not (tmp_path / "out").exists()                  # refused before anything is written


def test_a_solve_the_ring_cannot_carry_goes_on_with_the_lean_lu(monkeypatch):
    monkeypatch.setattr(newton, "RING_MAX_LINEAR", 1.0)
    sim = Simulation(case_from_dict(raw_case("ring")), echo=False)
    sim.solver.ring.solve = lambda r: r.copy()              # no preconditioning: GMRES stops at its cap of 3
    first, _ = sim.integrator.advance(1.0)
    assert first.accepted and first.linear_iterations >= 3 and not sim.solver.ring_active
    summary = sim.run()
    assert summary["status"] == "finished", summary["message"]
    lean_sim, lean = run("lean")
    n3 = 3 * sim.scene.n_nodes
    assert np.max(np.abs(sim.integrator.q[:n3] - lean_sim.integrator.q[:n3])) < 1e-6


def test_a_run_resumed_after_it_left_the_ring_stays_off_it(tmp_path, monkeypatch):
    # The checkpoint carries the choice: resumed, the run is the uninterrupted one bit for bit (on the ring
    # again, its first solve would differ).
    from gossamer import hookimpl
    from gossamer.core.registry import plugin_manager

    class Killed(BaseException):
        pass

    class KillAt:
        @hookimpl
        def gossamer_step_done(self, event):
            if event.t > 0.02:
                raise Killed

    monkeypatch.setattr(newton, "RING_MAX_LINEAR", 0.5)
    raw = raw_case("ring")
    raw["output"].update({"every": 0.01})

    def simulate(out, resume=False, kill=False):
        manager = plugin_manager(extra_plugins=[KillAt()] if kill else [])
        sim = Simulation(case_from_dict(raw), out, manager=manager, echo=False)
        return sim, sim.run(resume=resume)

    reference_sim, reference = simulate(tmp_path / "ref")
    assert not reference_sim.solver.ring_active
    with pytest.raises(Killed):
        simulate(tmp_path / "cut", kill=True)
    resumed_sim, resumed = simulate(tmp_path / "cut", resume=True)
    assert resumed["resumed"] and not resumed_sim.solver.ring_active and resumed_sim.solver.ring is None
    assert resumed["final_position"] == reference["final_position"]
    assert resumed["newton_iterations"] == reference["newton_iterations"]
    assert resumed["linear_iterations"] == reference["linear_iterations"]
