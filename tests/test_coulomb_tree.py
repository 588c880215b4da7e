"""The Barnes-Hut tree for the far pairs' Jacobian action (``plugins.coulomb.far_action = "tree"``).

Checked against the direct double-precision all-pairs action. Tolerances:
the series stops at second order, so a far cell's share errs by about
(rho/R)^3 of itself; halving rho/R must then cut the error eightfold (a
first-order series would cut it fourfold, which the bounds [6, 10] tell
apart; measured 11.6, 9.9, 8.5 and 8.0 from rho/R = 1/8 to 1/128, the
pair of the test at 1/32 and 1/64). On the test's thread bundle the whole
action errs by 3e-8 at theta = 0.3, 1.6e-6 at 0.5 and 4.8e-6 at 0.6 (the
default) with the near pairs in double precision; the bounds leave a
factor of 6-10 (at S100u's states 5e-6 to 6e-5 at 0.5 and 2e-5 to 1.3e-4
at 0.6, `benchmarks/tree_action.py`). The near pairs in single
precision add a few 1e-7 (float32's rounding, as the direct pass's).
"""

from __future__ import annotations

import numpy as np
import pytest

import gossamer_plugins.coulomb.term as coulomb
import gossamer_plugins.coulomb.tree as coulomb_tree
from gossamer import CaseError, case_from_dict
from gossamer.drivers.simulation import Simulation
from gossamer.testing import perturbed_states, scene_for, step_context
from gossamer_plugins.coulomb.term import SINGLE_RTOL, TREE_RTOL, Coulomb
from gossamer_plugins.coulomb.tree import TreeLinearisation, build_tree, dipole_moments, interaction_lists
from tests.test_single_precision import bundle, double_action, raw_case

K_E = 8.9875517923e9


def relative_error(tree_result, reference):
    return np.abs(tree_result - reference).max() / np.abs(reference).max()


def test_each_target_leaf_takes_every_node_once_far_or_near():
    x, _, _ = bundle(count=6, per=50, gap=2e-3, seed=3)
    order, lo, hi, child, centre, radius = build_tree(x, 16)
    np.testing.assert_array_equal(np.sort(order), np.arange(x.shape[0]))
    leaves, far_start, far, near_start, near = interaction_lists(lo, hi, child, centre, radius, 0.5)
    assert (hi[leaves] - lo[leaves]).max() <= 16 and (child[near] < 0).all()
    for l in range(leaves.size):
        cover = np.zeros(x.shape[0], int)
        for cell in np.concatenate([far[far_start[l]:far_start[l + 1]], near[near_start[l]:near_start[l + 1]]]):
            cover[lo[cell]:hi[cell]] += 1
        np.testing.assert_array_equal(cover, 1)
    assert far.size > 0 and near.size > 0


def two_clusters(separation, rho=0.01, count=16, seed=0):
    """Two clusters of ``count`` random charges within ``rho`` (m), ``separation`` (m) apart along a skew axis."""
    rng = np.random.default_rng(seed)
    axis = np.array([0.3, -0.2, 1.0]) / np.linalg.norm([0.3, -0.2, 1.0])
    blob = lambda: rng.uniform(-1, 1, (count, 3)) * rho / np.sqrt(3)  # noqa: E731
    x = np.concatenate([blob(), blob() + separation * axis])
    charge = rng.uniform(0.5, 1.5, 2 * count) * 1e-11
    return x, charge, rng.standard_normal(x.shape)


def far_share_error(separation):
    """The tree's error relative to the two clusters' exact share in each other's action."""
    x, charge, d = two_clusters(separation)
    half = x.shape[0] // 2
    tree = TreeLinearisation(x, charge, K_E, theta=0.9, leaf=16, single=False)
    assert tree.far_evals == x.shape[0]                          # each cluster takes the other whole
    cross = double_action(x, charge, d)
    for part in (slice(0, half), slice(half, None)):
        cross[part] -= double_action(x[part], charge[part], d[part])
    return relative_error(tree.action(d) - (double_action(x, charge, d) - cross), cross)


