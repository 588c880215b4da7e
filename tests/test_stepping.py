"""Adaptive backward-Euler stepping: rejection, recovery, growth, failure below dt_min."""

import csv
import json

import numpy as np
import pytest

import loads
from gossamer import build_scene, case_from_dict
from gossamer.core.registry import plugin_manager
from gossamer.drivers.simulation import Simulation
from gossamer.solve.newton import left_newton_basin
from gossamer.solve.stepping import NewtonController, PaperController, predicted_state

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
    c = NewtonController({"target_iterations": 4, "target_linear_iterations": 0, "target_linear_until": 0.0, "dt_max": 0.1})
    assert c.accepted(1e-3, 1) == pytest.approx(2e-3)
    assert c.accepted(1e-3, 16) == pytest.approx(0.5e-3)
    assert c.accepted(0.09, 1) == 0.1
    assert c.rejected(1e-3) == pytest.approx(2.5e-4)
    assert c.accepted(1e-3, 1, 500) == pytest.approx(2e-3)  # GMRES iterations not counted


def test_newton_controller_counts_gmres_iterations_per_newton_iteration_when_asked():
    c = NewtonController({"target_iterations": 4, "target_linear_iterations": 5, "target_linear_until": 0.0, "dt_max": 0.1})
    assert c.accepted(1e-3, 4, 20) == pytest.approx(1e-3)      # 5 per Newton iteration: on target
    assert c.accepted(1e-3, 4, 80) == pytest.approx(0.5e-3)    # 20 per Newton iteration: sqrt(1/4)
    assert c.accepted(1e-3, 4, 45) == pytest.approx(1e-3 * (20 / 45) ** 0.5)
    assert c.accepted(1e-3, 1, 1) == pytest.approx(2e-3)       # both easy: the x 2 cap
    assert c.accepted(1e-3, 16, 16) == pytest.approx(0.5e-3)   # Newton the harder one
    assert c.accepted(1e-3, 2, 0) == pytest.approx(1e-3 * 2 ** 0.5)  # direct solves: Newton alone


def test_newton_controller_stops_counting_gmres_iterations_after_target_linear_until():
    c = NewtonController({"target_iterations": 4, "target_linear_iterations": 5, "target_linear_until": 1e-3,
                          "dt_max": 0.1})
    assert c.accepted(1e-4, 4, 80, t=5e-4) == pytest.approx(0.5e-4)  # before: 20 per Newton iteration halve dt
    assert c.accepted(1e-4, 4, 80, t=1e-3) == pytest.approx(0.5e-4)  # at the hand-over time still counted
    assert c.accepted(1e-4, 4, 80, t=2e-3) == pytest.approx(1e-4)    # after: Newton's 4 of 4 alone
    assert c.accepted(1e-4, 1, 80, t=2e-3) == pytest.approx(2e-4)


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


def predictor_scene(fixed_nodes=()):
    raw = {"threads": {"count": 3, "nodes": 6, "length": 0.05, "spacing": 5e-3}, "air": {},
           "constraints": {"fixed_nodes": list(fixed_nodes)}}
    return build_scene(case_from_dict(raw))


def moving_state(scene, seed=3):
    rng = np.random.default_rng(seed)
    q_old = scene.q0 + 1e-3 * rng.standard_normal(scene.ndof)
    v_old = 0.5 * rng.standard_normal(scene.ndof)
    return q_old, v_old


def edge_lengths_of(scene, q):
    x = scene.positions(q)
    return np.linalg.norm(x[scene.edge_nodes[:, 1]] - x[scene.edge_nodes[:, 0]], axis=1)


def test_velocity_and_previous_predictors_keep_their_definitions():
    scene = predictor_scene(fixed_nodes=[0])
    q_old, v_old = moving_state(scene)
    dt = 1e-2
    expected = q_old + dt * v_old
    expected[scene.fixed] = q_old[scene.fixed]
    assert np.array_equal(predicted_state(scene, q_old, v_old, dt, "velocity"), expected)
    assert np.array_equal(predicted_state(scene, q_old, v_old, dt, "previous"), q_old)


