"""The command line: a run directory with everything in it, refusals that write nothing."""

import json
import os
import shutil
import subprocess
import sys
import tomllib

import pytest

from gossamer.io.vtk import read_collection, read_frame
from tiny import tiny_case

GOSSAMER = [sys.executable, "-m", "gossamer.apps.cli"]

SMALL = tiny_case()


def gossamer(*args, cwd=None):
    return subprocess.run([*GOSSAMER, *args], capture_output=True, text=True, cwd=cwd, timeout=300)


def test_run_writes_case_summary_history_and_vtk(tmp_path):
    case = tmp_path / "small.toml"
    case.write_text(SMALL)
    out = tmp_path / "run"
    result = gossamer("run", str(case), "--out", str(out), "--set", "charge.total=2e-9")
    assert result.returncode == 0, result.stderr
    assert "active terms: gravity, elastic_rod, rft_drag, stokes_drag, coulomb, electrostatic_lift" \
        in result.stderr
    resolved = tomllib.loads((out / "case.toml").read_text())
    assert resolved["charge"]["total"] == 2e-9  # the override is what ran
    summary = json.loads((out / "summary.json").read_text())
    for key in ("status", "plugins", "left_out", "t_end", "steps", "rejected_steps", "newton_iterations",
                "wall_time", "cpu_time", "dt_min_used", "dt_max_used", "final_position", "final_velocity"):
        assert key in summary, key
    assert summary["status"] == "finished" and summary["t_end"] == pytest.approx(0.05)
    header = (out / "history.csv").read_text().splitlines()[0].split(",")
    assert header[:9] == ["t", "dt", "x", "y", "z", "vx", "vy", "vz", "newton_its"]
    frames = read_collection(out / "threads.pvd")
    assert frames[0][0] == 0.0 and frames[-1][0] == pytest.approx(0.05)
    mesh = read_frame(frames[-1][1])
    assert mesh.points.shape == (13, 3)
    polylines = [block.data for block in mesh.cells if block.type == "polyline"]
    assert len(polylines) == 1 and polylines[0].tolist() == [[0, *range(1, 7)], [0, *range(7, 13)]]
    assert {"velocity", "charge", "force_gravity", "force_coulomb"} <= set(mesh.point_data)


def test_run_says_which_terms_it_left_out_and_why(tmp_path):
    case = tmp_path / "dry.toml"
    case.write_text(SMALL.replace("[air]\n", "").replace("total = 1e-9", "total = 0.0"))
    result = gossamer("run", str(case), "--out", str(tmp_path / "run"), "--set", "spider.charge=0.0")
    assert result.returncode == 0, result.stderr
    assert "left out: rft_drag (no [air] section)" in result.stderr
    assert "left out: coulomb (fewer than two charged nodes)" in result.stderr
    assert "left out: electrostatic_lift (no charged node)" in result.stderr
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["plugins"] == ["gravity", "elastic_rod"]
    assert set(summary["left_out"]) == {"rft_drag", "stokes_drag", "slender_body", "coulomb", "electrostatic_lift"}


@pytest.mark.parametrize("text, fragment", [
    (SMALL.replace("count = 2", "count = 0"), "[threads.count]"),
    (SMALL.replace("nodes = 6", "node = 6"), "did you mean 'nodes'?"),
    (SMALL + "\n[plugins]\nextra = [\"coulumb\"]\n", "did you mean 'coulomb'?"),
    (SMALL.replace('model = "morley"', 'model = "morly"'), "did you mean 'morley'?"),
    (SMALL + "\n[plugins.rft_drag]\nlaged_tangent = true\n", "did you mean 'lagged_tangent'?"),
    (SMALL.replace("[air]", "[air]\nviscosity = -1"), "[air.viscosity]"),
    ("[threads\n", "not valid TOML"),
])
def test_bad_case_gives_one_message_and_writes_nothing(tmp_path, text, fragment):
    case = tmp_path / "bad.toml"
    case.write_text(text)
    out = tmp_path / "never"
    result = gossamer("run", str(case), "--out", str(out))
    assert result.returncode == 2
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, result.stderr
    assert str(case) in lines[0] and fragment in lines[0] and "Fix:" in lines[0]
    assert not out.exists()


def test_plugins_lists_every_term_and_field_with_options():
    result = gossamer("plugins")
    assert result.returncode == 0, result.stderr
    for name in ("gravity", "elastic_rod", "rft_drag", "stokes_drag", "coulomb", "electrostatic_lift",
                 "uniform", "gorham", "morley", "lagged_tangent"):
        assert name in result.stdout


def test_console_script_is_installed():
    assert shutil.which("gossamer", path=os.path.dirname(sys.executable) + os.pathsep + os.environ["PATH"])
