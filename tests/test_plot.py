"""gossamer plot: figures and their data from campaigns and run directories."""

import csv
import json
import math
import subprocess
import sys

import pytest

from gossamer.core.case import case_from_dict, read_toml
from gossamer.core.errors import CaseError
from gossamer.io.results import ResultsTable, read_results
from gossamer.apps.plot import gorham_threshold, plot, terminal_velocity, v_bar
from gossamer.apps.sweep import run_sweep
from tiny import tiny_case

TINY = tiny_case(count=1, dt_initial=1e-3, vtk=False)

LIFT = """
[sweep]
base = "tiny.toml"
figure = "lift"
[sweep.parameters]
"threads.count" = [1, 2]
"F_l_bar" = [0.5, 1.5, 3.0]
"""


def read_csv(path):
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


def is_png(path):
    return path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 5000


def campaign(tmp_path_factory, name: str, sweep: str):
    """The campaign directory of ``sweep`` (its base: the tiny case), run once."""
    tmp = tmp_path_factory.mktemp(name)
    (tmp / "tiny.toml").write_text(TINY)
    (tmp / f"{name}.sweep.toml").write_text(sweep)
    run_sweep(tmp / f"{name}.sweep.toml", tmp / "out", echo=False)
    return tmp / "out"


@pytest.fixture(scope="module")
def lift_campaign(tmp_path_factory):
    return campaign(tmp_path_factory, "lift", LIFT)


def test_lift_figure_shows_every_case_with_its_v_bar(lift_campaign, tmp_path):
    png, table = plot(lift_campaign, out=tmp_path)  # the figure named in the sweep file
    assert png.name == "lift.png" and is_png(png)
    plotted = {row["case_id"]: row for row in read_csv(table)}
    results = {row["case_id"]: row for row in read_results(lift_campaign / "results.csv")}
    assert set(plotted) == set(results) and len(plotted) == 6
    for ident, row in plotted.items():
        summary = json.loads((lift_campaign / "cases" / ident / "summary.json").read_text())
        vt = summary.get("terminal_velocity", summary["final_velocity"][2])
        assert float(row["terminal_velocity"]) == pytest.approx(vt, rel=1e-12)
        assert float(row["F_l_bar"]) == pytest.approx(results[ident]["F_l_bar"])
        expected = summary.get("v_bar")
        if expected is None:
            expected = vt / results[ident]["v_charac"]
        if float(row["F_l_bar"]) <= 1.0 and vt <= 1e-3:
            expected = 0.0  # no take-off below F_l_bar = 1
        assert float(row["v_bar"]) == pytest.approx(expected, rel=1e-9, abs=1e-15)
        assert row["group"] == f"n_t = {results[ident]['n_t']}, tip"


def test_v_bar_falls_back_to_the_velocity_over_v_charac():
    row = {"final_velocity_z": 0.3, "v_charac": 0.15}
    assert terminal_velocity(row) == 0.3 and v_bar(row) == pytest.approx(2.0)
    row["terminal_velocity"] = 0.6
    assert v_bar(row) == pytest.approx(4.0)
    row["v_bar"] = 1.25
    assert v_bar(row) == 1.25
    assert math.isnan(v_bar({"status": "finished"}))


def test_gorham_contour_finds_the_threshold_of_the_data(tmp_path):
    slope, c = 83.7, 0.01  # nC/mg, (m/s)/nC: a made-up linear velocity field
    table = ResultsTable(tmp_path / "results.csv")
    masses = [0.1, 0.5, 1.0, 1.5, 2.0]
    charges = [10, 40, 70, 100, 130, 160, 190, 220]
    for i, m in enumerate(masses):
        for j, q in enumerate(charges):
            table.add({"case_id": f"{i}-{j}", "status": "finished", "m_s": m * 1e-6, "Q_t": -q * 1e-9,
                       "terminal_velocity": c * (q - slope * m), "steady": True})
    png, data = plot(tmp_path / "results.csv", figure="gorham")
    assert is_png(png)
    rows = read_csv(data)
    found = [float(r["threshold_nC_per_mg"]) for r in rows if r.get("threshold_nC_per_mg")]
    assert found == [pytest.approx(slope, rel=1e-9)]
    grid = [r for r in rows if r["case_id"]]
    assert len(grid) == len(masses) * len(charges)
    # The crossing per mass, for a field that is not linear in the charge.
    crossings = gorham_threshold([1.0], [0.0, 1.0, 2.0], [[-1.0, -0.5, 1.5]])
    assert crossings == [(1.0, pytest.approx(1.25))]


def test_trajectory_of_a_run_directory_is_its_history(tmp_path):
    from gossamer.drivers.simulation import Simulation

    raw = {"threads": {"count": 1, "nodes": 6, "length": 0.05}, "charge": {"total": 2e-9}, "air": {},
           "field": {"model": "morley"}, "time": {"t_end": 0.03, "dt_initial": 1e-3},
           "output": {"vtk": False}}
    run = tmp_path / "run"
    Simulation(case_from_dict(raw), run, echo=False).run()
    png, data = plot(run)
    assert png.name == "trajectory.png" and is_png(png)
    rows = read_csv(data)
    history = read_csv(run / "history.csv")
    assert len(rows) == len(history) + 1 and float(rows[0]["t"]) == 0.0
    for plotted, step in zip(rows[1:], history):
        assert float(plotted["t"]) == float(step["t"]) and float(plotted["z"]) == float(step["z"])
        assert float(plotted["vz"]) == float(step["vz"])


