"""The Python API (gossamer.run, gossamer.load, gossamer.sweep; docs/python.md).

``load`` must read back what ``run`` wrote field for field: the summary, every history column, the
frames; a run without ``out`` writes nothing and still returns its history.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

import gossamer
from gossamer import CaseError
from gossamer.io.history import COLUMNS

CASE = {"threads": {"count": 2, "nodes": 10, "length": 0.05}, "charge": {"total": 2e-9, "distribution": "tip"},
        "air": {}, "field": {"model": "uniform", "E0": 1e4}, "time": {"t_end": 0.05, "dt_max": 0.005},
        "output": {"every": 0.01}}


def test_a_run_without_out_writes_nothing_and_keeps_its_history(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    result = gossamer.run(CASE, quiet=True)
    assert list(tmp_path.iterdir()) == []
    assert result.status == "finished" and result.out is None and len(result.frames) == 0
    assert set(result.history) == set(COLUMNS)
    assert result.history.steps == result.summary["steps"]
    assert result.history["t"][-1] == pytest.approx(0.05)
    np.testing.assert_array_equal(result.positions[0], result.summary["final_position"])
    assert result.history["newton_its"].sum() == result.summary["newton_iterations"]


def test_load_reads_back_what_run_wrote_field_for_field(tmp_path):
    written = gossamer.run(CASE, out=tmp_path / "run", overrides={"threads.count": 3}, quiet=True)
    again = gossamer.load(tmp_path / "run")
    assert again.summary == written.summary == json.loads((tmp_path / "run" / "summary.json").read_text())
    assert again.case.data == written.case.data and again.case["threads"]["count"] == 3
    for column in COLUMNS:
        np.testing.assert_array_equal(again.history[column], written.history[column])
    assert len(again.frames) == len(written.frames) == 6            # t = 0, the first step past 0.01, ..., 0.05
    times = again.frames.times
    assert times[0] == 0.0 and times[-1] == pytest.approx(0.05)
    assert np.all((times[1:-1] >= [0.01, 0.02, 0.03, 0.04]) & (times[1:-1] < np.array([0.01, 0.02, 0.03, 0.04]) + 0.005))
    last = again.frames[-1]
    assert last.points.shape == (31, 3) and {"velocity", "tension", "charge"} <= set(last.point_data)
    np.testing.assert_array_equal(again.positions, last.points)
    np.testing.assert_allclose(written.positions, last.points, rtol=0, atol=1e-15)
    # The in-memory history of a run without out is the one history.csv holds.
    memory = gossamer.run(CASE, overrides={"threads.count": 3}, quiet=True)
    for column in ("t", "dt", "x", "y", "z", "vx", "vy", "vz", "newton_its", "linear_its", "rejected"):
        np.testing.assert_array_equal(memory.history[column], written.history[column])


def test_a_run_still_going_reads_as_running_and_a_plain_folder_is_refused(tmp_path):
    gossamer.run(CASE, out=tmp_path / "run", quiet=True)
    (tmp_path / "run" / "summary.json").unlink()                    # as while the run is going
    assert gossamer.load(tmp_path / "run").status == "running"
    with pytest.raises(CaseError, match="is not a run directory"):
        gossamer.load(tmp_path)


def test_a_refused_case_raises_before_anything_is_written(tmp_path):
    with pytest.raises(CaseError, match=r"\[threads.count\]"):
        gossamer.run(CASE, out=tmp_path / "run", overrides={"threads.count": 0})
    with pytest.raises(CaseError, match=r"did you mean 'nodes'"):
        gossamer.run(CASE, out=tmp_path / "run", overrides={"threads.node": 5})
    with pytest.raises(CaseError, match="a case is a path, a dict or a gossamer.Case"):
        gossamer.run(42)
    assert not (tmp_path / "run").exists()


def test_a_case_object_and_a_path_run_the_same(tmp_path):
    path = tmp_path / "case.toml"
    case = gossamer.case_from_dict(CASE)
    path.write_text(case.to_toml())
    by_path = gossamer.run(path, quiet=True)
    by_case = gossamer.run(case, quiet=True)
    np.testing.assert_array_equal(by_path.history["z"], by_case.history["z"])


def test_history_to_pandas_names_what_it_needs():
    result = gossamer.run(CASE, quiet=True)
    try:
        import pandas  # noqa: F401
    except ImportError:
        with pytest.raises(ImportError, match="pip install pandas"):
            result.history.to_pandas()
    else:
        frame = result.history.to_pandas()
        assert list(frame.columns) == COLUMNS and len(frame) == result.history.steps


def test_a_small_sweep_from_python_returns_its_results_table(tmp_path):
    sweep = tmp_path / "lift.sweep.toml"
    base = tmp_path / "base.toml"
    base.write_text(gossamer.case_from_dict(CASE).to_toml())
    sweep.write_text('[sweep]\nbase = "base.toml"\n[sweep.parameters]\n"charge.total" = [1e-9, 2e-9]\n')
    rows = gossamer.sweep(sweep, tmp_path / "campaign", where={"charge.total": [2e-9]})
    assert [row["charge.total"] for row in rows] == [2e-9] and rows[0]["status"] == "finished"
    again = gossamer.sweep(sweep, tmp_path / "campaign")            # resumes: only the new case runs
    assert sorted(row["charge.total"] for row in again) == [1e-9, 2e-9]
