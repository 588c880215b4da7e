"""The near-field Coulomb Jacobian changes the Newton path, not the answer."""

import numpy as np
import pytest

from gossamer import case_from_dict
from gossamer.simulation import Simulation


def run(mode, ftol):
    raw = {"threads": {"count": 3, "nodes": 30, "length": 0.5},
           "charge": {"total": 7.5e-9, "distribution": "uniform"}, "air": {}, "field": {"model": "morley"},
           "time": {"t_end": 0.3}, "solver": {"ftol": ftol}, "output": {"vtk": False, "progress": 0.0},
           "plugins": {"coulomb": {"jacobian": mode}}}
    sim = Simulation(case_from_dict(raw), echo=False)
    summary = sim.run()
    assert summary["status"] == "finished", summary["message"]
    return sim, summary


@pytest.mark.slow
def test_near_and_exact_coulomb_jacobians_reach_the_same_states():
    sim, exact = run("exact", 1e-10)
    q_exact = sim.integrator.q.copy()
    sim_near, near = run("near", 1e-10)
    near_term = next(t for t in sim_near.terms if t.name == "coulomb")
    assert 0 < near_term.n_near < len(near_term.pair)  # the far pairs really left the Jacobian
    # Same residual, same tolerance: the states differ by what the tolerance allows. The spider's
    # weight is 1e-5 N and the softest stiffness here ~1e-6 N/m (drag / dt), so ftol = 1e-10 moves
    # nodes by < 1e-9 m per step; over ~40 steps the paths agree to ~1e-7 m.
    n3 = 3 * sim.scene.n_nodes
    assert np.max(np.abs(sim_near.integrator.q[:n3] - q_exact[:n3])) < 1e-6
    assert near["steps"] == exact["steps"]
    # Inexact Newton: a few more iterations, never many more.
    assert exact["newton_iterations"] <= near["newton_iterations"] <= 2 * exact["newton_iterations"]
