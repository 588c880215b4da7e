"""The direct terminal-state solve (time.mode = "terminal", gossamer.drivers.terminal; docs/terminal.md)."""

import csv
import json
import subprocess
import sys

import numpy as np
import pytest

from gossamer import CaseError, ForceTerm, build_scene, case_from_dict, hookimpl, load_case
from gossamer.apps.cli import main as cli_main
from gossamer.io.vtk import read_collection
from gossamer.core.registry import plugin_manager
from gossamer.drivers.simulation import Simulation
from tiny import tiny_case

MU, R_T, RHO, L_T, M_S, R_S, Q_S, G = 18.37e-6, 300e-9, 1200.0, 0.5, 1e-6, 1e-3, 3e-12, 9.81
QUIET = {"vtk": False, "progress": 0.0}


def eta_parallel(length=L_T):
    return 2 * np.pi * MU / (np.log(length / R_T) - 0.5)


def raw_case(field, charge=1.5e-9, distribution="tip", count=1, nodes=100, mode="terminal", **sections):
    raw = {"threads": {"count": count, "nodes": nodes, "length": L_T},
           "charge": {"total": charge, "distribution": distribution},
           "air": {}, "field": field, "time": {"mode": mode}, "output": dict(QUIET)}
    for name, values in sections.items():
        raw.setdefault(name, {}).update(values)
    return raw


def solve(raw, out=None, manager=None):
    sim = Simulation(case_from_dict(raw), out, manager=manager, echo=False)
    return sim, sim.run()


@pytest.mark.parametrize("field, E0", [({"model": "uniform", "E0": 1.0e4}, 1.0e4),
                                       ({"model": "morley"}, 7.41e3)])
@pytest.mark.parametrize("distribution", ["tip", "uniform"])
def test_single_thread_terminal_velocity_is_the_closed_form(field, E0, distribution):
    """One vertical thread: (Q_t + Q_s) E0 = (m_s + m_t) g + (eta_par l_t + 6 pi mu r_s) v_t, exactly
    (each Voronoi length is dragged along the vertical tangent); the Morley case is solved in its
    far field E0 = 7.41 kV/m. No transient is left, so the agreement is to the solve's tolerance."""
    sim, summary = solve(raw_case(field, distribution=distribution))
    assert summary["status"] == "finished", summary["message"]
    m_t = RHO * np.pi * R_T ** 2 * L_T
    v_t = ((1.5e-9 + Q_S) * E0 - (M_S + m_t) * G) / (eta_parallel() * L_T + 6 * np.pi * MU * R_S)
    assert summary["terminal_velocity"] == pytest.approx(v_t, rel=1e-8)
    assert summary["steady"] and summary["terminal"]["converged"]
    assert summary["terminal"]["velocity_mismatch"] <= 1e-9
    tips = sim.scene.positions(sim.integrator.q)[sim.scene.tip_nodes]
    assert np.max(np.hypot(tips[:, 0], tips[:, 1])) < 1e-9  # the thread stays vertical
    assert summary["tip_spread"] < 1e-9


def march_reference(distribution, t_end):
    """March two 20-node threads in the uniform far field from rest; summary and final state."""
    raw = raw_case({"model": "uniform", "E0": 7.41e3}, 2.5e-9, distribution, count=2, nodes=20, mode="march",
                   time={"t_end": t_end})
    sim, summary = solve(raw)
    assert summary["status"] == "finished", summary["message"]
    return summary


@pytest.mark.parametrize("distribution, t_end", [("tip", 4.0), ("uniform", 8.0)])
def test_terminal_state_is_where_a_march_ends(distribution, t_end):
    """Two threads, N_t = 20, Q_t = 2.5 nC: the terminal solve of the Morley case against a march in
    its uniform far field, long enough that v_z is steady (checked by the march's own criterion)."""
    march = march_reference(distribution, t_end)
    assert march["steady"]
    _, terminal = solve(raw_case({"model": "morley"}, 2.5e-9, distribution, count=2, nodes=20))
    assert terminal["status"] == "finished", terminal["message"]
    assert terminal["mode"] == "terminal" and march["mode"] == "march"
    assert terminal["terminal_velocity"] == pytest.approx(march["terminal_velocity"], rel=1e-3)
    assert terminal["tip_spread"] == pytest.approx(march["tip_spread"], rel=1e-2)
    assert terminal["cone_half_angle"] == pytest.approx(march["cone_half_angle"], rel=1e-2)
    for key in ("v_bar", "F_l_bar", "F_v_bar", "YI_bar", "E0", "W_s"):
        assert terminal[key] == pytest.approx(march[key], rel=1e-3), key
    # Every observable a march reports is in the terminal summary too.
    assert set(march) <= set(terminal)
    # The steady balance holds: the terms' z forces cancel (relative to the weight).
    assert terminal["force_imbalance"] < 1e-6