def test_parents_shift_their_childrens_dipole_moments_to_the_direct_sums():
    """dipole_moments builds parents from children (s -> s + e); each cell must equal its nodes' own sums."""
    rng = np.random.default_rng(7)
    x, ps = rng.standard_normal((300, 3)), rng.standard_normal((300, 3))
    order, lo, hi, child, centre, _ = build_tree(x, 8)
    xs, pss = x[order], ps[order]
    P0, P1, P2 = dipole_moments(xs, pss, lo, hi, child, centre)
    assert (child >= 0).sum() > 10                                # parents of parents are checked too
    for j in range(lo.size):
        s = xs[lo[j]:hi[j]] - centre[j]
        p = pss[lo[j]:hi[j]]
        np.testing.assert_allclose(P0[j], p.sum(axis=0), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(P1[j], p.T @ s, rtol=1e-12, atol=1e-11)
        np.testing.assert_allclose(P2[j], np.einsum("ka,kb,kc->abc", p, s, s), rtol=1e-12, atol=1e-10)


def test_far_cells_follow_the_series_to_second_order():
    coarse, fine = far_share_error(0.32), far_share_error(0.64)
    assert fine < 1e-5
    assert 6.0 < coarse / fine < 10.0


@pytest.mark.parametrize("theta, bound", [(0.3, 3e-7), (0.5, 1e-5), (0.6, 3e-5)])
def test_tree_action_against_the_direct_one_on_a_thread_bundle(theta, bound):
    x, charge, d = bundle(count=8, per=100, gap=2e-3, offset=0.0, seed=1)
    tree = TreeLinearisation(x, charge, K_E, theta=theta, leaf=16, single=False)
    assert tree.far_evals > 0
    assert relative_error(tree.action(d), double_action(x, charge, d)) < bound


def test_near_pairs_in_single_precision_for_close_threads_far_from_the_origin():
    """As tests/test_single_precision.py: float32 near pairs on high and low parts agree to 2e-6 of the scale."""
    x, charge, d = bundle(count=8, per=100, offset=0.3, seed=2)
    double, single = (TreeLinearisation(x, charge, K_E, theta=0.5, leaf=16, single=flag) for flag in (False, True))
    assert double.near_pairs > 0
    assert relative_error(single.action(d), double.action(d)) < 2e-6
    np.testing.assert_array_equal(single.action(0.0 * d), 0.0)


def bundle_scene():
    return scene_for({"threads": {"count": 4, "nodes": 40, "length": 0.5},
                      "charge": {"total": 1e-8, "distribution": "uniform"}, "field": {"model": "uniform"}})


def test_coulomb_takes_the_tree_only_where_its_counted_cost_is_lower(monkeypatch):
    scene = bundle_scene()
    q = perturbed_states(scene, "bent", seed=5)
    step = step_context(scene, q)
    dq = np.random.default_rng(2).standard_normal(scene.ndof)
    direct = Coulomb(scene, {"jacobian": "matrix_free", "far_action": "direct"})
    auto = Coulomb(scene, {"jacobian": "matrix_free"})
    _, reference = direct.jacobian_action(q, step, dq, rtol=TREE_RTOL)
    _, small = auto.jacobian_action(q, step, dq, rtol=TREE_RTOL)
    assert auto.tree is None                                     # 160 nodes: below TREE_FROM, no tree built
    np.testing.assert_array_equal(small, reference)

    monkeypatch.setattr(coulomb, "TREE_FROM", 100)
    auto.jacobian_action(q, step, dq, rtol=TREE_RTOL)
    assert auto.tree is not None and not auto.tree.pays         # built, but the direct pass is cheaper here
    monkeypatch.setattr(coulomb_tree, "DIRECT_PAIR_NS", 1e6)     # the rule now says the tree pays
    auto.tree = None
    _, taken = auto.jacobian_action(q, step, dq, rtol=TREE_RTOL)
    assert auto.tree.pays and not np.array_equal(taken, reference)
    tree = Coulomb(scene, {"jacobian": "matrix_free", "far_action": "tree"})
    np.testing.assert_array_equal(tree.jacobian_action(q, step, dq, rtol=TREE_RTOL)[1], taken)
    x = scene.positions(q)[tree.nodes]
    scale = np.abs(double_action(x, tree.charge, dq[tree.node_stencils])).max()
    assert np.abs(taken - reference).max() < 1e-4 * scale
    built = tree.tree
    tree.jacobian_action(q, step, 2.0 * dq, rtol=TREE_RTOL)
    assert tree.tree is built                                    # the same positions reuse the tree
    _, exact = tree.jacobian_action(q, step, dq)
    _, exact_direct = direct.jacobian_action(q, step, dq)
    np.testing.assert_array_equal(exact, exact_direct)           # rtol 0: the double pass
    _, single = tree.jacobian_action(q, step, dq, rtol=SINGLE_RTOL)
    _, single_direct = direct.jacobian_action(q, step, dq, rtol=SINGLE_RTOL)
    np.testing.assert_array_equal(single, single_direct)         # below TREE_RTOL: the direct single pass


def test_tree_and_direct_actions_reach_the_same_states():
    """The residual is exact in both: at the same steps the states agree to the Newton tolerance.

    Fixed steps (dt = 1e-3 s): with the adaptive rule the tree's extra Newton
    iterations (its action errs by ~1e-3 with leaves of 4 and theta 0.7, so
    Newton converges linearly to ftol = 1e-10) may choose other steps, whose
    states then differ by the time discretisation. Measured 6e-10 m apart
    after 0.3 s, 874 against 687 Newton iterations.
    """
    runs = {}
    for name in ("direct", "tree"):
        raw = raw_case()
        raw["time"].update({"t_end": 0.1, "dt_initial": 1e-3, "dt_max": 1e-3})
        raw["plugins"]["coulomb"].update({"far_action": name, "tree_leaf": 4, "tree_theta": 0.7})
        sim = Simulation(case_from_dict(raw), echo=False)
        summary = sim.run()
        assert summary["status"] == "finished", summary["message"]
        runs[name] = sim
    term = next(t for t in runs["tree"].terms if t.name == "coulomb")
    assert term.tree is not None and term.tree.far_evals > 0
    n3 = 3 * runs["tree"].scene.n_nodes
    assert np.max(np.abs(runs["tree"].integrator.q[:n3] - runs["direct"].integrator.q[:n3])) < 1e-8


@pytest.mark.parametrize("theta", [1.0, 1.5])
def test_tree_options_are_checked(theta):
    """Towards theta = 1 a target's own ancestor can pass as far by rounding: the key stops at 0.9."""
    raw = raw_case()
    raw["plugins"]["coulomb"].update({"far_action": "tree", "tree_theta": theta})
    with pytest.raises(CaseError, match="tree_theta"):
        Simulation(case_from_dict(raw), echo=False)


@pytest.mark.parametrize("choice, line", [
    ("auto", "coulomb: far pairs' action for GMRES: every pair (single precision)"),   # 90 nodes < TREE_FROM
    ("direct", "coulomb: far pairs' action for GMRES: every pair (single precision)"),
    ("tree", "coulomb: far pairs' action for GMRES: a Barnes-Hut tree (theta 0.6, leaves of 16)"),
])
def test_the_run_description_names_the_far_action(choice, line):
    raw = raw_case()
    raw["plugins"]["coulomb"]["far_action"] = choice
    description = Simulation(case_from_dict(raw), echo=False).describe()
    assert line in description.splitlines()


def test_the_auto_line_above_tree_from(monkeypatch):
    monkeypatch.setattr(coulomb, "TREE_FROM", 50)
    description = Simulation(case_from_dict(raw_case()), echo=False).describe()
    assert ("coulomb: far pairs' action for GMRES: a Barnes-Hut tree (theta 0.6, leaves of 16) where its "
            "counted work is below the direct pass's") in description.splitlines()
