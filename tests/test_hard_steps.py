"""benchmarks/hard_steps.py: crowding per layer, the spider block's Jacobian, GMRES on a step's Newton systems."""

import numpy as np
import pytest

from benchmarks.hard_steps import (build, crowd_unknowns, eliminate_step, gmres_count, layer_crowding, march,
                                  march_eliminating, spider_block, step_systems)


@pytest.fixture(scope="module")
def marched():
    # Two uniform threads, 200 charged nodes: Newton-Krylov. No spider crowd in the lean LU, so the
    # spider block holds every pair between threads among the first layers.
    sim = build("n2u", ["plugins.coulomb.spider_layers=0"])
    state = march(sim, 1e-3, echo=lambda _: None)
    return sim, state


def test_spider_block_leaves_out_the_pairs_the_lean_preconditioner_holds(marched):
    sim, state = marched
    default = build("n2u", [])      # spider_layers = 2: the first two layers' pairs are in the lean LU
    q = state["q"]
    assert spider_block(default, q, 2).nnz == 0
    extra, everything = spider_block(default, q, 3), spider_block(sim, q, 3)
    crowd = spider_block(sim, q, 2)
    assert extra.nnz > 0
    assert abs(extra + crowd - everything).max() <= 1e-12 * abs(everything).max()


def cross_thread_forces(scene, q, nodes, k_e):
    """Direct numpy sum: Coulomb force (n_nodes, 3) on ``nodes`` from the other threads' nodes among ``nodes``."""
    x = scene.positions(q)[nodes]
    r = x[:, None, :] - x[None, :, :]
    d = np.linalg.norm(r, axis=2)
    other = scene.node_thread[nodes][:, None] != scene.node_thread[nodes][None, :]
    qq = k_e * scene.charge[nodes][:, None] * scene.charge[nodes][None, :]
    w = np.where(other, qq / np.where(other, d, 1.0) ** 3, 0.0)
    force = np.zeros((scene.n_nodes, 3))
    force[nodes] = (w[:, :, None] * r).sum(axis=1)
    return force


def test_crowding_matches_a_direct_search(marched):
    sim, state = marched
    scene = sim.scene
    table = layer_crowding(scene, state["q"], 8.9875517923e9)
    x = scene.positions(state["q"])
    n_per = scene.nodes_per_thread
    for layer in (0, 1, n_per - 1):
        a, b = x[1 + layer], x[1 + n_per:][:, :]          # thread 0's node against all of thread 1
        assert table["nearest_min"][layer] <= np.linalg.norm(b - a, axis=1).min() + 1e-15
        assert table["nearest_min"][layer] > 0.0
    assert np.all(table["stiffness_max"] >= table["stiffness_median"])
    # Near the spider the threads are closest: the first layer is the stiffest.
    assert table["stiffness_median"][0] == table["stiffness_median"].max()


@pytest.mark.parametrize("layers", [1, 3])
def test_spider_block_is_the_jacobian_of_the_cross_thread_pairs(marched, layers):
    sim, state = marched
    scene, assembler = sim.scene, sim.assembler
    q = state["q"]
    node = np.arange(1, scene.n_nodes)
    nodes = node[(node - 1) % scene.nodes_per_thread < layers]
    k_e = 8.9875517923e9
    block = spider_block(sim, q, layers)
    u = np.random.default_rng(layers).standard_normal(assembler.n_free)
    du = np.zeros(scene.ndof)
    du[assembler.free] = u
    h = 1e-7
    plus = cross_thread_forces(scene, q + h * du, nodes, k_e).ravel()
    minus = cross_thread_forces(scene, q - h * du, nodes, k_e).ravel()
    dF = np.zeros(scene.ndof)
    dF[: 3 * scene.n_nodes] = (plus - minus) / (2 * h)
    expected = -dF[assembler.free] / assembler.row_scale[assembler.free]
    assert np.linalg.norm(block @ u - expected) <= 1e-6 * np.linalg.norm(expected)
    assert np.linalg.norm(expected) > 0.0


