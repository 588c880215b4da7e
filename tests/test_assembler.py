"""The assembled (scaled) Jacobian is the derivative of the assembled residual, fixed DOFs left out."""

import numpy as np
import pytest

from gossamer import case_from_dict
from gossamer.drivers.simulation import Simulation
from gossamer.testing import perturbed_states, step_context


@pytest.mark.parametrize("coulomb", ["exact", "matrix_free"])
def test_assembled_jacobian_matches_central_differences_of_the_residual(coulomb):
    raw = {"threads": {"count": 2, "nodes": 5, "length": 0.05}, "air": {"velocity": [0.0, 0.01, 0.02]},
           "charge": {"total": 2e-9, "distribution": "uniform"}, "field": {"model": "morley"},
           "constraints": {"fixed_nodes": [3], "fixed_twist": [1]},
           "plugins": {"coulomb": {"jacobian": coulomb, "near_nodes": 1, "near_across": -1}}}
    sim = Simulation(case_from_dict(raw), echo=False)
    assembler, scene = sim.assembler, sim.scene
    q = perturbed_states(scene, "twisted", seed=4)
    step = step_context(scene, q, dt=1e-3)
    for term in sim.terms:
        term.accept_step(q, step)
    residual, values = assembler.residual_and_jacobian(q, step)
    J = assembler.jacobian_matrix(values)
    assert J.shape == (assembler.n_free, assembler.n_free) == (scene.ndof - 4,) * 2
    d = np.random.default_rng(0).standard_normal(assembler.n_free) * 1e-3
    h = 1e-6
    plus = assembler.residual(assembler.full_state(h * d, q), step)
    minus = assembler.residual(assembler.full_state(-h * d, q), step)
    fd = (plus - minus) / (2 * h)
    # Central differences: O(h^2) truncation, round-off ~eps |R| / h; 1e-6 relative is ample.
    Jd = J @ d
    if sim.assembler.matrix_free:  # the COO part alone misses the far pairs; with the action it is exact
        assert np.linalg.norm(Jd - fd) > 1e-3 * np.linalg.norm(fd)
        Jd = Jd + assembler.jacobian_action(q, step, d)
    assert np.linalg.norm(Jd - fd) < 1e-6 * np.linalg.norm(fd)
    np.testing.assert_allclose(residual, assembler.residual(q, step), rtol=0, atol=1e-12 * np.abs(residual).max())


@pytest.mark.parametrize("n", [1_000, 300_000])   # below and above PARALLEL_VALUES
def test_the_jacobian_values_are_scaled_into_their_place_serial_or_in_parallel(n):
    from gossamer.solve.kernels import PARALLEL_VALUES, scaled_into

    assert (n < PARALLEL_VALUES) == (n == 1_000)
    rng = np.random.default_rng(7)
    values, scale, offset = rng.standard_normal(n), rng.random(n + 5), 5
    out = np.full(n + 5, np.nan)
    total = scaled_into(out, values, scale, offset)
    np.testing.assert_array_equal(out[offset:], values * scale[offset:])   # each product exactly
    assert np.isnan(out[:offset]).all()                                    # nothing outside the block
    assert total == pytest.approx(np.sum(values * scale[offset:]), rel=1e-12, abs=1e-9)
