"""The substructured LU of the lean preconditioner (gossamer.solve.substructure): threads as bands, the crowd dense.

It is a direct solver, so its solutions are checked against scipy's sparse
LU of the same matrix to 1e-10 relative: both are exact to rounding, the
matrices' condition numbers here (below 1e4) leave round-off near 1e-12.
"""

from __future__ import annotations

from unittest import mock

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as sla

from gossamer import case_from_dict
from gossamer.drivers.simulation import Simulation
from gossamer.solve import newton
from gossamer.solve.substructure import SubstructuredLU, thread_band_keys


def thread_matrix(n_threads=5, per_thread=12, crowd_per_thread=2, half=2, seed=0, deep=False):
    """COO (rows, cols, values) with labels: bands along each thread, a spider (3 DOFs) on every
    thread's end, all-to-all coupling among the threads' last ``crowd_per_thread`` DOFs; duplicates
    and -1 entries included. ``deep``: the threads' tips coupled in a ring as well."""
    rng = np.random.default_rng(seed)
    n = 3 + n_threads * per_thread
    thread = np.concatenate([[-1, -1, -1], np.repeat(np.arange(n_threads), per_thread)])
    key = np.concatenate([[-1, -1, -1], np.tile(np.arange(per_thread), n_threads)])  # key 0 at the spider
    rows, cols = [], []
    for t in range(n_threads):
        own = 3 + t * per_thread + np.arange(per_thread)            # own[0] at the spider, own[-1] the tip
        for a in range(per_thread):
            for b in range(max(0, a - half), min(per_thread, a + half + 1)):
                rows.append(own[a])
                cols.append(own[b])
        for s in range(3):                                            # the spider on the thread's spider end
            rows += [own[0], s]
            cols += [s, own[0]]
    crowd = [3 + t * per_thread + a for t in range(n_threads) for a in range(crowd_per_thread)]
    for a in crowd:
        for b in crowd:
            rows.append(a)
            cols.append(b)
    rows += list(range(3)) * 3
    cols += [0, 0, 0, 1, 1, 1, 2, 2, 2]
    if deep:                                                          # a ring of the tips
        tips = 3 + per_thread * np.arange(1, n_threads + 1) - 1
        rows += list(tips) + list(np.roll(tips, 1))
        cols += list(np.roll(tips, 1)) + list(tips)
    rows, cols = np.array(rows), np.array(cols)
    rows, cols = np.concatenate([rows, rows[:20], [-1, 4]]), np.concatenate([cols, cols[:20], [5, -1]])
    values = rng.standard_normal(rows.size)
    values[(rows == cols) & (rows >= 0)] += 2.0 * (2 * half + 1 + n_threads * crowd_per_thread)
    return n, rows, cols, values, thread, key


def as_matrix(n, rows, cols, values):
    keep = (rows >= 0) & (cols >= 0)
    return sp.coo_matrix((values[keep], (rows[keep], cols[keep])), shape=(n, n)).tocsc()


def assert_solves_like_splu(lu, matrix, b):
    reference = sla.spsolve(matrix, b)
    assert np.max(np.abs(lu.solve(b) - reference)) <= 1e-10 * np.max(np.abs(reference))


@pytest.mark.parametrize("n_threads,per_thread,crowd,half", [(5, 12, 2, 2), (1, 9, 1, 1), (8, 30, 3, 4)])
def test_solves_match_a_sparse_lu_of_the_same_matrix(n_threads, per_thread, crowd, half):
    n, rows, cols, values, thread, key = thread_matrix(n_threads, per_thread, crowd, half)
    lu, reason = SubstructuredLU.plan(n, rows, cols, thread, key)
    assert lu is not None, reason
    assert lu.n_interface == 3 + (n_threads * crowd if n_threads > 1 else 0)
    assert lu.factor(values)
    A = as_matrix(n, rows, cols, values)
    for seed in range(3):
        assert_solves_like_splu(lu, A, np.random.default_rng(seed).standard_normal(n))
    values2 = values * (1.0 + 0.1 * np.random.default_rng(9).standard_normal(values.size))
    assert lu.factor(values2)                                  # refactored in place: the new matrix
    assert_solves_like_splu(lu, as_matrix(n, rows, cols, values2), np.ones(n))