def test_a_terminal_solve_started_from_a_march_ends_where_the_solve_from_rest_does():
    """terminal.start = "march": the case marched for march_time in its far field, put back at the spider's
    start position, then solved; the same terminal state as from rest, to the terminal tolerance."""
    def raw(start):
        return raw_case({"model": "morley"}, 2.5e-9, "uniform", count=2, nodes=20,
                        terminal={"start": start, "march_time": 2.0})

    (_, rest), (sim, marched) = solve(raw("rest")), solve(raw("march"))
    assert rest["status"] == marched["status"] == "finished", marched["message"]
    start = marched["terminal"]
    assert start["start"] == "march" and start["start_converged"] and start["start_time"] == pytest.approx(2.0)
    assert start["start_steps"] > 0 and start["start_newton_iterations"] >= start["start_steps"]
    assert "start_steps" not in rest["terminal"]
    # The march's 2 s leave v_z 0.41 % from the terminal one; the solve does the rest, and both end in
    # Newton's quadratic convergence: measured 1.4e-15 apart in v_z and 2.4e-14 in the tip spread.
    assert marched["terminal_velocity"] == pytest.approx(rest["terminal_velocity"], rel=1e-13)
    assert marched["tip_spread"] == pytest.approx(rest["tip_spread"], rel=5e-13)
    assert marched["final_position"] == pytest.approx(sim.scene.q0[:3].tolist(), abs=1e-12)


def test_a_march_start_that_fails_starts_the_solve_from_where_it_stopped(monkeypatch):
    from gossamer.drivers.terminal import start_from_march
    from gossamer.solve.stepping import Integrator, StepFailure, StepRecord

    advance = Integrator.advance

    def failing(self, dt_limit):
        if self.t > 0.05:
            raise StepFailure(self.t, self.dt, StepRecord(self.t, self.dt, False, 7, 0, "DIVERGED_MAX_IT", 1.0))
        return advance(self, dt_limit)

    monkeypatch.setattr(Integrator, "advance", failing)
    sim = Simulation(case_from_dict(raw_case({"model": "morley"}, 2.5e-9, count=2, nodes=20,
                                             terminal={"start": "march"})), None, echo=False)
    started = start_from_march(sim)
    assert not started["start_converged"] and "DIVERGED_MAX_IT" in started["start_message"]
    assert 0.05 < started["start_time"] < 30.0 and sim.integrator.t == 0.0
    x = sim.scene.positions(sim.integrator.q)
    assert np.array_equal(x[0], sim.scene.positions(sim.scene.q0)[0])   # put back at the spider's start
    assert np.abs(x - sim.scene.positions(sim.scene.q0)).max() > 1e-6  # but not the start state


def test_summary_frame_and_table_written_by_gossamer_run(tmp_path, capsys):
    """`gossamer run CASE --set time.mode="terminal"`: summary.json, case.toml, terminal.csv, one frame."""
    case = tmp_path / "tiny.toml"
    case.write_text(tiny_case(count=2, nodes=6))
    out = tmp_path / "run"
    assert cli_main(["run", str(case), "--out", str(out), "--quiet", "--set", 'time.mode="terminal"']) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert f"terminal state in {summary['steps']} pseudo-time steps" in capsys.readouterr().out
    assert summary["status"] == "finished" and summary["mode"] == "terminal"
    assert summary["steps"] > 0 and summary["newton_iterations"] >= summary["steps"]
    assert summary["wall_time"] > 0 and summary["terminal"]["converged"]
    assert summary["terminal"]["velocity_mismatch"] <= summary["terminal"]["tolerance"]
    assert summary["terminal"]["velocity_change"] <= summary["terminal"]["tolerance"]
    # v_bar = mu v_t n_t l_t / (Q_t E0 - W_s) with the Morley far field (paper, Eq. normV).
    v = summary["terminal_velocity"]
    assert summary["v_bar"] == pytest.approx(MU * v * 2 * 0.05 / (1e-9 * 7.41e3 - M_S * G), rel=1e-12)
    assert summary["final_velocity"][2] == v
    resolved = load_case(out / "case.toml")
    assert resolved["time"]["mode"] == "terminal" and resolved.case_id == summary["case_id"]
    rows = (out / "terminal.csv").read_text().splitlines()
    assert rows[0].startswith("step,t,dt") and len(rows) - 1 == summary["steps"] + summary["rejected_steps"]
    frames = read_collection(out / "threads.pvd")
    assert len(frames) == 1 and frames[0][1].exists()


