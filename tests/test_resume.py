"""A killed run continues from its checkpoint and ends exactly as an uninterrupted one."""

import json

import numpy as np
import pytest

from gossamer import case_from_dict, hookimpl
from gossamer.core.errors import CaseError
from gossamer.core.registry import plugin_manager
from gossamer.drivers.simulation import Simulation

RAW = {"threads": {"count": 2, "nodes": 8, "length": 0.05},
       "charge": {"total": 1e-9, "distribution": "uniform"}, "air": {}, "field": {"model": "morley"},
       "time": {"t_end": 0.3}, "output": {"every": 0.02, "progress": 0.0}}


class Killed(BaseException):
    """Stands for SIGKILL: nothing in the run may catch it."""


class KillAt:
    def __init__(self, t_kill):
        self.t_kill = t_kill

    @hookimpl
    def gossamer_step_done(self, event):
        if event.t > self.t_kill:
            raise Killed


def run(out, resume=False, kill=None, raw=RAW):
    manager = plugin_manager(extra_plugins=[KillAt(kill)] if kill else [])
    return Simulation(case_from_dict(raw), out, manager=manager, echo=False).run(resume=resume)


@pytest.mark.parametrize("t_kill", [0.031, 0.17])
def test_resumed_run_equals_the_uninterrupted_one(tmp_path, t_kill):
    reference = run(tmp_path / "ref")
    with pytest.raises(Killed):
        run(tmp_path / "cut", kill=t_kill)
    assert not (tmp_path / "cut" / "summary.json").exists()
    resumed = run(tmp_path / "cut", resume=True)
    assert resumed["resumed"] and resumed["status"] == "finished"
    # Same state, same steps: the continuation is the uninterrupted run, bit for bit.
    assert resumed["final_position"] == reference["final_position"]
    assert resumed["final_velocity"] == reference["final_velocity"]
    for key in ("steps", "newton_iterations", "rejected_steps", "terminal_velocity", "min_thread_distance"):
        assert resumed[key] == reference[key], key
    assert (tmp_path / "cut" / "history.csv").read_text() == (tmp_path / "ref" / "history.csv").read_text()
    ref_frames = sorted(p.name for p in (tmp_path / "ref" / "frames").glob("*.vtu"))
    assert sorted(p.name for p in (tmp_path / "cut" / "frames").glob("*.vtu")) == ref_frames
    assert (tmp_path / "cut" / "threads.pvd").read_text() == (tmp_path / "ref" / "threads.pvd").read_text()


def test_resuming_a_finished_run_changes_nothing(tmp_path):
    first = run(tmp_path / "r")
    again = run(tmp_path / "r", resume=True)
    assert again["final_position"] == first["final_position"] and again["steps"] == first["steps"]
    assert json.loads((tmp_path / "r" / "summary.json").read_text())["status"] == "finished"


def test_resume_refuses_a_directory_of_another_case(tmp_path):
    run(tmp_path / "r")
    other = {**RAW, "threads": {"count": 3, "nodes": 8, "length": 0.05}}
    with pytest.raises(CaseError, match="checkpoint of another case"):
        run(tmp_path / "r", resume=True, raw=other)


def test_resume_without_checkpoint_starts_from_scratch(tmp_path):
    summary = run(tmp_path / "new", resume=True)
    assert summary["status"] == "finished" and not summary["resumed"]
    assert np.isclose(summary["t_end"], 0.3)


@pytest.mark.slow
def test_cli_run_killed_with_sigkill_resumes_to_the_same_result(tmp_path):
    import signal
    import subprocess
    import sys
    import time

    case = tmp_path / "case.toml"
    case.write_text('[threads]\ncount = 2\nnodes = 10\nlength = 0.05\n[charge]\ntotal = 1e-9\n'
                    'distribution = "uniform"\n[air]\n[field]\nmodel = "morley"\n[time]\nt_end = 3.0\n'
                    'dt_max = 1e-3\n[output]\nevery = 0.01\nvtk = false\n')
    command = [sys.executable, "-m", "gossamer.apps.cli", "run", str(case), "--quiet"]
    subprocess.run(command + ["--out", str(tmp_path / "ref")], check=True, capture_output=True, timeout=600)
    out = tmp_path / "cut"
    process = subprocess.Popen(command + ["--out", str(out)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while time.time() < deadline and not (out / "checkpoint.npz").exists():
        time.sleep(0.05)
    time.sleep(0.2)  # a few frames later (the whole run takes about 2 s here): killed mid-run
    process.send_signal(signal.SIGKILL)
    process.wait()
    assert not (out / "summary.json").exists(), "the run ended before it could be killed"
    subprocess.run(command + ["--out", str(out), "--resume"], check=True, capture_output=True, timeout=600)
    reference = json.loads((tmp_path / "ref" / "summary.json").read_text())
    resumed = json.loads((out / "summary.json").read_text())
    assert resumed["resumed"] and resumed["final_position"] == reference["final_position"]
    assert (out / "history.csv").read_text() == (tmp_path / "ref" / "history.csv").read_text()
