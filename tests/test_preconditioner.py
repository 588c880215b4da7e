"""The lean preconditioner of Newton-Krylov solves and its fallback to the full one.

The lean LU leaves out the Coulomb near pairs between two threads; the
operator keeps them, so only GMRES's iteration count may change, and a solve
whose GMRES fails on the lean LU goes on with the full one (as does a run's
first step, where the threads fly apart). Tolerance of the
state comparison: as in tests/test_coulomb_modes.py (ftol = 1e-10 moves nodes
by < 1e-9 m per step; over ~40 steps the paths agree to ~1e-7 m).
"""

from __future__ import annotations

import numpy as np
import pytest

from gossamer import case_from_dict
from gossamer.solve.assembler import Assembler
from gossamer.drivers.simulation import Simulation
from gossamer.testing import scene_for
from gossamer.solve import newton
from gossamer_plugins.coulomb.term import Coulomb
from gossamer_plugins.rod.term import ElasticRod


def raw_case(preconditioner="lean", distribution="uniform", jacobian="matrix_free", fallback="auto"):
    return {"threads": {"count": 3, "nodes": 30, "length": 0.5},
            "charge": {"total": 7.5e-9, "distribution": distribution}, "air": {}, "field": {"model": "morley"},
            # The same step rule with and without the fallback (without it, the automatic settings would take
            # the rule of crowded starts: tests/test_settings.py).
            "time": {"t_end": 0.3, "dt_initial": 1e-4, "controller": "paper"},
            "solver": {"ftol": 1e-10, "preconditioner": preconditioner, "fallback": fallback, "max_iterations": 25,
                       "divergence_factor": 0.0},
            "output": {"vtk": False, "progress": 0.0}, "plugins": {"coulomb": {"jacobian": jacobian}}}


@pytest.mark.parametrize("spider_layers", [0, 1, 2])
def test_lean_preconditioner_leaves_out_exactly_the_near_pairs_between_threads(spider_layers):
    scene = scene_for({"threads": {"count": 4, "nodes": 6, "length": 0.05, "spacing": 5e-3},
                       "charge": {"total": 2e-9, "distribution": "uniform", "spider_in_coulomb": True},
                       "field": {"model": "uniform"}})
    coulomb = Coulomb(scene, {"jacobian": "matrix_free", "near_nodes": 1, "near_across": 1,
                              "spider_layers": spider_layers})
    dropped = coulomb.lean_dropped(0)
    threads = scene.node_thread[coulomb.pair]
    along = (coulomb.pair - 1) % scene.nodes_per_thread                       # position along the thread
    crowd = (along < spider_layers).all(axis=1)
    across = (threads[:, 0] >= 0) & (threads[:, 1] >= 0) & (threads[:, 0] != threads[:, 1]) & ~crowd
    assert across.any() and (~across).any()            # both kinds are present
    # Every pair of the spider's crowd is in the near block (4 threads, 6 pairs of threads per layer pair).
    assert np.count_nonzero(crowd & (threads[:, 0] != threads[:, 1])) == 6 * spider_layers ** 2
    np.testing.assert_array_equal(dropped, across)
    assert coulomb.lean_dropped(1) is None             # the far block has no COO Jacobian

    assembler = Assembler(scene, [ElasticRod(scene), coulomb])
    assert assembler.lean_keep.sum() == assembler.n_values - 36 * across.sum()   # 6 x 6 per pair stencil
    assert assembler.lean_keep[: assembler.n_free].all()                        # inertia stays
    exact = Assembler(scene, [ElasticRod(scene), Coulomb(scene, {"jacobian": "exact"})])
    assert exact.lean_keep is None                     # nothing to leave out without the action


def run(preconditioner, squeeze_lean=False, fallback="auto", spacing=None):
    raw = raw_case(preconditioner, fallback=fallback)
    if spacing is not None:
        raw["threads"]["spacing"] = spacing
    sim = Simulation(case_from_dict(raw), echo=False)
    if squeeze_lean:  # GMRES on the lean LU gets one iteration: every solve must fall back
        sim.solver.snes.getKSP().setTolerances(max_it=1)
    summary = sim.run()
    assert summary["status"] == "finished", summary["message"]
    return sim, summary


