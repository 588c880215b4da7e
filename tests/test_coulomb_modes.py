"""Coulomb's Jacobian modes: near/far split, compiled all-pairs kernels, matrix-free action.

The residual is the same in every mode (the all-pairs sum); only what the
Newton solve sees of the Jacobian differs. Tolerances: forces from the
compiled kernels and from the pair arrays are the same sums in another order,
so they agree to ~1e3 eps of the largest force (rtol 1e-12 of the scale);
the Jacobian checks use check_term's finite-difference and Taylor tests
(see tests/test_forces.py for their tolerances).
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from gossamer import RunFailure, StepContext, case_from_dict
from gossamer.drivers.simulation import Simulation
from gossamer.testing import check_term, perturbed_states, scene_for, step_context, term_force
from gossamer_plugins.coulomb.term import Coulomb, coulomb_nodes
from gossamer_plugins.coulomb.near import along_threads, near_pairs, neighbour_threads
from gossamer_plugins.coulomb.direct import all_pairs_forces
from reference.coulomb import far_action, far_forces
from gossamer_plugins.coulomb.near import is_near

SPLIT = {"jacobian": "matrix_free", "near_nodes": 1, "near_across": 0}


def case(count=3, nodes=8, spider=False, distribution="uniform", length=0.05):
    return {"threads": {"count": count, "nodes": nodes, "length": length, "spacing": 5e-3},
            "charge": {"total": 2e-9, "distribution": distribution, "spider_in_coulomb": spider},
            "field": {"model": "uniform"}}


@pytest.mark.parametrize("near_same, near_across", [(0, -1), (1, 0), (3, 2), (0, 4)])
@pytest.mark.parametrize("spider, near_threads", [(False, 2), (True, 2), (False, 1), (True, 5)])
@pytest.mark.parametrize("spider_layers", [0, 2])
def test_near_pairs_are_exactly_the_pairs_the_kernels_skip(near_same, near_across, spider, near_threads,
                                                           spider_layers):
    scene = scene_for(case(count=6, nodes=6, spider=spider))
    nodes = coulomb_nodes(scene)
    thread, along = scene.node_thread[nodes].astype(np.int64), along_threads(scene, nodes).astype(np.int64)
    adjacent = neighbour_threads(scene, near_threads)
    brute = {(a, b) for a, b in itertools.combinations(range(nodes.size), 2)
             if is_near.py_func(thread, along, a, b, near_same, near_across, adjacent, spider_layers)}
    found = near_pairs(thread, along, near_same, near_across, adjacent, spider_layers)
    assert len(found) == len(brute)  # no pair twice
    assert set(map(tuple, found.tolist())) == brute


@pytest.mark.parametrize("spider", [False, True])
@pytest.mark.parametrize("mode", ["matrix_free", "near"])
def test_every_mode_gives_the_all_pairs_force(mode, spider):
    scene = scene_for(case(spider=spider))
    q = perturbed_states(scene, "twisted", seed=3)
    step = step_context(scene, q)
    exact = term_force(Coulomb(scene, {"jacobian": "exact"}), q, step)
    split = Coulomb(scene, {**SPLIT, "jacobian": mode})
    assert 0 < split.n_near < Coulomb(scene, {"jacobian": "exact"}).n_near  # far pairs left the pair block
    np.testing.assert_allclose(term_force(split, q, step), exact, rtol=0, atol=1e-12 * np.abs(exact).max())


@pytest.mark.parametrize("spider", [False, True])
def test_matrix_free_jacobian_passes_the_finite_difference_check(spider):
    check_term(Coulomb, case(spider=spider), config=SPLIT)


def test_the_check_sees_the_far_pairs_missing_from_the_near_jacobian():
    with pytest.raises(AssertionError, match="block 1 FD error 1.00e\\+00"):
        check_term(Coulomb, case(), config={**SPLIT, "jacobian": "near"})


def test_neighbour_threads_of_the_polygon_layout_are_its_ring_neighbours():
    scene = scene_for(case(count=8, nodes=6, length=0.5))
    ring = neighbour_threads(scene, 2)[1:, 1:]
    expected = np.zeros((8, 8), dtype=bool)
    for t in range(8):
        expected[t, (t + 1) % 8] = expected[t, (t - 1) % 8] = True
    np.testing.assert_array_equal(ring, expected)
    assert neighbour_threads(scene, 7).all()            # everyone: the spider row too
    assert neighbour_threads(scene, 2)[0].all()


def test_auto_switches_to_matrix_free_above_100_charged_nodes_or_25_on_a_thread():
    cases = {(4, 25, "uniform"): "exact",          # 100 charged nodes, 25 on each thread
             (5, 25, "uniform"): "matrix_free",    # 125 charged nodes
             (1, 26, "uniform"): "matrix_free",    # 26 on one thread
             (100, 10, "tip"): "exact",            # 100 tips, one per thread
             (101, 10, "tip"): "matrix_free"}
    for (count, nodes, distribution), mode in cases.items():
        raw = case(count=count, nodes=nodes, length=0.5, distribution=distribution)
        raw["threads"]["spacing"] = 1e-5
        term = Coulomb(scene_for(raw))
        assert (term.mode, term.has_action) == (mode, mode == "matrix_free"), (count, nodes, distribution)


def test_far_pairs_closer_than_min_distance_are_refused():
    scene = scene_for(case())
    term = Coulomb(scene, {**SPLIT, "min_distance": 1e-3})
    q = scene.q0.copy()
    step = StepContext(t_old=0.5, dt=0.01, q_old=q.copy(), v_old=np.zeros_like(q))
    a, b = 1, scene.nodes_per_thread + 6          # thread 0 position 0, thread 1 position 5: a far pair
    assert not is_near.py_func(term.thread, term.along, a - 1, b - 1, 1, 0, term.adjacent, term.spider_layers)
    scene.positions(q)[b] = scene.positions(q)[a] + [0.0, 4e-4, 0.0]
    with pytest.raises(RunFailure, match=rf"nodes {a} .* {b} .*0.0004 m apart .*t = 0\.51"):
        term.evaluate(q, step, jacobian=False)


def run(mode, ftol=1e-10):
    raw = {"threads": {"count": 3, "nodes": 30, "length": 0.5},
           "charge": {"total": 7.5e-9, "distribution": "uniform"}, "air": {}, "field": {"model": "morley"},
           "time": {"t_end": 0.3}, "solver": {"ftol": ftol}, "output": {"vtk": False, "progress": 0.0},
           "plugins": {"coulomb": {"jacobian": mode}}}
    sim = Simulation(case_from_dict(raw), echo=False)
    summary = sim.run()
    assert summary["status"] == "finished", summary["message"]
    return sim, summary


@pytest.mark.slow
def test_newton_krylov_and_inexact_newton_reach_the_exact_newton_states():
    sim, exact = run("exact")
    n3 = 3 * sim.scene.n_nodes
    q_exact = sim.integrator.q[:n3].copy()
    for mode in ("matrix_free", "near"):
        other_sim, other = run(mode)
        # Same residual, same tolerance: the states differ by what the tolerance allows. The spider's
        # weight is 1e-5 N and the softest stiffness here ~1e-6 N/m (drag / dt), so ftol = 1e-10 moves
        # nodes by < 1e-9 m per step; over ~40 steps the paths agree to ~1e-7 m.
        assert np.max(np.abs(other_sim.integrator.q[:n3] - q_exact)) < 1e-6, mode
        assert other["steps"] == exact["steps"], mode
        if mode == "matrix_free":
            # The exact Jacobian, applied matrix-free: exact Newton's iterations, but each linear solve
            # left at GMRES's rtol 1e-4, so a step whose exact update would fall from above 1e4 ftol to
            # below ftol takes one more (123 against 125 from the velocity guess, 115 against 120 from
            # the edge-length guess, 32 steps): at most one more in a quarter of the steps.
            assert exact["newton_iterations"] <= other["newton_iterations"] <= exact["newton_iterations"] + other["steps"] // 4
            assert other["linear_iterations"] > other["newton_iterations"]  # GMRES did work
        else:  # inexact Newton: a few more iterations, never many more
            assert exact["newton_iterations"] <= other["newton_iterations"] <= 2 * exact["newton_iterations"]


def test_all_pairs_action_less_the_near_pairs_is_the_far_pair_action():
    """The production action (every pair, near pairs taken out) against the far-pair loop it replaces."""
    scene = scene_for(case(count=5, nodes=12, length=0.5))
    term = Coulomb(scene, SPLIT)
    q = perturbed_states(scene, "bent", seed=7)
    step = step_context(scene, q)
    dq = np.random.default_rng(3).standard_normal(scene.ndof)
    (_, fast), x = term.jacobian_action(q, step, dq), scene.positions(q)[term.nodes]
    reference = far_action(np.ascontiguousarray(x), term.charge, term.thread, term.along, term.near_same,
                           term.near_across, term.adjacent, term.spider_layers, term.k_e,
                           np.ascontiguousarray(dq[term.node_stencils]))
    np.testing.assert_allclose(fast, reference, rtol=0, atol=1e-12 * np.abs(reference).max())


def test_all_pairs_forces_less_the_near_pairs_are_the_far_pair_forces():
    """The production far forces (every pair, near pairs taken out) against the far-pair loop."""
    scene = scene_for(case(count=5, nodes=12, length=0.5))
    term = Coulomb(scene, SPLIT)
    q = perturbed_states(scene, "bent", seed=11)
    [(_, _), (fast, jacobian)] = term.evaluate(q, step_context(scene, q))
    x = np.ascontiguousarray(scene.positions(q)[term.nodes])
    reference, d_far, *_ = far_forces(x, term.charge, term.thread, term.along, term.near_same,
                                      term.near_across, term.adjacent, term.spider_layers, term.k_e)
    assert jacobian is None
    np.testing.assert_allclose(fast, reference, rtol=0, atol=1e-12 * np.abs(reference).max())
    all_pairs = np.linalg.norm(x[:, None] - x[None], axis=2)[np.triu_indices(len(x), 1)]
    assert d_far >= all_pairs.min()
    for limit in (0.5 * all_pairs.min(), 0.999 * np.median(all_pairs), 2.0 * all_pairs.max()):
        _, close = all_pairs_forces(*np.ascontiguousarray(x.T), term.charge, term.k_e, limit ** 2)
        assert close == 2 * np.count_nonzero(all_pairs < limit)  # each close pair, once from each row


def test_all_pairs_forces_count_coincident_nodes_as_close():
    x = np.array([[0.0, 0.0, 0.0], [1e-3, 0.0, 0.0], [1e-3, 0.0, 0.0]])
    _, close = all_pairs_forces(*np.ascontiguousarray(x.T), np.full(3, 1e-11), 8.99e9, 1e-20)
    assert close == 2



@pytest.mark.parametrize("refine", [False, True])
def test_all_pairs_forces_are_inverse_square_to_double_precision_at_any_distance(refine):
    """Two nodes r apart, r from 0.1 um to 1 km: the inverse distance (divided or Newton-refined) against k q^2 / r^2."""
    k_e, q = 8.9875517923e9, 2.5e-11
    for r in np.logspace(-7, 3, 41):
        x = np.array([[0.3, -0.2, 0.1], [0.3 + r * 0.6, -0.2 + r * 0.8, 0.1]])
        forces, close = all_pairs_forces(*np.ascontiguousarray(x.T), np.full(2, q), k_e, 0.0, refine)
        expected = k_e * q * q / np.sum((x[1] - x[0]) ** 2)   # the distance as the kernel rounds it
        assert close == 0
        np.testing.assert_allclose(np.linalg.norm(forces, axis=1), expected, rtol=1e-14)
        np.testing.assert_allclose(forces[0], -forces[1], rtol=1e-14)
