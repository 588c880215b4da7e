"""Adaptive backward-Euler stepping: rejection, recovery, growth, failure below dt_min."""

import csv
import json

import numpy as np
import pytest

import loads
from gossamer import case_from_dict
from gossamer.plugins import plugin_manager
from gossamer.simulation import Simulation
from gossamer.stepping import NewtonController, PaperController

MANAGER = plugin_manager(extra_plugins=[loads])

BASE = {"threads": {"count": 1, "nodes": 5, "length": 0.05}, "air": {},
        "time": {"t_end": 0.6, "dt_initial": 1e-3, "dt_max": 0.1},
        "output": {"every": 0.05, "progress": 0.0}}


def history(path):
    with open(path) as f:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]


def with_failures(**window):
    raw = {**BASE, "plugins": {"extra": ["failing_force"], "failing_force": window}}
    return case_from_dict(raw)


def test_paper_controller_rule():
    c = PaperController({"factor": 10.0, "grow_after": 10, "dt_max": 0.1})
    dt = 1e-4
    for _ in range(9):
        dt = c.accepted(dt, 3)
    assert dt == 1e-4
    assert c.accepted(dt, 3) == pytest.approx(1e-3)  # tenth good step grows dt tenfold
    assert c.rejected(1e-3) == pytest.approx(1e-4)
    for _ in range(50):
        dt = c.accepted(dt, 3)
    assert dt == 0.1  # never above dt_max


def test_newton_controller_is_smooth_and_capped():
    c = NewtonController({"target_iterations": 4, "target_linear_iterations": 0, "dt_max": 0.1})
    assert c.accepted(1e-3, 1) == pytest.approx(2e-3)
    assert c.accepted(1e-3, 16) == pytest.approx(0.5e-3)
    assert c.accepted(0.09, 1) == 0.1
    assert c.rejected(1e-3) == pytest.approx(2.5e-4)
    assert c.accepted(1e-3, 1, 500) == pytest.approx(2e-3)  # GMRES iterations not counted


def test_newton_controller_counts_gmres_iterations_per_newton_iteration_when_asked():
    c = NewtonController({"target_iterations": 4, "target_linear_iterations": 5, "dt_max": 0.1})
    assert c.accepted(1e-3, 4, 20) == pytest.approx(1e-3)      # 5 per Newton iteration: on target
    assert c.accepted(1e-3, 4, 80) == pytest.approx(0.5e-3)    # 20 per Newton iteration: sqrt(1/4)
    assert c.accepted(1e-3, 4, 45) == pytest.approx(1e-3 * (20 / 45) ** 0.5)
    assert c.accepted(1e-3, 1, 1) == pytest.approx(2e-3)       # both easy: the x 2 cap
    assert c.accepted(1e-3, 16, 16) == pytest.approx(0.5e-3)   # Newton the harder one
    assert c.accepted(1e-3, 2, 0) == pytest.approx(1e-3 * 2 ** 0.5)  # direct solves: Newton alone


def test_forced_newton_failure_shrinks_dt_then_dt_grows_back(tmp_path):
    case = with_failures(t_start=0.1, t_stop=0.2, dt_limit=2e-3)
    summary = Simulation(case, tmp_path, manager=MANAGER, echo=False).run()
    assert summary["status"] == "finished"
    assert summary["rejected_steps"] >= 1
    assert summary["t_end"] == pytest.approx(0.6)
    rows = history(tmp_path / "history.csv")
    window = [r for r in rows if 0.1 <= r["t"] <= 0.2]
    assert window and max(r["dt"] for r in window) <= 2e-3
    late = [r["dt"] for r in rows if r["t"] > 0.3]
    assert max(late) > 1e-2  # grown back by orders of magnitude after the window
    assert sum(r["rejected"] for r in rows) == summary["rejected_steps"]


def test_run_below_dt_min_stops_with_a_diagnostic_and_keeps_output(tmp_path):
    case = with_failures(t_start=0.1, t_stop=10.0, dt_limit=0.0)
    summary = Simulation(case, tmp_path, manager=MANAGER, echo=False).run()
    assert summary["status"] == "failed"
    message = summary["message"]
    for fragment in ("no convergence at t=", "dt=", "residual", "dt_min", "failing_force"):
        assert fragment in message, message
    saved = json.loads((tmp_path / "summary.json").read_text())
    assert saved["status"] == "failed" and saved["t_end"] < 0.1 + 1e-12
    rows = history(tmp_path / "history.csv")
    assert rows[-1]["t"] == pytest.approx(saved["t_end"])
    assert (tmp_path / "threads.pvd").exists() and len(list((tmp_path / "frames").glob("*.vtu"))) >= 2


def test_steps_end_exactly_at_t_end_and_dt_reaches_the_cap(tmp_path):
    summary = Simulation(case_from_dict(BASE), tmp_path, echo=False).run()
    assert summary["t_end"] == pytest.approx(0.6, rel=1e-12)
    assert summary["dt_max_used"] == pytest.approx(0.1)
    rows = history(tmp_path / "history.csv")
    assert np.all(np.diff([r["t"] for r in rows]) > 0)
