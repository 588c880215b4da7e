"""The single-precision Coulomb action of Newton-Krylov solves.

GMRES asks the matrix-free action for a tenth of its own relative tolerance
(1e-5 at ksp_rtol = 1e-4); Coulomb then runs its all-pairs pass in float32 on
positions split into high and low parts. Tolerances: float32 rounds to
eps_32 = 1.2e-7, and a row sums n terms of both signs, so the pass agrees
with the double one to a few 1e-7 of the action's scale (measured 2e-7 to
4e-7, benchmarks/kernels.py); 2e-6 leaves room for the summation order.
Without the low parts, close pairs far from the origin err by eps_32 |x| / |r|:
the same bound then fails, which shows the check can.
"""

from __future__ import annotations

import numpy as np

from gossamer import case_from_dict
from gossamer.solve.assembler import Assembler
from gossamer.drivers.simulation import Simulation
from gossamer.testing import perturbed_states, scene_for, step_context
from gossamer_plugins.coulomb.term import SINGLE_RTOL, Coulomb
from gossamer_plugins.coulomb.direct import single_precision_action
from gossamer_plugins.coulomb.direct import all_pairs_action
from gossamer_plugins.rod.term import ElasticRod

BOUND = 2e-6


def bundle(offset=0.3, count=8, per=100, gap=1e-4, seed=0):
    """Threads of ``per`` nodes 5 mm apart along z, ``gap`` m apart across, all ``offset`` m from the origin."""
    rng = np.random.default_rng(seed)
    base = rng.random((count, 2)) * 3 * gap
    z = np.arange(per) * 0.5 / per
    x = np.concatenate([np.column_stack([np.full(per, bx), np.full(per, by), z]) for bx, by in base])
    return x + offset, np.full(x.shape[0], 2.5e-11), rng.standard_normal(x.shape)


def double_action(x, charge, d, k_e=8.9875517923e9):
    zero = np.zeros(x.shape[0])
    return all_pairs_action(*np.ascontiguousarray(x.T), zero, zero, zero, charge, k_e, *np.ascontiguousarray(d.T), 1.0)


def test_single_precision_pass_agrees_with_the_double_one_for_close_threads_far_from_the_origin():
    x, charge, d = bundle()
    reference = double_action(x, charge, d)
    error = np.abs(single_precision_action(x, charge, 8.9875517923e9, d) - reference).max()
    assert error <= BOUND * np.abs(reference).max()

    # Without the low parts (and uncentred) the same data fails the bound.
    single = np.float32
    high, zero = [np.ascontiguousarray(c, dtype=single) for c in x.T], np.zeros(x.shape[0], single)
    plain = all_pairs_action(*high, zero, zero, zero, charge.astype(single) / single(2.5e-11), 8.9875517923e9 * 2.5e-11 ** 2,
                             *[np.ascontiguousarray(c, dtype=single) for c in d.T], single(1.0))
    assert np.abs(plain - reference).max() > 10 * BOUND * np.abs(reference).max()


def test_single_precision_pass_of_a_zero_or_non_finite_displacement():
    x, charge, d = bundle(count=2, per=5)
    np.testing.assert_array_equal(single_precision_action(x, charge, 9e9, 0.0 * d), 0.0)
    d[3, 1] = np.nan
    assert np.isnan(single_precision_action(x, charge, 9e9, d)).all()


def test_coulomb_term_picks_the_precision_by_rtol():
    scene = scene_for({"threads": {"count": 3, "nodes": 12, "length": 0.5},
                       "charge": {"total": 7.5e-9, "distribution": "uniform"}, "field": {"model": "uniform"}})
    term = Coulomb(scene, {"jacobian": "matrix_free"})
    q = perturbed_states(scene, "bent", seed=5)
    step = step_context(scene, q)
    dq = np.random.default_rng(1).standard_normal(scene.ndof)
    _, exact = term.jacobian_action(q, step, dq)
    _, below = term.jacobian_action(q, step, dq, rtol=0.5 * SINGLE_RTOL)
    _, single = term.jacobian_action(q, step, dq, rtol=SINGLE_RTOL)
    np.testing.assert_array_equal(below, exact)             # too tight for float32: the double pass
    assert not np.array_equal(single, exact)               # float32 rounding shows
    # The near pairs' share cancels the all-pairs pass's, so measure against the all-pairs scale.
    x = scene.positions(q)[term.nodes]
    scale = np.abs(double_action(x, term.charge, dq[term.node_stencils])).max()
    assert np.abs(single - exact).max() <= BOUND * scale


def test_the_assembler_passes_rtol_to_the_matrix_free_terms():
    scene = scene_for({"threads": {"count": 2, "nodes": 10, "length": 0.5},
                       "charge": {"total": 5e-9, "distribution": "uniform"}, "field": {"model": "uniform"}})
    assembler = Assembler(scene, [ElasticRod(scene), Coulomb(scene, {"jacobian": "matrix_free"})])
    q = perturbed_states(scene, "bent", seed=2)
    step = step_context(scene, q)
    du = np.random.default_rng(4).standard_normal(assembler.n_free)
    double = assembler.jacobian_action(q, step, du)
    assert not np.array_equal(assembler.jacobian_action(q, step, du, rtol=1e-5), double)  # single precision


def raw_case(petsc=None):
    return {"threads": {"count": 3, "nodes": 30, "length": 0.5},
            "charge": {"total": 7.5e-9, "distribution": "uniform"}, "air": {}, "field": {"model": "morley"},
            "time": {"t_end": 0.3}, "solver": {"ftol": 1e-10, "petsc": petsc or {}},
            "output": {"vtk": False, "progress": 0.0}, "plugins": {"coulomb": {"jacobian": "matrix_free"}}}


def test_single_and_double_precision_actions_reach_the_same_states():
    """Tolerance as in tests/test_preconditioner.py: the residual is exact in both, so the
    states agree to the Newton tolerance accumulated over the steps (~1e-7 m)."""
    runs = {}
    for name, petsc in (("single", None), ("double", {"ksp_rtol": 1e-8})):
        sim = Simulation(case_from_dict(raw_case(petsc)), echo=False)
        runs[name] = (sim, sim.run())
        assert runs[name][1]["status"] == "finished", runs[name][1]["message"]
    (single, _), (double, _) = runs["single"], runs["double"]
    assert single.solver.action_rtol == 1e-5 and single.solver.action_rtol >= SINGLE_RTOL
    assert double.solver.action_rtol < SINGLE_RTOL   # GMRES to 1e-8 asks for the double pass
    n3 = 3 * single.scene.n_nodes
    assert np.max(np.abs(single.integrator.q[:n3] - double.integrator.q[:n3])) < 1e-6