def test_edge_lengths_predictor_restores_every_edge_along_its_predicted_direction():
    scene = predictor_scene()
    q_old, v_old = moving_state(scene)
    dt = 1e-2  # moves of ~5 mm against edges of ~8 mm: straight-line guesses stretch the edges by tens of percent
    straight = predicted_state(scene, q_old, v_old, dt, "velocity")
    guess = predicted_state(scene, q_old, v_old, dt, "edge_lengths")
    old = edge_lengths_of(scene, q_old)
    assert np.max(np.abs(edge_lengths_of(scene, straight) / old - 1.0)) > 0.1
    np.testing.assert_allclose(edge_lengths_of(scene, guess), old, rtol=1e-12)

    def directions(q):
        x = scene.positions(q)
        edge = x[scene.edge_nodes[:, 1]] - x[scene.edge_nodes[:, 0]]
        return edge / np.linalg.norm(edge, axis=1)[:, None]

    np.testing.assert_allclose(directions(guess), directions(straight), atol=1e-12)
    np.testing.assert_array_equal(scene.positions(guess)[0], scene.positions(straight)[0])  # the spider moves as before
    np.testing.assert_array_equal(scene.thetas(guess), scene.thetas(straight))  # twists too


def test_edge_lengths_predictor_holds_fixed_nodes():
    scene = predictor_scene(fixed_nodes=[0, 6])
    q_old, v_old = moving_state(scene)
    guess = predicted_state(scene, q_old, v_old, 1e-2, "edge_lengths")
    np.testing.assert_array_equal(guess[scene.fixed], q_old[scene.fixed])
    np.testing.assert_array_equal(scene.positions(guess)[[0, 6]], scene.positions(q_old)[[0, 6]])


def understated_attempt(divergence_factor, tmp_path):
    raw = {**BASE, "plugins": {"extra": ["understated_spring"]},
           "solver": {"max_iterations": 4, "divergence_factor": divergence_factor}}
    sim = Simulation(case_from_dict(raw), tmp_path, manager=MANAGER, echo=False)
    _, record, _ = sim.integrator.attempt(1e-3)
    return record


def test_divergence_factor_rejects_a_step_whose_residual_grows(tmp_path):
    # Each update overshoots 20-fold: the residual grows about 19 times per iteration.
    stopped = understated_attempt(10.0, tmp_path / "stopped")
    assert not stopped.accepted
    assert stopped.reason == "DIVERGED_DTOL" and stopped.iterations == 2
    ran_on = understated_attempt(0.0, tmp_path / "ran_on")
    assert not ran_on.accepted
    assert ran_on.reason == "DIVERGED_MAX_IT" and ran_on.iterations == 4


def test_divergence_factor_leaves_converging_steps_alone(tmp_path):
    raw = {**BASE, "solver": {"divergence_factor": 10.0}}
    with_test = Simulation(case_from_dict(raw), tmp_path / "with", manager=MANAGER, echo=False).run()
    without = Simulation(case_from_dict(BASE), tmp_path / "without", manager=MANAGER, echo=False).run()
    assert with_test["status"] == without["status"] == "finished"
    assert with_test["rejected_steps"] == without["rejected_steps"]
    assert with_test["newton_iterations"] == without["newton_iterations"]


def first_divergence(residuals, factor=10.0):
    """The Newton iteration at which left_newton_basin stops a solve with these residual max-norms (None: never)."""
    previous = first = np.inf
    for it, residual in enumerate(residuals):
        if it == 0:
            first = residual
        if left_newton_basin(it, residual, previous, first, factor):
            return it
        previous = residual
    return None


def test_divergence_counts_growth_only_while_the_residual_is_above_a_hundredth_of_the_first():
    # S100u at t = 0.27 s, dt = 0.034 s: a tenfold bounce near the tolerance (ftol 1e-5) of a solve that
    # converges on the next iteration at a nearby dt (1.6, 0.23, 1.2e-5, 7e-5, 2.3e-9).
    assert first_divergence([1.4, 0.31, 1.7e-5, 2.5e-4]) is None
    # A whipping failure at t = 8.3e-4 s: the residual climbs back to a third of the first.
    assert first_divergence([448.0, 6.8, 3.1, 166.0, 13.9]) == 3
    # The understated spring's overshoot (about 19 times per iteration) from the second iteration on.
    assert first_divergence([1.0, 19.0, 361.0]) == 2
    assert first_divergence([1.0, 19.0, 361.0], factor=0.0) is None
    assert first_divergence([1.0, 1e-3, 1.1e-2]) == 2             # just above the floor
    assert first_divergence([1.0, 1e-4, 9e-3]) is None            # just below it