def test_values_are_read_through_source_in_place():
    n, rows, cols, values, thread, key = thread_matrix()
    padded = np.concatenate([np.full(7, np.nan), values, np.full(3, np.nan)])
    lu, _ = SubstructuredLU.plan(n, rows, cols, thread, key, source=7 + np.arange(values.size))
    assert lu.factor(padded)
    assert_solves_like_splu(lu, as_matrix(n, rows, cols, values), np.arange(n, dtype=float))


def test_patterns_that_do_not_fit_are_refused_with_the_reason():
    # Tips in the interface too: a band as wide as the thread. Short threads still fit, and solve exactly;
    n, rows, cols, values, thread, key = thread_matrix(deep=True)
    lu, reason = SubstructuredLU.plan(n, rows, cols, thread, key)
    assert lu is not None and lu.half == 9 and lu.factor(values)   # 9 own DOFs, the tip first in the border
    assert_solves_like_splu(lu, as_matrix(n, rows, cols, values), np.ones(n))
    # long ones are left to PETSc.
    n, rows, cols, values, thread, key = thread_matrix(per_thread=100, deep=True)
    lu, reason = SubstructuredLU.plan(n, rows, cols, thread, key)
    assert lu is None and "half-width 97" in reason
    n, rows, cols, values, thread, key = thread_matrix()
    relabelled = thread.copy()
    relabelled[5] = 1      # thread 0's first own DOF (own[2]) on thread 1: coupled across, so interface too
    lu, reason = SubstructuredLU.plan(n, rows, cols, relabelled, key)
    assert lu is None and "different sizes" in reason
    # Thread 0's first own DOF coupled to the spider as well: its border has one DOF more than the others'.
    rows2, cols2 = np.concatenate([rows, [5, 0]]), np.concatenate([cols, [0, 5]])
    lu, reason = SubstructuredLU.plan(n, rows2, cols2, thread, key)
    assert lu is None and "borders" in reason


def test_a_zero_pivot_fails_the_factorisation_and_solves_to_nan():
    n, rows, cols, values, thread, key = thread_matrix()
    lu, _ = SubstructuredLU.plan(n, rows, cols, thread, key)
    tip = 3 + 12 - 1                                          # thread 0's tip: its first pivot
    broken = values.copy()
    broken[(rows == tip) & (cols == tip)] = 0.0
    assert not lu.factor(broken)
    assert np.all(np.isnan(lu.solve(np.ones(n))))
    assert lu.factor(values) and np.all(np.isfinite(lu.solve(np.ones(n))))


def uniform_case(petsc=None):
    solver = {"ftol": 1e-10} | ({"petsc": petsc} if petsc else {})
    return case_from_dict({"threads": {"count": 4, "nodes": 20, "length": 0.5},
                           "charge": {"total": 1e-8, "distribution": "uniform"}, "air": {},
                           "field": {"model": "morley"}, "time": {"t_end": 0.2}, "solver": solver,
                           "output": {"vtk": False, "progress": 0.0},
                           "plugins": {"coulomb": {"jacobian": "matrix_free"}}})


def lean_simulation(kind, petsc=None):
    """substructured: the lean LU substructured however small its crowd; petsc: PETSc's LU (a pc_ option given)."""
    if kind == "petsc":
        return Simulation(uniform_case({"pc_factor_shift_type": "inblocks", **(petsc or {})}), echo=False)
    with mock.patch.object(newton, "SUBSTRUCTURED_FROM", 0):
        return Simulation(uniform_case(petsc), echo=False)