def test_lean_and_full_preconditioners_reach_the_same_states():
    full_sim, full = run("full")
    assert full_sim.solver.P_lean is None and full["preconditioner_fallbacks"] == 0
    n3 = 3 * full_sim.scene.n_nodes
    for squeeze in (False, True):
        sim, lean = run("lean", squeeze_lean=squeeze)
        assert sim.solver.has_lean
        assert np.max(np.abs(sim.integrator.q[:n3] - full_sim.integrator.q[:n3])) < 1e-6
        assert lean["steps"] == full["steps"] and lean["rejected_steps"] == full["rejected_steps"]
        if squeeze:
            # The first step is solved on the full LU; every later solve failed on the lean LU at its
            # first GMRES and went on with the full one.
            assert lean["preconditioner_fallbacks"] == lean["steps"] - 1
            assert abs(lean["newton_iterations"] - full["newton_iterations"]) <= 2 + lean["steps"]
        else:
            assert lean["preconditioner_fallbacks"] < lean["steps"]
            assert abs(lean["newton_iterations"] - full["newton_iterations"]) <= 2


def test_tip_charge_keeps_the_exact_jacobian_and_one_preconditioner():
    sim = Simulation(case_from_dict(raw_case(distribution="tip", jacobian="auto")), echo=False)
    assert not sim.assembler.matrix_free and sim.solver.P_lean is None
    assert sim.solver.snes_full is sim.solver.snes


def test_without_fallback_a_failed_lean_solve_rejects_the_step():
    raw = raw_case(fallback=False)
    raw["time"].update({"dt_initial": 1e-4, "dt_min": 5e-5})        # one rejection ends the run
    sim = Simulation(case_from_dict(raw), echo=False)
    sim.solver.snes.getKSP().setTolerances(max_it=1)
    summary = sim.run()
    assert summary["status"] == "failed" and summary["steps"] == 0
    assert summary["preconditioner_fallbacks"] == 0
    assert "DIVERGED_LINEAR_SOLVE" in summary["message"]
    assert sim.solver.snes_full is None                               # the full LU was never built


def test_without_fallback_lean_reaches_the_full_states_where_gmres_never_fails():
    # Threads 0.3 mm apart: at the default 0.1 mm the lean LU's first step is marginal (534-774 GMRES
    # iterations against the full LU's 264, and whether one step is rejected depends on the rounding,
    # which the compiled kernels' vector width changes).
    full_sim, full = run("full", spacing=3e-4)
    sim, lean = run("lean", fallback=False, spacing=3e-4)
    assert lean["steps"] == full["steps"] and full["rejected_steps"] == lean["rejected_steps"] == 0
    n3 = 3 * full_sim.scene.n_nodes
    assert np.max(np.abs(sim.integrator.q[:n3] - full_sim.integrator.q[:n3])) < 1e-6


def test_a_lean_mask_of_the_wrong_length_is_a_plugin_error():
    from gossamer import PluginError

    scene = scene_for({"threads": {"count": 2, "nodes": 6, "length": 0.05, "spacing": 5e-3},
                       "charge": {"total": 2e-9, "distribution": "uniform"}, "field": {"model": "uniform"}})

    class BadMask(Coulomb):
        def lean_dropped(self, index):
            return np.ones(3, dtype=bool) if index == 0 else None

    term = BadMask(scene, {"jacobian": "matrix_free"})
    with np.testing.assert_raises_regex(PluginError, r"lean_dropped\(0\) returned shape \(3,\), expected"):
        Assembler(scene, [ElasticRod(scene), term])


def test_fallback_stops_where_the_full_lu_costs_more_than_fallback_max_cost_lean_ones(monkeypatch):
    sim = Simulation(case_from_dict(raw_case()), echo=False)
    sim.solver.full_snes()
    work = sim.solver.factor_work
    ratio = work["full"] / work["lean"]
    assert ratio > 1.0                                   # the cross-thread pairs fill the full LU
    for max_cost, pays in ((2.0 * ratio, True), (0.5 * ratio, False)):
        sim.solver.fallback_max_cost = max_cost
        assert sim.solver.fallback_pays is pays

    raw = raw_case()
    raw["time"].update({"dt_initial": 1e-4, "dt_min": 5e-5})        # one rejection ends the run
    monkeypatch.setattr(newton, "FALLBACK_MAX_COST", 0.5 * ratio)
    sim = Simulation(case_from_dict(raw), echo=False)
    sim.solver.snes.getKSP().setTolerances(max_it=1)                 # every lean solve fails
    summary = sim.run()
    # The first step is solved on the full LU; the second fails on the lean one and, the full LU
    # being too dear, is rejected instead of falling back.
    assert summary["status"] == "failed" and summary["steps"] == 1
    assert summary["preconditioner_fallbacks"] == 0
    assert "DIVERGED_LINEAR_SOLVE" in summary["message"]