def test_gmres_count_solves_and_counts():
    import scipy.sparse as sp

    n = 50
    A = sp.diags([np.full(n - 1, -1.0), np.linspace(3.0, 4.0, n), np.full(n - 1, -1.0)], [-1, 0, 1]).tocsr()
    b = np.ones(n)
    its, relative, x = gmres_count(A, b, lambda r: r / A.diagonal(), 1e-8, 20, 200)
    assert relative <= 1e-8 * 10 and its >= 2
    exact, _, _ = gmres_count(A, b, lambda r: sp.linalg.spsolve(A.tocsc(), r), 1e-8, 20, 200)
    assert exact == 1                                       # an exact preconditioner: one iteration


def test_step_systems_report_each_newton_iteration(marched):
    sim, state = marched
    rows = step_systems(sim, state, 1e-3, spider_layers=(sim.scene.nodes_per_thread,), full=True, newton=3,
                        echo=lambda _: None)
    assert [r["iteration"] for r in rows] == [0, 1, 2]
    assert rows[-1]["residual"] < rows[0]["residual"]          # Newton on the lean updates converges
    for row in rows:
        labels = [s["preconditioner"] for s in row["solves"]]
        assert labels == ["lean", f"lean + {sim.scene.nodes_per_thread} spider layers", "full"]
        for solve in row["solves"]:
            assert solve["gmres"] >= 1 and solve["relative_residual"] < 1e-3
    # Every pair between the two threads in the LU: the lean LU's and the full LU's missing couplings are in,
    # so GMRES needs no more iterations than with either.
    first = {s["preconditioner"]: s for s in rows[0]["solves"]}
    assert first[labels[1]]["gmres"] <= min(first["lean"]["gmres"], first["full"]["gmres"])
    assert first[labels[1]]["factor_entries"] > first["full"]["factor_entries"] > first["lean"]["factor_entries"]


def test_resume_command_saves_the_state_reached(tmp_path, marched):
    from benchmarks.hard_steps import main

    sim, state = marched
    start, end = tmp_path / "start.npz", tmp_path / "end.npz"
    np.savez(start, **state)
    assert main(["resume", "n2u", str(start), "0.2", "--save", str(end)]) == 0
    saved = np.load(end)
    assert float(saved["t"]) > float(state["t"]) and saved["q"].shape == state["q"].shape


def test_resume_marches_on_from_the_saved_state(marched):
    from benchmarks.hard_steps import resume

    sim, state = marched
    lines = []
    done = resume(sim, state, 0.5, echo=lines.append)
    assert len(lines) == done["steps"] and all("fastest node" in line for line in lines)
    assert done["t_start"] == float(state["t"]) and done["t"] > done["t_start"]
    assert done["steps"] >= 1 and done["newton"] >= done["steps"]
    # The state carried over: the spider moved by no more than its speed allows over the time marched.
    moved = np.linalg.norm(sim.integrator.q[:3] - state["q"][:3])
    speed = max(np.linalg.norm(state["v"][:3]), np.linalg.norm(sim.integrator.v[:3]))
    assert moved <= 2.0 * speed * (done["t"] - done["t_start"]) + 1e-12


