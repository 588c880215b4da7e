"""Scene: the paper's DOF layout, topology, lumped masses, charges and start geometry."""

import numpy as np
import pytest

from gossamer import build_scene, case_from_dict


def scene_of(**sections):
    return build_scene(case_from_dict(sections))


def test_dof_layout_and_topology_follow_the_paper():
    n_t, n_per = 3, 5
    s = scene_of(threads={"count": n_t, "nodes": n_per, "length": 0.05})
    assert s.n_nodes == n_t * n_per + 1
    assert s.ndof == 3 * (n_t * n_per + 1) + n_t * n_per
    # Thread j's first edge runs from the spider (node 0) to its first node.
    for j in range(n_t):
        first_edge = j * n_per
        assert tuple(s.edge_nodes[first_edge]) == (0, 1 + j * n_per)
        for k in range(1, n_per):
            assert tuple(s.edge_nodes[first_edge + k]) == (j * n_per + k, j * n_per + k + 1)
    # Bending lives at each thread's internal nodes only: N_t - 1 per thread, none at the spider.
    assert len(s.bend_nodes) == n_t * (n_per - 1)
    assert not np.any(s.bend_nodes[:, 1] == 0)
    assert list(s.tip_nodes) == [n_per * (j + 1) for j in range(n_t)]
    assert s.twist_dofs([0])[0] == 3 * s.n_nodes


def test_lumped_masses():
    s = scene_of(threads={"count": 2, "nodes": 10, "length": 0.5})
    th = s.case["threads"]
    dm = th["density"] * np.pi * th["radius"] ** 2 * th["length"] / th["nodes"]
    assert s.mass[0] == s.mass[1] == s.mass[2] == 1e-6
    np.testing.assert_allclose(s.mass[3:3 * s.n_nodes], dm, rtol=1e-12)
    np.testing.assert_allclose(s.mass[3 * s.n_nodes:], 0.5 * dm * th["radius"] ** 2, rtol=1e-12)
    # Total thread mass is n_t rho pi r^2 l_t (paper, Eq. 2).
    total = s.mass[3:3 * s.n_nodes].sum() / 3
    np.testing.assert_allclose(total, 2 * th["density"] * np.pi * th["radius"] ** 2 * th["length"], rtol=1e-12)


@pytest.mark.parametrize("count", [1, 2, 3, 8])
def test_start_geometry_straight_vertical_and_spaced(count):
    s = scene_of(threads={"count": count, "nodes": 20, "length": 0.5})
    x = s.positions(s.q0)
    np.testing.assert_allclose(s.rest_length, 0.5 / 20, rtol=1e-12)
    firsts = x[1 + np.arange(count) * 20]
    if count > 1:
        gaps = np.linalg.norm(firsts - np.roll(firsts, -1, axis=0), axis=1)
        np.testing.assert_allclose(gaps, 100e-6, rtol=1e-9)
    for j in range(count):
        nodes = s.thread_nodes(j)[1:]
        assert np.ptp(x[nodes, 0]) < 1e-15 and np.ptp(x[nodes, 1]) < 1e-15  # vertical
        assert np.all(np.diff(x[nodes, 2]) > 0)


@pytest.mark.parametrize("mode", ["tip", "uniform", "equal"])
def test_charges_sum_to_the_total_and_sit_where_asked(mode):
    s = scene_of(threads={"count": 4, "nodes": 10}, charge={"total": 2e-9, "distribution": mode})
    threads_at_spider = 4 * 0.5e-9 / 20 if mode == "uniform" else 0.0   # the half edges next to the spider
    np.testing.assert_allclose(s.charge[0], 3e-12 + threads_at_spider, rtol=1e-12)
    np.testing.assert_allclose(s.charge.sum(), 2e-9 + 3e-12, rtol=1e-12)
    per_thread = s.charge[1:].reshape(4, 10)
    if mode == "tip":
        assert np.count_nonzero(s.charge[1:]) == 4 and np.all(s.charge[s.tip_nodes] == 0.5e-9)
    elif mode == "equal":
        np.testing.assert_allclose(per_thread, 0.5e-9 / 10)
    else:
        # The line density over the Voronoi cells: a tenth of the thread's charge a node, the tip half that.
        np.testing.assert_allclose(per_thread[:, :-1], 0.5e-9 / 10, rtol=1e-12)
        np.testing.assert_allclose(per_thread[:, -1], 0.5 * 0.5e-9 / 10, rtol=1e-12)


def test_no_charge_section_means_no_charge():
    assert not np.any(scene_of().charge)


def test_constraints_fix_dofs():
    s = scene_of(threads={"count": 1, "nodes": 5}, constraints={"fixed_nodes": [0, 1], "fixed_twist": [0]})
    assert s.fixed[:6].all() and not s.fixed[6:9].any()
    assert s.fixed[s.twist_dofs([0])[0]] and s.fixed.sum() == 7