def test_the_lean_preconditioner_of_a_scene_is_solved_exactly():
    sim = lean_simulation("substructured")
    solver, assembler = sim.solver, sim.assembler
    assert solver.lean_lu is not None and solver.P_lean is None, solver.lean_lu_note
    assert solver.snes.getKSP().getPC().getType() == "python"     # GMRES's preconditioner: the lean LU's solve
    integ = sim.integrator
    step = integ.context(1e-3)
    q = integ.q + 1e-3 * integ.v
    q[3:3 * sim.scene.n_nodes] += 1e-4 * np.random.default_rng(0).standard_normal(3 * sim.scene.n_nodes - 3)
    _, values = assembler.residual_and_jacobian(q, step)
    assert solver.lean_lu.factor(values)
    P = assembler.jacobian_matrix(values, lean=True).tocsc()
    b = np.random.default_rng(1).standard_normal(assembler.n_free)
    reference = sla.spsolve(P, b)
    assert np.max(np.abs(solver.lean_lu.solve(b) - reference)) <= 1e-10 * np.max(np.abs(reference))
    thread, key = thread_band_keys(sim.scene, assembler.free)
    assert set(np.unique(thread[solver.lean_lu.crowd])) == {-1, 0, 1, 2, 3}   # spider and every thread's crowd


def test_substructured_and_petsc_lean_lu_take_the_same_steps():
    runs = {}
    for lean_lu in ("substructured", "petsc"):
        sim = lean_simulation(lean_lu)
        summary = sim.run()
        assert summary["status"] == "finished", summary["message"]
        runs[lean_lu] = (sim, summary)
    (sub_sim, sub), (petsc_sim, petsc) = runs["substructured"], runs["petsc"]
    assert sub_sim.solver.lean_lu is not None and petsc_sim.solver.lean_lu is None
    assert petsc_sim.solver.P_lean is not None
    assert "lean preconditioner: substructured LU (4 thread bands" in sub_sim.describe()
    assert "lean preconditioner: PETSc's sparse LU (not substructured: PETSc options pc_factor_shift_type given)" \
        in petsc_sim.describe()
    for key in ("steps", "rejected_steps", "newton_iterations"):
        assert sub[key] == petsc[key], key
    # Rounding may move a GMRES iteration or two between the two exact LUs.
    assert abs(sub["linear_iterations"] - petsc["linear_iterations"]) <= 0.02 * petsc["linear_iterations"]
    n3 = 3 * sub_sim.scene.n_nodes
    # Both LUs are exact; GMRES's iterates differ by rounding only (ftol 1e-10: < 1e-9 m a step).
    assert np.max(np.abs(sub_sim.integrator.q[:n3] - petsc_sim.integrator.q[:n3])) < 1e-7


def test_petsc_options_for_the_preconditioner_keep_petscs_lu():
    sim = lean_simulation("substructured", petsc={"pc_factor_mat_ordering_type": "rcm"})
    assert sim.solver.lean_lu is None and sim.solver.P_lean is not None
    assert "PETSc options pc_factor_mat_ordering_type given" in sim.describe()


def test_a_failed_factorisation_falls_back_to_the_full_lu_and_says_why():
    sim = lean_simulation("substructured")
    lu = sim.solver.lean_lu
    real_factor, calls = lu.factor, []

    def factor_failing_once(values):
        calls.append(len(calls))
        ok = real_factor(values)
        if len(calls) == 1:
            lu.lu = None                        # as a zero pivot leaves it: the solves give NaN
            return False
        return ok

    lu.factor = factor_failing_once
    integ = sim.integrator
    integ.advance(1e-4)                         # the first step: the full LU (fallback)
    record, rejected = integ.advance(1e-4)      # the second: lean, whose first factorisation fails
    assert calls == [0] and record.fallback and not rejected   # the full LU carried the solve on
    assert record.reason.startswith("CONVERGED") and "substructured lean LU met a zero" in record.reason


def test_auto_substructures_a_large_crowd_only():
    small = Simulation(uniform_case(), echo=False)            # 4 threads: an interface of 27 DOFs
    assert small.solver.lean_lu is None and small.solver.P_lean is not None
    assert "an interface of 27 DOFs, below 150" in small.describe()
    raw = {"threads": {"count": 32, "nodes": 10, "length": 0.5}, "charge": {"total": 8e-8, "distribution": "uniform"},
           "air": {}, "field": {"model": "morley"}, "output": {"vtk": False, "progress": 0.0},
           "plugins": {"coulomb": {"jacobian": "matrix_free"}}}
    large = Simulation(case_from_dict(raw), echo=False)                # 32 threads: 3 + 32 x 2 x 3 = 195
    assert large.solver.lean_lu is not None and large.solver.lean_lu.n_interface == 195