def test_same_layer_block_is_the_spider_block_restricted_to_one_height(marched):
    from benchmarks.hard_steps import same_layer_block

    sim, state = marched
    scene, assembler = sim.scene, sim.assembler
    q = state["q"]
    # With one layer, "every pair between threads among the first layer" is that layer's pairs.
    first = spider_block(sim, q, 1)
    layer_dofs = assembler.free_index[scene.node_dofs(1 + scene.nodes_per_thread * np.arange(scene.n_threads))]
    same = same_layer_block(sim, q)
    rows = layer_dofs.ravel()[layer_dofs.ravel() >= 0]
    assert abs(same[rows][:, rows] - first[rows][:, rows]).max() == 0.0
    assert first.nnz > 0
    # And every entry of the same-layer block couples two nodes at one height.
    along = np.full(assembler.n_free, -1)
    position = np.flatnonzero(assembler.free < 3 * scene.n_nodes)
    along[position] = (assembler.free[position] // 3 - 1) % scene.nodes_per_thread
    coo = same.tocoo()
    assert np.all(along[coo.row] == along[coo.col])


def test_dof_labels_name_node_thread_layer_and_twist(marched):
    from benchmarks.hard_steps import dof_label

    scene = marched[0].scene
    tip = scene.nodes_per_thread                        # thread 0's last node
    assert dof_label(scene, 3 * tip + 2) == f"node {tip} (thread 0, layer {scene.nodes_per_thread - 1}) z"
    assert dof_label(scene, 1) == "node 0 (spider) y"
    edge = scene.nodes_per_thread + 3                   # thread 1's fourth edge
    assert dof_label(scene, 3 * scene.n_nodes + edge) == f"twist of edge {edge} (thread 1, layer 3)"


def test_step_systems_try_the_ring_preconditioner(marched):
    # Two threads keep their mirror symmetry from rest, so the ring holds the whole Jacobian and GMRES
    # on it converges at once; the lean LU misses the pairs between the threads.
    sim, state = marched
    rows = step_systems(sim, state, 1e-3, newton=2, ring=True, echo=lambda _: None)
    for row in rows:
        solves = {s["preconditioner"]: s for s in row["solves"]}
        assert set(solves) == {"lean", "ring"}
        assert solves["ring"]["relative_residual"] < 1e-3
        assert solves["ring"]["gmres"] <= 2 < solves["lean"]["gmres"]


def test_eliminating_the_crowd_reaches_plain_newtons_root(marched):
    # Both converge to R = 0 of the same step (ftol 1e-8 of the weight): the same state to 1e-10 m.
    sim, state = marched
    crowd = crowd_unknowns(sim.scene, sim.assembler, 3)
    assert crowd.size == 3 + 2 * (3 * 3 + 3)        # the spider; 3 nodes and 3 edge twists on each thread
    quiet = lambda _: None                           # noqa: E731
    plain_rows, plain_q = eliminate_step(sim, state, 1e-4, 0, newton=10, echo=quiet)
    assert plain_rows[-1]["after_local"] <= sim.solver.ftol and all(row["local"] == 0 for row in plain_rows)
    n3 = 3 * sim.scene.n_nodes
    for pairs, damped in ((False, False), (True, False), (False, True)):
        rows, q = eliminate_step(sim, state, 1e-4, 3, newton=10, echo=quiet, pairs=pairs, damped=damped)
        assert rows[-1]["after_local"] <= sim.solver.ftol and sum(row["local"] for row in rows) > 0
        assert np.max(np.abs(q[:n3] - plain_q[:n3])) < 1e-10


def test_marching_by_eliminated_steps_takes_the_first_step_eliminate_step_takes():
    sim = build("n2u", ["plugins.coulomb.spider_layers=0"])
    state = march(sim, 1e-3, echo=lambda _: None)
    _, first = eliminate_step(sim, state, 1.5e-5, 3, newton=10, echo=lambda _: None, damped=True)  # accepts nothing
    done = march_eliminating(sim, state, 600.0, 3, max_steps=1, echo=lambda _: None)
    assert done["steps"] == 1 and done["rejected"] == 0 and done["local"] > 0
    assert done["t"] == pytest.approx(float(state["t"]) + 1.5e-5, rel=1e-12)
    np.testing.assert_array_equal(done["q"], first)


def test_a_step_line_names_the_tries_it_rejected(marched):
    from benchmarks.hard_steps import resume

    _, state = marched
    # One Newton iteration at most and a long first try: the first tries fail and dt is cut.
    sim = build("n2u", ["plugins.coulomb.spider_layers=0", "solver.max_iterations=1", "time.dt_initial=0.1"])
    lines = []
    done = resume(sim, state, 0.5, echo=lines.append)
    assert done["rejected"] >= 1
    first = lines[0]
    assert "[rejected dt=" in first and "DIVERGED_MAX_IT after 1 Newton iterations, residual" in first
    assert first.count("[rejected") == int(first.split("rejected=")[1].split()[0])
