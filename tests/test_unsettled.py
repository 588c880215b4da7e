"""benchmarks/unsettled.py: a terminal solve marched on in time from where it stopped."""

import numpy as np
import pytest

from benchmarks.unsettled import main, march_on, statistics
from gossamer import case_from_dict
from gossamer.drivers.simulation import Simulation
from gossamer.drivers.terminal import TerminalSolver

RAW = {"threads": {"count": 2, "nodes": 10, "length": 0.5}, "charge": {"total": 2.5e-9, "distribution": "tip"},
       "air": {}, "field": {"model": "uniform", "E0": 7.41e3}, "time": {"mode": "terminal"},
       "output": {"vtk": False, "progress": 0.0}}


def test_a_converged_state_marched_on_stays_where_it_is():
    """From a terminal state the march is a rigid translation: every measure stays at the solve's value."""
    sim = Simulation(case_from_dict(RAW), None, echo=False)
    solver = TerminalSolver(sim)
    assert solver.solve().converged
    summary_v = sim.integrator.v[2]
    marched = march_on(sim, solver, 0.5, 6, say=lambda line: None)
    m = marched["measures"]
    assert m["v_bar"].size == 6 and marched["x"].shape == (6, sim.scene.n_nodes, 3)
    assert np.allclose(m["v_bar"], m["v_bar"][0], rtol=1e-7)
    assert np.all(m["velocity_mismatch"] < 1e-6)
    assert marched["v"][-1][0, 2] == pytest.approx(summary_v, rel=1e-7)
    assert np.allclose(np.diff(marched["t"]), 0.5)
    stats = statistics(m, 2)
    assert stats["tip_spread"]["min"] <= stats["tip_spread"]["mean"] <= stats["tip_spread"]["max"]
    assert stats["v_bar"]["halves"][0] == pytest.approx(stats["v_bar"]["halves"][1], rel=1e-7)


def test_statistics_of_a_drifting_measure_show_it_in_the_halves():
    stats = statistics({"v_bar": np.arange(10.0)}, 2)["v_bar"]
    assert stats == {"mean": 5.5, "min": 2.0, "max": 9.0, "halves": [3.5, 7.5]}


def test_the_command_prints_the_statistics_and_saves_the_steps(tmp_path, capsys):
    case = tmp_path / "case.toml"
    case.write_text('[threads]\ncount = 2\nnodes = 10\n[charge]\ntotal = 2.5e-9\n[air]\n'
                    '[field]\nmodel = "uniform"\nE0 = 7410.0\n')
    assert main([str(case), "--dt", "0.5", "--steps", "4", "--skip", "1", "--save", str(tmp_path / "s.npz")]) == 0
    out = capsys.readouterr().out
    assert out.startswith("terminal solve (") and "terminal state after" in out
    assert out.count("\nstep ") == 4 and "v_bar              mean" in out
    assert np.load(tmp_path / "s.npz")["x"].shape[0] == 4
