"""benchmarks/cluster_action.py: the cluster far field measured there is exact when nothing is far, and its
dipole terms raise its order by one."""

import numpy as np

from benchmarks.cluster_action import cluster_action, clusters_of, geometry
from gossamer_plugins.coulomb.direct import all_pairs_action

K_E = 8.9875517923e9


def exact_action(x, charge, d):
    zero = np.zeros(x.shape[0])
    return all_pairs_action(*np.ascontiguousarray(x.T), zero, zero, zero, charge, K_E,
                            *np.ascontiguousarray(d.T), 1.0)


def approximate(x, charge, d, thread, along, size, theta, dipole):
    order, start = clusters_of(thread, along, size)
    c, Q, far, ptr, near = geometry(x, charge, order, start, theta)
    return cluster_action(x, charge, d, order, start, c, Q, far, ptr, near, K_E, dipole), far


def test_with_every_cluster_near_it_is_the_exact_all_pairs_action():
    rng = np.random.default_rng(3)
    thread = np.repeat(np.arange(4), 30)
    along = np.tile(np.arange(30), 4)
    x = np.stack([0.01 * thread, np.zeros(thread.size), 0.005 * along], axis=1) + 1e-4 * rng.standard_normal((120, 3))
    charge = 1e-11 * (1.0 + rng.random(120))
    d = rng.standard_normal((120, 3))
    got, far = approximate(x, charge, d, thread, along, 5, 1e-6, True)
    assert not far.any()
    exact = exact_action(x, charge, d)
    assert np.abs(got - exact).max() <= 1e-12 * np.abs(exact).max()


def test_dipole_terms_make_the_far_error_second_order():
    # One cluster of 8 unequal charges (so its centre of |q| is not of q d) seen from one node at distance L:
    # without the dipole terms the error falls as a/L relative to the action, with them as (a/L)^2.
    rng = np.random.default_rng(5)
    offsets = 0.01 * rng.standard_normal((8, 3))
    charge = np.concatenate([1e-11 * (0.5 + rng.random(8)), [1e-11]])
    d = rng.standard_normal((9, 3))
    thread = np.array([0] * 8 + [1])
    along = np.array(list(range(8)) + [0])
    errors = {False: [], True: []}
    for distance in (0.2, 0.4, 0.8):
        x = np.vstack([offsets, [[distance, 0.3 * distance, 0.1 * distance]]])
        exact = exact_action(x, charge, d)[-1]
        for dipole in (False, True):
            got, far = approximate(x, charge, d, thread, along, 8, 0.5, dipole)
            assert far[1, 0] == 1.0
            errors[dipole].append(np.linalg.norm(got[-1] - exact) / np.linalg.norm(exact))
    monopole, dipole = np.array(errors[False]), np.array(errors[True])
    assert np.all(dipole < monopole)
    # Halving a/L: about 2x less error without the dipole terms, about 4x less with them (+-30 %).
    assert np.all((monopole[:-1] / monopole[1:] > 1.4) & (monopole[:-1] / monopole[1:] < 2.6))
    assert np.all((dipole[:-1] / dipole[1:] > 2.8) & (dipole[:-1] / dipole[1:] < 5.2))
