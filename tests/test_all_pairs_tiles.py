"""The tiled all-pairs Coulomb kernels against dense numpy sums, across tile boundaries.

The kernels visit each pair of distinct tiles once (``tile_size(n)`` nodes
each, 64 below 2,048 nodes) and a tile with itself as a row pass, so sizes
below, at and just past one and two tiles cover the diagonal tiles, the
partner tiles and a short last tile; 2,600 nodes take tiles of 80 and a
last one of 40.
"""

import numpy as np
import pytest

from gossamer_plugins.coulomb.direct import TILE_MAX, TILE_MIN, all_pairs_action, all_pairs_forces, tile_size

K_E = 8.9875517923e9
TILE = TILE_MIN
SIZES = [0, 1, 2, TILE - 1, TILE, TILE + 1, 2 * TILE - 1, 2 * TILE, 2 * TILE + 3, 5 * TILE - 7, 2600]


def test_tiles_grow_with_the_nodes_in_whole_vectors_and_stay_a_small_share_of_the_pairs():
    sizes = np.arange(0, 40_000, 7)
    tiles = np.array([tile_size(int(n)) for n in sizes])
    assert tiles.min() == TILE_MIN and tiles.max() == TILE_MAX
    assert np.all(np.diff(tiles) >= 0) and np.all(tiles % 16 == 0)
    assert tile_size(2600) == 80
    # A tile with itself visits its pairs twice: tile/n more pairs, a 32nd at most from 2,048 nodes.
    assert np.all(tiles[sizes >= 2048] / sizes[sizes >= 2048] <= 1 / 32)


def cloud(n: int, seed: int):
    """n charged nodes in a 1 cm box 0.3 m from the origin (the bundle's scale), charges 5-25 pC."""
    rng = np.random.default_rng(seed)
    x = np.array([0.0, 0.0, 0.3]) + 0.01 * rng.random((n, 3))
    return x, 1e-11 * (0.5 + 2.0 * rng.random(n)), rng.standard_normal((n, 3))


def close_threads(seed: int, per: int = 100):
    """Two straight threads of ``per`` nodes, 100 um apart, tilted, 0.3 m long, far from the origin and
    from their centre, the second's nodes shifted along the thread by up to 0.2 mm: each close pair
    lies in two different tiles and differs in every coordinate."""
    rng = np.random.default_rng(seed)
    along = np.array([1.0, 0.3, 1.0]) / np.linalg.norm([1.0, 0.3, 1.0])
    across = np.cross(along, [0.0, 1.0, 0.0])
    across /= np.linalg.norm(across)
    first = np.array([0.1, 0.0, 0.3]) + np.linspace(0.0, 0.3, per)[:, None] * along
    second = first + 1e-4 * across + (2e-4 * rng.random(per))[:, None] * along
    x = np.concatenate([first, second])
    return x, np.full(2 * per, 2.5e-11), rng.standard_normal(x.shape)


def single_precision(x, charge, d):
    """The single-precision pass as the Coulomb term hands it over: O(1) data, positions as high and low parts."""
    centre = x.mean(axis=0) if len(x) else np.zeros(3)
    span = np.abs(x - centre).max() if len(x) else 1.0
    scaled = (x - centre) / (span or 1.0)
    high = scaled.astype(np.float32)
    low = (scaled - high).astype(np.float32)
    q_max = charge.max() if charge.size else 1.0
    return all_pairs_action(*np.ascontiguousarray(high.T), *np.ascontiguousarray(low.T),
                            (charge / q_max).astype(np.float32), K_E * q_max ** 2 / (span or 1.0) ** 3,
                            *np.ascontiguousarray(d.T, dtype=np.float32), np.float32(1.0))


def dense(x, charge, d):
    """Forces (N) and the action (dF/dx) d (N per unit of d) of every pair, as n x n arrays."""
    r = x[:, None, :] - x[None, :, :]
    dist = np.linalg.norm(r, axis=2)
    np.fill_diagonal(dist, np.inf)
    c3 = K_E * charge[:, None] * charge[None, :] / dist ** 3
    forces = np.einsum("ik,ikc->ic", c3, r)
    u = d[:, None, :] - d[None, :, :]
    c5 = 3.0 * c3 / dist ** 2 * np.einsum("ikc,ikc->ik", r, u)
    action = np.einsum("ik,ikc->ic", c3, u) - np.einsum("ik,ikc->ic", c5, r)
    return forces, action, dist


@pytest.mark.parametrize("n", SIZES)
@pytest.mark.parametrize("refine", [False, True])
def test_forces_and_close_count_match_the_dense_sums(n, refine):
    x, charge, d = cloud(n, seed=n)
    reference, _, dist = dense(x, charge, d)
    forces, close = all_pairs_forces(*np.ascontiguousarray(x.T), charge, K_E, 1e-6, refine)
    scale = np.abs(reference).max() if n > 1 else 1.0
    # Double precision: the sums of up to 313 terms round at ~1e-15 of the largest force.
    np.testing.assert_allclose(forces, reference, rtol=0, atol=1e-12 * scale)
    assert close == np.count_nonzero(dist < 1e-3)  # each close pair twice: both orders of the n x n array


@pytest.mark.parametrize("n", SIZES)
def test_double_precision_action_matches_the_dense_sums(n):
    x, charge, d = cloud(n, seed=100 + n)
    _, reference, _ = dense(x, charge, d)
    zero = np.zeros(n)
    action = all_pairs_action(*np.ascontiguousarray(x.T), zero, zero, zero, charge, K_E,
                              *np.ascontiguousarray(d.T), 1.0)
    scale = np.abs(reference).max() if n > 1 else 1.0
    np.testing.assert_allclose(action, reference, rtol=0, atol=1e-12 * scale)


@pytest.mark.parametrize("n", SIZES)
def test_single_precision_action_matches_the_dense_sums(n):
    x, charge, d = cloud(n, seed=200 + n)
    _, reference, _ = dense(x, charge, d)
    scale = np.abs(reference).max() if n > 1 else 1.0
    # Each pair in single precision (eps 6e-8), summed over tiles in double: measured 1e-7 to 5e-7 of
    # the largest entry here and at 800-10,000 nodes; the bound of tests/test_single_precision.py.
    np.testing.assert_allclose(single_precision(x, charge, d), reference, rtol=0, atol=2e-6 * scale)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_single_precision_action_keeps_close_pairs_across_tiles(seed):
    """Close pairs far from the centre need the positions' low parts in the partner tiles too:
    5e-7 to 8e-7 of the largest entry with them, 8e-5 to 1.1e-4 without (measured)."""
    x, charge, d = close_threads(seed)
    _, reference, _ = dense(x, charge, d)
    np.testing.assert_allclose(single_precision(x, charge, d), reference, rtol=0, atol=2e-6 * np.abs(reference).max())
