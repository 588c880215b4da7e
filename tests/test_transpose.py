"""The Newton-Krylov operator's transpose (for PETSc solvers such as newtontr that need J^T).

The matrix-free part is Coulomb's far pairs, the Hessian of an energy, so its
transpose follows from the action itself (assembler.jacobian_action_transpose).
Checked against the transpose of the action's dense matrix, column by column,
in double precision (rtol = 0). The action is all pairs less the near pairs, so
its round-off is eps times the near pairs' share, which is up to 1e5 times the
far one: the check allows 1e-7 of the norm (measured 7e-9).
"""

from __future__ import annotations

import numpy as np
import pytest

from gossamer import case_from_dict
from gossamer.core.errors import PluginError
from gossamer.core.force_term import StepContext
from gossamer.drivers.simulation import Simulation


def raw_case(snes_type=None, t_end=2e-3):
    solver = {"ftol": 1e-10}
    if snes_type:
        solver["petsc"] = {"snes_type": snes_type}
    return {"threads": {"count": 3, "nodes": 30, "length": 0.5},
            "charge": {"total": 7.5e-9, "distribution": "uniform"}, "air": {}, "field": {"model": "morley"},
            "time": {"t_end": t_end, "dt_initial": 2e-4}, "solver": solver,
            "output": {"vtk": False, "progress": 0.0}, "plugins": {"coulomb": {"jacobian": "matrix_free"}}}


def linearisation(sim):
    scene = sim.scene
    q = scene.q0.copy()
    q[scene.position_dof] += 1e-4 * np.random.default_rng(3).standard_normal(int(scene.position_dof.sum()))
    step = StepContext(t_old=0.0, dt=1e-3, q_old=scene.q0, v_old=np.zeros(scene.ndof))
    return q, step


def test_transpose_of_the_action_is_the_dense_transpose():
    sim = Simulation(case_from_dict(raw_case()), echo=False)
    assembler = sim.assembler
    assert assembler.matrix_free and assembler.action_symmetric
    q, step = linearisation(sim)
    n = assembler.n_free
    dense = np.column_stack([assembler.jacobian_action(q, step, e) for e in np.eye(n)])
    x = np.random.default_rng(4).standard_normal(n)
    transposed = assembler.jacobian_action_transpose(q, step, x)
    assert np.linalg.norm(transposed - dense.T @ x) <= 1e-7 * np.linalg.norm(dense.T @ x)
    # The row scales differ (force rows against twist rows) but Coulomb touches positions only,
    # so here the scaled part is itself symmetric; the rule does not rely on it.
    assert np.linalg.norm(dense - dense.T) <= 1e-7 * np.linalg.norm(dense)


def test_a_term_without_a_declared_symmetric_action_refuses_the_transpose(monkeypatch):
    from gossamer_plugins.coulomb.term import Coulomb

    monkeypatch.setattr(Coulomb, "action_symmetric", False)
    sim = Simulation(case_from_dict(raw_case()), echo=False)
    q, step = linearisation(sim)
    with pytest.raises(PluginError, match="action_symmetric"):
        sim.assembler.jacobian_action_transpose(q, step, np.ones(sim.assembler.n_free))


def test_trust_region_newton_reaches_the_line_search_states():
    """newtontr needs J^T; it solves the same backward-Euler equations, so the states agree to the tolerance."""
    plain = Simulation(case_from_dict(raw_case()), echo=False)
    summary_plain = plain.run()
    trust = Simulation(case_from_dict(raw_case("newtontr")), echo=False)
    summary_trust = trust.run()
    assert summary_plain["status"] == summary_trust["status"] == "finished"
    assert summary_plain["steps"] == summary_trust["steps"]
    # ftol = 1e-10 of the weight per step; ten steps: nodes agree to well below a micrometre.
    x_plain = plain.scene.positions(plain.integrator.q)
    x_trust = trust.scene.positions(trust.integrator.q)
    assert np.abs(x_plain - x_trust).max() < 1e-8