def test_a_sweep_runs_terminal_cases(tmp_path):
    """`gossamer sweep` runs Simulation per case: terminal mode needs nothing of its own there."""
    (tmp_path / "tiny.toml").write_text(tiny_case(count=2, nodes=6, vtk=False))
    sweep = tmp_path / "t.sweep.toml"
    sweep.write_text('[sweep]\nbase = "tiny.toml"\nmode = "product"\n[sweep.parameters]\n'
                     '"charge.total" = [2.0e-9, 4.0e-9]\n[sweep.set]\n"time.mode" = "terminal"\n')
    done = subprocess.run([sys.executable, "-m", "gossamer.apps.cli", "sweep", str(sweep), "--out",
                           str(tmp_path / "out"), "--quiet"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    summaries = [json.loads(p.read_text()) for p in (tmp_path / "out" / "cases").glob("*/summary.json")]
    assert len(summaries) == 2
    assert all(s["mode"] == "terminal" and s["status"] == "finished" for s in summaries)
    v = sorted(s["terminal_velocity"] for s in summaries)
    assert 0 < v[0] < v[1]  # twice the charge flies faster
    table = (tmp_path / "out" / "results.csv").read_text()
    header = table.splitlines()[0].split(",")
    assert "terminal_velocity" in header and "mode" in header and "v_bar" in header


@pytest.mark.parametrize("drop, key", [("field", "field"), ("charge", "charge"), ("air", "air")])
def test_a_case_without_a_terminal_state_is_refused(drop, key):
    raw = raw_case({"model": "uniform", "E0": 1.0e4}, nodes=10)
    del raw[drop]
    with pytest.raises(CaseError) as error:
        Simulation(case_from_dict(raw), None, echo=False)
    assert error.value.key == key
    assert 'time.mode = "march"' in error.value.fix


def test_held_nodes_are_refused():
    raw = raw_case({"model": "uniform", "E0": 1.0e4}, nodes=10, constraints={"fixed_nodes": [0]})
    with pytest.raises(CaseError) as error:
        Simulation(case_from_dict(raw), None, echo=False)
    assert error.value.key == "constraints.fixed_nodes"


class Tether(ForceTerm):
    """A spring pulling the spider to the origin: depends on absolute position."""

    name = "tether"
    automatic = False

    def stencils(self):
        return [self.scene.node_dofs([0])]

    def evaluate(self, q, step, jacobian=True):
        return [(-1e-3 * q[:3][None, :], -1e-3 * np.eye(3)[None] if jacobian else None)]


class TetherPlugin:
    @hookimpl
    def gossamer_register_forces(self, registry):
        registry.add_force(Tether)


def test_a_term_that_is_not_translation_invariant_is_refused():
    manager = plugin_manager(extra_plugins=[TetherPlugin()])
    raw = raw_case({"model": "uniform", "E0": 1.0e4}, nodes=10, plugins={"extra": ["tether"]})
    with pytest.raises(CaseError) as error:
        Simulation(case_from_dict(raw), None, manager=manager, echo=False)
    assert error.value.key == "plugins.tether"
    Tether.translation_invariant = True  # a term may declare itself invariant (this one is not, but is let in)
    try:
        Simulation(case_from_dict(raw), None, manager=manager, echo=False).solver.destroy()
    finally:
        del Tether.translation_invariant


def test_no_convergence_within_max_steps_fails_with_what_it_reached(tmp_path):
    out = tmp_path / "run"
    sim, summary = solve(raw_case({"model": "uniform", "E0": 1.0e4}, nodes=10, terminal={"max_steps": 3}), out)
    assert summary["status"] == "failed" and not summary["steady"]
    assert "terminal.max_steps=3" in summary["message"] and "velocity mismatch" in summary["message"]
    assert summary["steps"] + summary["rejected_steps"] == 3
    saved = json.loads((out / "summary.json").read_text())
    assert saved["status"] == "failed" and saved["message"] == summary["message"]
    assert saved["terminal"]["velocity_mismatch"] > saved["terminal"]["tolerance"]
    assert (out / "case.toml").exists() and (out / "terminal.csv").exists()


def test_a_march_that_halves_neither_measure_for_stall_steps_has_stalled():
    """Stall counts the steps since the mismatch or the residual last fell to half its least value so far; a
    flat or swinging run stops after exactly that many once they span STALL_TIMES relaxation times, a
    converging one never, and 0 never stops."""
    from gossamer.drivers.stall import STALL_TIMES, Stall

    stall = Stall(4)
    assert not any(stall.stalled(k, 1.0, 0.2, 0.5 ** k, 1.0, 0.0) for k in range(30))  # the mismatch halves every step
    assert not any(stall.stalled(k, 1.0, 0.2, 1.0, 0.4 ** k, 0.0) for k in range(30))  # the residual does
    stall = Stall(4)
    flat = [stall.stalled(k, 0.5 + 0.1 * k, 0.2 + 1e-4 * k, 0.02 + 0.005 * (-1) ** k, 1e-4, 0.0) for k in range(6)]
    assert flat == [False, False, False, False, True, True]  # the first sets the mark; four more stall
    assert stall.ranges() == {"pseudo_time": [1, 5], "dt": [0.6, 1.0], "v_z": [0.2001, 0.2005],
                              "velocity_mismatch": [0.015, 0.025], "steady_residual": [1e-4, 1e-4]}
    assert ("last 5 pseudo-time steps (pseudo-time 1 to 5 s, dt 0.6 to 1 s) v_z stayed between 0.2001 and 0.2005"
            in stall.message())
    assert "mismatch between 0.015 and 0.025" in stall.message() and "terminal.stall_steps" in stall.message()
    stall = Stall(4)
    seen = [stall.stalled(k, 1.0, 0.2, m, 1.0, 0.0) for k, m in enumerate([1.0, 0.9, 0.8, 0.7, 0.45, 0.4, 0.3, 0.25, 0.24])]
    assert seen == [False] * 8 + [True]  # each halving (0.45 <= 0.5, 0.2 not yet) starts the count again
    # Mismatch and residual swinging by 10 times out of phase (an unsettled 8-thread march): each trough is
    # no progress on the least value so far, so the count runs on through the swings.
    stall = Stall(4)
    swing = [stall.stalled(k, 1.0, 0.44, (0.3, 0.03)[k % 2], (1.2e-4, 1.5e-3)[k % 2], 0.0) for k in range(7)]
    assert swing == [False, False, False, False, False, True, True]
    stall = Stall(0)
    assert not any(stall.stalled(k, 1.0, 0.2, 1.0, 1.0, 0.0) for k in range(100))
    # After the mark, steps of 1 s span 100 s after 100 of them (the first one's own dt included): with a
    # relaxation time of 100 s / STALL_TIMES that is the first stall.
    stall = Stall(4)
    seen = [stall.stalled(k + 1.0, 1.0, 0.2, 1.0, 1.0, 100.0 / STALL_TIMES) for k in range(102)]
    assert not any(seen[:100]) and seen[100] and seen[101]


def test_a_stalled_march_stops_early_and_says_why(tmp_path, monkeypatch):
    """A pseudo-time step held at 1 ms cannot relax a 2-thread bundle within 5 steps: with no least span
    (STALL_TIMES = 0) the solve stops as stalled after 5 steps without halving, long before
    terminal.max_steps, with the state written. With the default span (20 l_t/|V|, about 30 s here) 30 such
    steps (30 ms) are no stall."""
    import gossamer.drivers.stall as stall_module

    out = tmp_path / "run"
    raw = raw_case({"model": "uniform", "E0": 1.0e4}, 2.5e-9, count=2, nodes=10,
                   terminal={"dt_max": 1e-3, "stall_steps": 5, "stability": False}, time={"dt_initial": 1e-3})
    with monkeypatch.context() as patch:
        patch.setattr(stall_module, "STALL_TIMES", 0.0)
        _, summary = solve(raw, out)
    assert summary["status"] == "failed" and summary["terminal"]["stalled"]
    assert summary["message"].startswith("terminal solve stalled: over the last 5 pseudo-time steps")
    assert 'Fix: start the solve from a march from rest (terminal.start = "march")' in summary["message"]
    assert summary["steps"] < 100 and summary["rejected_steps"] == 0
    saved = json.loads((out / "summary.json").read_text())
    assert saved["terminal"]["stalled"] and saved["message"] == summary["message"]
    with open(out / "terminal.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == summary["steps"]
    mismatch = [float(row["velocity_mismatch"]) for row in rows[-6:]]
    assert min(mismatch[1:]) > 0.5 * mismatch[0]  # what the message claims, in the table
    window = saved["terminal"]["stall_window"]
    assert window["velocity_mismatch"] == [min(mismatch[1:]), max(mismatch[1:])]
    assert window["dt"] == [1e-3, 1e-3]  # held at terminal.dt_max: why nothing relaxes
    assert window["v_z"] == [min(float(r["vz"]) for r in rows[-5:]), max(float(r["vz"]) for r in rows[-5:])]
    # The same solve without the early stop, or with the default least span, goes on to terminal.max_steps.
    for stall_steps in (0, 5):
        raw["terminal"].update(stall_steps=stall_steps, max_steps=30)
        _, full = solve(raw)
        assert full["status"] == "failed" and "terminal.max_steps" in full["message"]
        assert not full["terminal"]["stalled"] and full["terminal"]["stall_window"] is None


def test_newton_failure_below_dt_min_fails_cleanly(tmp_path):
    """One Newton iteration is too few for the first step, and dt may not shrink: status failed."""
    raw = raw_case({"model": "uniform", "E0": 1.0e4}, 2.5e-9, count=2, nodes=10,
                   solver={"max_iterations": 1}, time={"dt_min": 1e-4})
    _, summary = solve(raw, tmp_path / "run")
    assert summary["status"] == "failed" and "Newton did not converge" in summary["message"]
    assert summary["steps"] == 0 and summary["rejected_steps"] == 1
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["status"] == "failed"
    with open(tmp_path / "run" / "terminal.csv", newline="") as handle:
        (row,) = csv.DictReader(handle)
    # The rejected step's row names why Newton gave up, with the residual it reached.
    assert row["rejected"] == "1" and row["reason"] == "DIVERGED_MAX_IT"
    assert float(row["newton_residual"]) > 1e-6 and row["newton_its"] == "1" and float(row["wall_s"]) > 0.0


def test_gossamer_run_exits_1_on_failure_and_2_on_refusal(tmp_path, capsys):
    case = tmp_path / "tiny.toml"
    case.write_text(tiny_case(count=2, nodes=6, vtk=False))
    args = ["run", str(case), "--out", str(tmp_path / "r"), "--quiet", "--set", 'time.mode="terminal"']
    assert cli_main(args + ["--set", "terminal.max_steps=2"]) == 1
    assert "failed: no terminal state after 2 pseudo-time steps" in capsys.readouterr().out
    case.write_text(tiny_case(count=2, nodes=6, vtk=False).replace("[air]\n", ""))
    assert cli_main(args) == 2


def test_terminal_keys_leave_the_id_of_a_marched_case_alone():
    base = {"threads": {"count": 2}, "charge": {}, "air": {}, "field": {"model": "morley"}}
    march = case_from_dict(base)
    assert case_from_dict({**base, "terminal": {"tolerance": 1e-6}}).case_id == march.case_id
    terminal = case_from_dict({**base, "time": {"mode": "terminal"}})
    assert terminal.case_id != march.case_id
    assert case_from_dict({**base, "time": {"mode": "terminal"}, "terminal": {"tolerance": 1e-6}}).case_id \
        != terminal.case_id
    # Where the march starts and how many unstable states it may leave are left out of a terminal case's id:
    # ids from before the keys (or before escapes' default went from 3 to 8) stay valid.
    for key, value in (("start", "rest"), ("start", "local_drag"), ("start", "march"), ("march_time", 5.0),
                       ("escapes", 0), ("escapes", 3),
                       ("stall_steps", 0), ("stall_steps", 7)):
        assert case_from_dict({**base, "time": {"mode": "terminal"}, "terminal": {key: value}}).case_id \
            == terminal.case_id
    assert terminal["terminal"]["escapes"] == 8


def test_the_steady_campaigns_keep_the_ids_of_their_tables():
    """The lift campaign's cases, planned now, have the ids of its table (run with terminal.escapes = 3)."""
    from pathlib import Path

    from gossamer.apps.sweep.plan import load_sweep
    from gossamer.io.results import read_results

    root = Path(__file__).parent.parent
    plan = load_sweep(root / "cases" / "steady" / "lift.sweep.toml")
    table = {row["case_id"] for row in read_results(root / "docs" / "results" / "steady" / "lift.results.csv")}
    assert len(plan.tasks) == 120 and {task.case_id for task in plan.tasks} == table


def test_stability_check_sees_the_far_pairs_applied_matrix_free():
    """The slow modes about one terminal state, with Coulomb's Jacobian assembled (exact) and with
    its far pairs applied matrix-free, are the same eigenvalues (to the 1e-8 of GMRES and Arnoldi);
    with the far pairs left out (near) they move, so the comparison can fail."""
    from gossamer.drivers.terminal import TerminalSolver

    def simulation(jacobian):
        raw = raw_case({"model": "uniform", "E0": 7.41e3}, 2.5e-9, "uniform", count=3, nodes=12,
                       plugins={"coulomb": {"jacobian": jacobian}})
        return Simulation(case_from_dict(raw), None, echo=False)

    exact = simulation("exact")
    result = TerminalSolver(exact).solve()
    assert result.converged, result.message
    V = exact.integrator.v[:3].copy()
    modes, sims = {}, {"exact": exact, "matrix_free": simulation("matrix_free"), "near": simulation("near")}
    for jacobian, sim in sims.items():
        sim.integrator.q[:] = exact.integrator.q
        lam, *_ = TerminalSolver(sim).slow_modes(V)
        modes[jacobian] = np.sort_complex(lam)
    assert sims["matrix_free"].assembler.matrix_free
    scale = np.abs(modes["exact"]).max()
    np.testing.assert_allclose(modes["matrix_free"], modes["exact"], rtol=0, atol=1e-7 * scale)
    assert np.abs(modes["near"] - modes["exact"]).max() > 1e-4 * scale


def test_unstable_terminal_states_are_left_along_their_mode_and_the_last_reported_unstable():
    """Eight tip-charged threads at F_l_bar = 1.5: the pseudo-time march first reaches a steady state whose
    slow modes grow (the fastest at 1.2 1/s). It is perturbed along its slowest unstable mode and left; the
    next state is stable, the lift campaign's (v_bar 2.12980585, reached there by following the fastest
    mode three times, through states growing at 1.2, 0.68 and 0.017 1/s). With no escape allowed, the
    first state is the answer, reported UNSTABLE with its growth rate."""
    from pathlib import Path

    from gossamer.core.case import load_case

    Q = 1.5 * 1e-6 * 9.81 / 7.41e3
    keys = ["threads.count=8", f"charge.total={Q!r}", 'time.mode="terminal"', "output.vtk=false",
            "output.progress=0.0"]
    path = Path(__file__).parent.parent / "cases" / "paper" / "multi_thread_tip.toml"
    default = Simulation(load_case(path, keys), None, echo=False).run()
    assert default["terminal"]["stable"] and default["terminal"]["escapes"] == 1
    assert default["terminal"]["growth_rate"] == 0.0 and "UNSTABLE" not in default["message"]
    assert default["v_bar"] == pytest.approx(2.12980585, rel=1e-8)
    summary = Simulation(load_case(path, [*keys, "terminal.escapes=0"]), None, echo=False).run()
    terminal = summary["terminal"]
    assert summary["status"] == "finished" and terminal["stable"] is False
    assert terminal["escapes"] == 0 and terminal["growth_rate"] == pytest.approx(1.2, rel=0.05)
    assert f"UNSTABLE (growth rate {terminal['growth_rate']:.3g} 1/s) after 0 escapes" in summary["message"]


def test_the_rigid_motions_are_neutral_by_their_shape_whatever_their_computed_growth_rate():
    """Four uniformly charged threads at F_l_bar = 0.7 (RFT): the terminal state is balanced to a steady
    residual of 7e-9 F_ref, which moves the computed lambda of the rotation about the vertical to
    +1.2e-6 sigma, above the size rule (NEUTRAL_RATE): the check used to call the state unstable and
    chase a mode of growth rate 4e-7 1/s for 500 steps. The slow modes near zero are the rigid
    motions by shape, the damped ones are not, and the solve ends stable."""
    from pathlib import Path

    from gossamer.core.case import load_case
    from gossamer.drivers.terminal import RIGID_SHARE, TerminalSolver

    Q = 0.7 * 1e-6 * 9.81 / 7.41e3
    keys = ["threads.count=4", 'charge.distribution="uniform"', f"charge.total={Q!r}", 'time.mode="terminal"',
            "output.vtk=false", "output.progress=0.0"]
    path = Path(__file__).parent.parent / "cases" / "paper" / "multi_thread_tip.toml"
    sim = Simulation(load_case(path, keys), None, echo=False)
    summary = sim.run()
    assert summary["status"] == "finished" and summary["terminal"]["converged"], summary["message"]
    assert summary["terminal"]["stable"] and summary["terminal"]["growth_rate"] == 0.0
    solver = TerminalSolver(sim)
    V = sim.integrator.v[:3].copy()
    lam, X, pos, sigma = solver.slow_modes(V)
    share = solver.rigid_share(X, pos)
    near_zero, damped = np.abs(lam) < 1e-3 * sigma, lam.real < -0.1 * sigma
    assert near_zero.sum() == 4 and damped.sum() >= 6
    assert np.all(share[near_zero] >= RIGID_SHARE) and np.all(share[damped] < 0.5)


def test_marginal_modes_are_neutral_and_counted_faster_ones_grow(monkeypatch):
    """growth_rate on given slow modes: a non-rigid mode growing at 1e-4 sigma (a soft rearrangement of the
    tips, whose computed lambda changes sign from state to state; no escape could follow it) is marginal,
    not unstable; one at 2e-3 sigma, above NEUTRAL_RATE, is the growth rate, with its mode."""
    from gossamer.drivers.terminal import NEUTRAL_RATE, TerminalSolver

    sim = Simulation(case_from_dict(raw_case({"model": "uniform", "E0": 7.41e3}, count=3, nodes=6)), None,
                     echo=False)
    solver = TerminalSolver(sim)
    pos = np.flatnonzero(sim.scene.position_dof[sim.assembler.free])
    rng = np.random.default_rng(1)
    X = rng.standard_normal((pos.size, 2))         # not rigid motions: a rigid share of about 0.1
    sigma = 0.5
    assert np.all(solver.rigid_share(X, pos) < 0.5)
    for rate, unstable in ((1e-4, False), (2e-3, True)):
        lam = np.array([rate * sigma, -2.0 * sigma], dtype=complex)
        monkeypatch.setattr(solver, "slow_modes", lambda V, k=12: (lam, X, pos, sigma))
        growth, mode, marginal = solver.growth_rate(np.zeros(3))
        assert (growth > 0.0) == unstable and (mode is not None) == unstable
        assert marginal == (0 if unstable else 1)
        if unstable:
            assert growth == pytest.approx(rate * sigma) and rate > NEUTRAL_RATE


def test_the_escape_follows_the_slowest_unstable_mode_and_the_fastest_is_reported(monkeypatch):
    """growth_rate on given modes growing at 200 and 22 sigma, and a damped one: the growth rate is the
    faster, the escape follows the slower (backward Euler with steps of half its time damps the faster)."""
    from gossamer.drivers.terminal import TerminalSolver

    sim = Simulation(case_from_dict(raw_case({"model": "uniform", "E0": 7.41e3}, count=3, nodes=6)), None,
                     echo=False)
    solver = TerminalSolver(sim)
    pos = np.flatnonzero(sim.scene.position_dof[sim.assembler.free])
    X = np.random.default_rng(2).standard_normal((pos.size, 3))
    sigma = 0.5
    lam = np.array([200.0, 22.0, -1.0], dtype=complex) * sigma
    monkeypatch.setattr(solver, "slow_modes", lambda V, k=12: (lam, X, pos, sigma))
    growth, (rate, rows, shape), marginal = solver.growth_rate(np.zeros(3))
    assert growth == pytest.approx(200.0 * sigma) and rate == pytest.approx(22.0 * sigma) and marginal == 0
    assert np.array_equal(rows, pos) and np.array_equal(shape, X[:, 1])


def test_a_probe_finds_the_unstable_modes_before_the_stable_ones_up_to_twice_its_shift():
    """Shift-invert about s ranks every unstable mode up to 2 s before any stable one: on a pencil with the
    modes -3, -1, -0.5 (damped), 0 (neutral) and 22, 150 sigma (unstable), k = 3 about sigma sees -0.5, 0
    and -1 only; about PROBE sigma, the check's shift, it sees 150, 22 and 0."""
    import scipy.sparse as sp
    from scipy.sparse.linalg import LinearOperator, eigs, splu

    from gossamer.drivers.terminal import PROBE

    sigma = 0.5
    lam = np.array([-3.0, -1.0, -0.5, 0.0, 22.0, 150.0]) * sigma
    C = sp.diags(np.linspace(1.0, 2.0, lam.size))
    K = sp.diags(-lam) @ C                      # C d(delta)/dt = -K delta: rates lam

    def probe(shift):
        s = shift * sigma
        lu = splu((K + s * C).tocsc())
        op = LinearOperator(C.shape, matvec=lambda x: lu.solve(C @ x), dtype=float)
        theta = eigs(op, k=3, which="LM", v0=np.ones(lam.size), return_eigenvectors=False)
        return np.sort((s - 1.0 / theta).real / sigma)

    np.testing.assert_allclose(probe(1.0), [-1.0, -0.5, 0.0], atol=1e-8)
    np.testing.assert_allclose(probe(PROBE), [0.0, 22.0, 150.0], atol=1e-8)


@pytest.mark.slow
def test_an_unopened_bundle_is_found_unstable_and_left_for_the_open_cone():
    """Eight uniformly charged threads at F_l_bar = 3 (N_t = 100, Morley field): the pseudo-time march
    first converges onto a bundle whose threads never opened (tip spread 0.017 l_t, v_bar 1.970). Its
    unstable modes grow at 21 to 4000 sigma; a probe about sigma sees none of them, the check's about
    PROBE sigma does, and escapes along the slowest end on the open cone that a 120 s march reaches (v_bar 1.73223 there,
    docs/results/steady/marches.csv; the other five marches there end within 1.3e-4 of their terminal
    states, the tolerance is about twice that)."""
    from pathlib import Path

    Q = 3.0 * 1e-6 * 9.81 / 7.41e3
    keys = ["threads.count=8", 'charge.distribution="uniform"', f"charge.total={Q!r}", 'time.mode="terminal"',
            "output.vtk=false", "output.progress=0.0"]
    path = Path(__file__).parent.parent / "cases" / "paper" / "multi_thread_tip.toml"
    summary = Simulation(load_case(path, keys), None, echo=False).run()
    terminal = summary["terminal"]
    assert terminal["converged"] and terminal["stable"], summary["message"]
    assert terminal["escapes"] >= 1 and summary["tip_spread"] > 0.3
    assert summary["v_bar"] == pytest.approx(1.73223, rel=3e-4)


def test_the_slow_modes_do_not_depend_on_the_eigensolves_before():
    """The stability check's Arnoldi starts from a fixed vector: at one state the slow modes come out the
    same before and after another case's eigensolve in the same process (ARPACK's own random start moved
    with every call, and with it which of two degenerate unstable modes a solve left)."""
    import scipy.sparse as sp
    from scipy.sparse.linalg import eigs

    from gossamer.drivers.terminal import TerminalSolver

    sim = Simulation(case_from_dict(raw_case({"model": "uniform", "E0": 7.41e3}, 2.5e-9, "uniform", count=3,
                                             nodes=12)), None, echo=False)
    solver = TerminalSolver(sim)
    assert solver.solve().converged
    V = sim.integrator.v[:3].copy()
    first = solver.slow_modes(V)
    eigs(sp.diags(np.arange(1.0, 41.0)), k=3)          # another eigensolve, with ARPACK's random start
    again = solver.slow_modes(V)
    assert np.array_equal(first[0], again[0]) and np.array_equal(first[1], again[1])


def test_a_thread_folded_back_on_itself_is_measured_as_a_sharp_turn():
    """The fold warning's measure: the largest angle between consecutive edges of a thread."""
    from gossamer.drivers.terminal import FOLD_ANGLE, max_turning_angle

    case = case_from_dict({"threads": {"count": 1, "nodes": 6, "length": 0.05}})
    scene = build_scene(case)
    q = scene.q0.copy()
    assert max_turning_angle(scene, q) == pytest.approx(0.0, abs=1e-6)          # straight
    x = scene.positions(q)
    x[4:, 2] = 2 * x[3, 2] - x[4:, 2]                                             # the last edges turn back
    q[: x.size] = x.ravel()
    assert max_turning_angle(scene, q) == pytest.approx(180.0, abs=1e-6) and FOLD_ANGLE < 180.0


def test_a_state_balanced_only_to_newtons_tolerance_is_steady_once_its_velocity_moves_by_its_noise():
    """gossamer.drivers.terminal.steady on the rows of real solves (tolerance 1e-9, ftol 1e-8):
    - tip-charged n_t = 16 with slender-body drag, step 20 of a campaign solve that then sat at such rows
      until its 500 steps ran out (mismatch 2.2e-8, change 2.2e-8, steady residual 9.9e-9): steady, its
      velocity known only to about r |V|;
    - a rigid state must still meet the tolerance itself (RFT, two threads, at tolerance 1e-13: mismatch
      6.7e-14, change 2.1e-10, residual 1.5e-8 is not steady; the next step's change is 2.7e-14);
    - a state still drifting (change 1e-6 at residual 1e-8), or not balanced (residual 1e-6), is not."""
    from gossamer.drivers.terminal import steady

    assert steady(2.249e-8, 2.241e-8, 9.946e-9, 1e-9, 1e-8)
    assert not steady(6.74e-14, 2.11e-10, 1.46e-8, 1e-13, 1e-8)
    assert steady(1.12e-16, 2.70e-14, 6.59e-9, 1e-13, 1e-8)
    assert not steady(2.2e-8, 1e-6, 1e-8, 1e-9, 1e-8)
    assert not steady(2.2e-8, 1e-10, 1e-6, 1e-9, 1e-8)


def test_a_stability_check_that_runs_out_of_products_says_so_and_keeps_the_state(monkeypatch):
    """The check stops after STABILITY_PRODUCTS shift-invert products: the state found is kept, the status
    stays finished, `stable` is null and the message names the products; with the budget the check needs it
    decides, and the summary counts its products."""
    import gossamer.drivers.terminal as terminal

    raw = raw_case({"model": "uniform", "E0": 1.0e4}, 2.5e-9, count=2, nodes=10)
    _, decided = solve(raw)
    used = decided["terminal"]["stability_products"]
    assert decided["terminal"]["stable"] and used > 12  # one Arnoldi basis at least
    monkeypatch.setattr(terminal, "STABILITY_PRODUCTS", used - 1)
    _, undecided = solve(raw)
    assert undecided["status"] == "finished" and undecided["terminal"]["converged"]
    assert undecided["terminal"]["stable"] is None and undecided["terminal"]["growth_rate"] is None
    assert undecided["terminal"]["stability_products"] == used - 1
    assert f"stability not determined: the check's eigensolver did not converge in {used - 1} " \
           "shift-invert products" in undecided["message"]
    assert undecided["terminal_velocity"] == decided["terminal_velocity"]


def test_a_check_that_runs_out_of_products_after_an_escape_reports_no_stability(monkeypatch):
    """Eight tip-charged threads at F_l_bar = 1.5 leave one unstable state (the test above); where the check
    of the next state runs out of products, that state's stability is unknown: `stable` and `growth_rate`
    null, not those of the state left."""
    from pathlib import Path

    import gossamer.drivers.terminal as terminal
    from gossamer.core.case import load_case

    growth_rate, calls = terminal.TerminalSolver.growth_rate, []

    def second_undecided(self, V, k=12):
        calls.append(V)
        if len(calls) > 1:
            raise terminal.StabilityUndecided
        return growth_rate(self, V, k)

    monkeypatch.setattr(terminal.TerminalSolver, "growth_rate", second_undecided)
    Q = 1.5 * 1e-6 * 9.81 / 7.41e3
    keys = ["threads.count=8", f"charge.total={Q!r}", 'time.mode="terminal"', "output.vtk=false",
            "output.progress=0.0"]
    path = Path(__file__).parent.parent / "cases" / "paper" / "multi_thread_tip.toml"
    summary = Simulation(load_case(path, keys), None, echo=False).run()
    assert len(calls) == 2 and summary["terminal"]["escapes"] == 1 and summary["terminal"]["converged"]
    assert summary["terminal"]["stable"] is None and summary["terminal"]["growth_rate"] is None
    assert "stability not determined" in summary["message"]


def test_a_long_stability_check_says_how_far_it_is(monkeypatch):
    """The check prints a progress line every output.progress seconds: products so far and the budget."""
    raw = raw_case({"model": "uniform", "E0": 1.0e4}, 2.5e-9, count=2, nodes=10)
    raw["output"]["progress"] = 1e-9
    sim = Simulation(case_from_dict(raw), None, echo=False)
    said = []
    monkeypatch.setattr(sim, "say", said.append)
    summary = sim.run()
    import re

    counts = [int(m.group(1)) for line in said
              if (m := re.fullmatch(r"stability check: (\d+) shift-invert products in \d+ s \(at most 3000\)", line))]
    assert summary["terminal"]["stable"] and summary["terminal"]["escapes"] == 0
    # With a line after every product, the last one counts them all.
    assert counts == list(range(1, summary["terminal"]["stability_products"] + 1))
