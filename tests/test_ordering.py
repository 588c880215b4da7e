"""The LU ordering is chosen by counting factorisation work on the fixed Jacobian pattern."""

import numpy as np
import scipy.sparse as sp

from gossamer import case_from_dict
from gossamer.drivers.simulation import Simulation
from gossamer.solve.newton import factor_flops


def test_factor_flops_of_closed_form_patterns():
    n = 50
    tridiagonal = sp.diags([np.ones(n - 1), np.ones(n), np.ones(n - 1)], [-1, 0, 1], format="csr")
    assert factor_flops(tridiagonal, np.arange(n)) == 4 * (n - 1) + 1   # 2 x 2 per pivot, 1 x 1 last
    dense = sp.csr_matrix(np.ones((n, n)))
    assert factor_flops(dense, np.arange(n)) == n * (n + 1) * (2 * n + 1) / 6
    # An arrow pointing the wrong way fills completely; reversed it does not fill at all.
    arrow = sp.lil_matrix((n, n))
    arrow.setdiag(1.0)
    arrow[0, :] = 1.0
    arrow[:, 0] = 1.0
    arrow = arrow.tocsr()
    assert factor_flops(arrow, np.arange(n)) == n * (n + 1) * (2 * n + 1) / 6
    assert factor_flops(arrow, np.arange(n)[::-1]) == 4 * (n - 1) + 1


def solver_of(raw):
    return Simulation(case_from_dict(raw), echo=False).solver


def test_the_cheaper_ordering_is_chosen_unless_the_case_names_one():
    tip = {"threads": {"count": 8, "nodes": 40, "length": 0.5}, "charge": {"total": 2e-8, "distribution": "tip"},
           "air": {}, "field": {"model": "morley"}}
    # Uniform charge: the lean preconditioner's LU, PETSc's (a crowd of 51 DOFs is below the substructured LU's 150).
    uniform = {**tip, "charge": {"total": 2e-8, "distribution": "uniform"}}
    for raw in (tip, uniform):
        solver = solver_of(raw)
        flops = solver.factor_flops
        assert solver.options["pc_factor_mat_ordering_type"] == min(flops, key=flops.get)
    # The tree-like rod pattern favours nested dissection; layer-coupled uniform charge, RCM's band.
    assert solver_of(tip).options["pc_factor_mat_ordering_type"] == "nd"
    assert solver_of(uniform).options["pc_factor_mat_ordering_type"] == "rcm"
    named = solver_of({**uniform, "solver": {"petsc": {"pc_factor_mat_ordering_type": "qmd"}}})
    assert named.options["pc_factor_mat_ordering_type"] == "qmd" and not hasattr(named, "factor_flops")