def test_trajectories_of_a_campaign_and_an_xy_figure(lift_campaign, tmp_path):
    png, data = plot(lift_campaign, figure="trajectory", out=tmp_path)
    cases = {row["case"] for row in read_csv(data)}
    assert len(cases) == 6 and all("F_l_bar=" in c for c in cases)
    png, data = plot(lift_campaign / "results.csv", figure="xy", x="F_l_bar", y="v_bar", group=["n_t"],
                     out=tmp_path, name="custom")
    assert png.name == "custom.png" and is_png(png)
    rows = read_csv(data)
    assert {r["group"] for r in rows} == {"n_t=1", "n_t=2"} and len(rows) == 6


def test_the_xy_figure_draws_an_unconverged_terminal_state_open(tmp_path):
    """A terminal solve that failed but left a velocity is drawn (open, steady = False), a stable one
    shut; a failed march with no velocity is left out."""
    table = ResultsTable(tmp_path / "results.csv")
    table.add({"case_id": "a", "status": "finished", "mode": "terminal", "n_t": 1, "terminal_velocity": -0.1,
               "terminal_stable": True})
    table.add({"case_id": "b", "status": "failed", "mode": "terminal", "n_t": 2, "terminal_velocity": -0.2})
    table.add({"case_id": "c", "status": "failed", "mode": "march", "n_t": 4})
    png, data = plot(tmp_path / "results.csv", figure="xy", x="n_t", y="terminal_velocity")
    assert is_png(png)
    rows = {r["case_id"]: r for r in read_csv(data)}
    assert set(rows) == {"a", "b"}
    assert rows["a"]["steady"] == "true" and rows["b"]["steady"] == "false"
    assert float(rows["b"]["terminal_velocity"]) == -0.2


def test_plot_command_and_its_refusals(lift_campaign, tmp_path):
    result = subprocess.run([sys.executable, "-m", "gossamer.apps.cli", "plot", str(lift_campaign), "--figure",
                             "viscous", "--out", str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert (tmp_path / "viscous.png").exists() and (tmp_path / "viscous.csv").exists()
    result = subprocess.run([sys.executable, "-m", "gossamer.apps.cli", "plot", str(tmp_path / "nothing")],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 2 and "neither a results.csv" in result.stderr and "Fix:" in result.stderr
    with pytest.raises(CaseError, match="needs a campaign"):
        run = next((lift_campaign / "cases").iterdir())
        plot(run, figure="lift", out=tmp_path)
    assert read_toml(lift_campaign / "sweep.toml")["sweep"]["figure"] == "lift"


TERMINAL = """
[sweep]
base = "tiny.toml"
figure = "lift"
[sweep.parameters]
"threads.count" = [1, 2]
"F_l_bar" = [1.5, 3.0]
"terminal.max_steps" = [500, 2]
[sweep.set]
"time.mode" = "terminal"
"""


@pytest.fixture(scope="module")
def terminal_campaign(tmp_path_factory):
    return campaign(tmp_path_factory, "terminal", TERMINAL)


def test_a_terminal_campaign_records_the_steady_state_of_every_case(terminal_campaign):
    """Every row carries the terminal solve's verdict; a solve that does not converge (2 pseudo-time steps)
    is recorded as failed with its reason, and the campaign goes on."""
    rows = read_results(terminal_campaign / "results.csv")
    assert len(rows) == 8
    for row in rows:
        summary = json.loads((terminal_campaign / "cases" / row["case_id"] / "summary.json").read_text())
        assert row["mode"] == "terminal" and row["steps"] == summary["steps"]
        assert row["terminal_escapes"] == summary["terminal"]["escapes"]
        assert row["terminal_pseudo_time"] == pytest.approx(summary["terminal"]["pseudo_time"])
        assert row["wall_time"] > 0 and row["tip_spread"] == pytest.approx(summary["tip_spread"])
        if row["terminal.max_steps"] == 2:
            assert row["status"] == "failed" and row["terminal_converged"] is False
            assert "terminal.max_steps=2" in row["message"]
        else:
            assert row["status"] == "finished" and row["terminal_converged"] is True
            assert row["terminal_stable"] is True and row["v_bar"] == pytest.approx(summary["v_bar"])


def test_a_terminal_campaign_draws_unconverged_points_open(terminal_campaign, tmp_path):
    png, table = plot(terminal_campaign, out=tmp_path)
    assert is_png(png)
    plotted = read_csv(table)
    assert len(plotted) == 8      # the unconverged solves too, at the velocity they reached
    for row in plotted:
        converged = row["status"] == "finished"
        assert row["steady"] == ("true" if converged else "false") and row["mode"] == "terminal"
