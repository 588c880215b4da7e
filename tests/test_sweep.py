"""Campaigns: sweep files, targets, the serial and the MPI path, failures, resume."""

import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from gossamer.core.case import case_id
from gossamer.core.errors import CaseError
from gossamer.io.results import ResultsTable, read_results
from gossamer.apps.sweep import list_cases, load_sweep, run_sweep
from tiny import tiny_case

ROOT = Path(__file__).resolve().parent.parent
GOSSAMER = [sys.executable, "-m", "gossamer.apps.cli"]
MPIRUN = shutil.which("mpirun") or ("/usr/bin/mpirun" if os.path.exists("/usr/bin/mpirun") else None)

TINY = tiny_case(dt_initial=1e-3, vtk=False)

SIX = """
[sweep]
base = "tiny.toml"
mode = "product"
[sweep.parameters]
"charge.total" = [0.5e-9, 1.0e-9, 2.0e-9]
"threads.count" = [1, 2]
"""


def write(tmp_path, sweep_text, name="s.sweep.toml", base=TINY):
    (tmp_path / "tiny.toml").write_text(base)
    path = tmp_path / name
    path.write_text(sweep_text)
    return path


def gossamer(*args, cwd=None, timeout=120):
    return subprocess.run([*GOSSAMER, *args], capture_output=True, text=True, cwd=cwd, timeout=timeout)


def mpirun(n, *args, timeout=120):
    env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
               OMPI_MCA_rmaps_base_oversubscribe="1")
    return subprocess.run([MPIRUN, "-n", str(n), sys.executable, "-m", "gossamer.apps.cli", *args],
                          capture_output=True, text=True, timeout=timeout, env=env)


def summaries(out):
    return {p.name: json.loads((p / "summary.json").read_text())
            for p in (out / "cases").iterdir() if (p / "summary.json").exists()}


def check_table(out, n_cases):
    """One row per case, each row the case's summary, ids and directories in agreement."""
    rows = read_results(out / "results.csv")
    ids = [r["case_id"] for r in rows]
    assert len(ids) == n_cases and len(set(ids)) == n_cases, ids
    dirs = {p.name for p in (out / "cases").iterdir()}
    assert set(ids) == dirs
    runs = summaries(out)
    for row in rows:
        summary = runs[row["case_id"]]
        assert row["status"] == summary["status"]
        assert summary["case_id"] == row["case_id"]
        # Every scalar of summary.json is in the row, whatever the summary holds.
        for key, value in summary.items():
            if isinstance(value, (int, float)) and not isinstance(value, bool) and key != "wall_time":
                column = key if key in row else "summary." + key
                assert column in row, key
                assert row[column] == pytest.approx(value, rel=1e-12), key
        assert row["final_velocity_z"] == pytest.approx(summary["final_velocity"][2], rel=1e-12)
        assert row["wall_time"] > 0
    return rows


# --------------------------------------------------------------------------
# Sweep files


@pytest.mark.parametrize("text, key, fragment", [
    (SIX.replace("mode =", "modus ="), "sweep.modus", "did you mean 'mode'?"),
    (SIX.replace('"product"', '"cartesian"'), "sweep.mode", "unknown mode 'cartesian'"),
    (SIX.replace('"product"', '"zip"'), "sweep.mode", "zip needs lists of one length"),
    (SIX.replace('"threads.count"', '"threads.cuont"'), 'sweep.parameters."threads.cuont"', "did you mean 'count'?"),
    (SIX.replace('"threads.count"', '"thread.count"'), 'sweep.parameters."thread.count"', "did you mean 'threads'?"),
    (SIX.replace('"threads.count"', '"F_lbar"'), 'sweep.parameters."F_lbar"', "did you mean 'F_l_bar'?"),
    (SIX.replace("[1, 2]", "{ linspace = [1, 2] }"), 'sweep.parameters."threads.count"', "[start, stop, count]"),
    (SIX.replace("[1, 2]", "[]"), 'sweep.parameters."threads.count"', "empty"),
    (SIX.replace("tiny.toml", "missing.toml"), "sweep.base", "does not exist"),
    (SIX + '[sweep.derived]\n"time.t_end" = "8 * tau + foo"\n', 'sweep.derived."time.t_end"', "unknown name 'foo'"),
    (SIX + '[sweep.derived]\n"time.t_end" = "__import__(1)"\n', 'sweep.derived."time.t_end"', "unknown function"),
    (SIX.replace('"charge.total"', '"F_l_bar"').replace("[0.5e-9, 1.0e-9, 2.0e-9]", "[0.5, 2]")
     + '[sweep.set]\n"charge.total" = 1e-9\n', 'sweep.parameters."F_l_bar"', "both given"),
])
def test_bad_sweep_files_say_file_key_and_fix_and_write_nothing(tmp_path, text, key, fragment):
    path = write(tmp_path, text)
    with pytest.raises(CaseError) as info:
        load_sweep(path)
    message = str(info.value)
    assert message.startswith(str(path)) and f"[{key}]" in message and "Fix: " in message, message
    assert fragment in message, message
    out = tmp_path / "out"
    result = gossamer("sweep", str(path), "--out", str(out))
    assert result.returncode == 2 and fragment in result.stderr and not out.exists()


def test_target_without_its_section_is_refused(tmp_path):
    path = write(tmp_path, SIX.replace('"charge.total"', '"F_l_bar"').replace("[0.5e-9, 1.0e-9, 2.0e-9]", "[2]"),
                 base=TINY.replace('[field]\nmodel = "morley"\n', ""))
    with pytest.raises(CaseError, match=r"needs a \[field\] section"):
        load_sweep(path)


def test_product_zip_ranges_and_stable_ids(tmp_path):
    text = """
[sweep]
base = "tiny.toml"
[sweep.parameters]
"threads.count" = { linspace = [1, 3, 3] }
"air.viscosity" = { logspace = [-7, -3, 5] }
"charge.distribution" = ["tip", "uniform"]
"""
    plan = load_sweep(write(tmp_path, text))
    assert len(plan.tasks) == 3 * 5 * 2
    combos = {(t.data["threads"]["count"], t.data["air"]["viscosity"], t.data["charge"]["distribution"])
              for t in plan.tasks}
    assert len(combos) == 30
    counts = sorted({t.data["threads"]["count"] for t in plan.tasks})
    assert counts == [1, 2, 3] and all(isinstance(c, int) for c in counts)
    viscosities = sorted({t.data["air"]["viscosity"] for t in plan.tasks})
    assert viscosities[0] == pytest.approx(1e-7) and viscosities[-1] == pytest.approx(1e-3)
    ratios = [b / a for a, b in zip(viscosities, viscosities[1:])]
    assert ratios == pytest.approx([ratios[0]] * 4)  # evenly spaced in log
    for task in plan.tasks:
        assert task.case_id == case_id(task.data) and len(task.case_id) == 12
    again = load_sweep(tmp_path / "s.sweep.toml")
    assert [t.case_id for t in again.tasks] == [t.case_id for t in plan.tasks]

    zipped = load_sweep(write(tmp_path, """
[sweep]
base = "tiny.toml"
mode = "zip"
[sweep.parameters]
"threads.count" = [1, 2, 4]
"spider.mass" = { geomspace = [1e-7, 4e-7, 3] }
""", "z.sweep.toml"))
    pairs = [(t.data["threads"]["count"], t.data["spider"]["mass"]) for t in zipped.tasks]
    assert [p[0] for p in pairs] == [1, 2, 4]
    assert [p[1] for p in pairs] == pytest.approx([1e-7, 2e-7, 4e-7])


def test_normalised_targets_become_the_physical_keys(tmp_path, registry):
    k_e, g = 8.9875517923e9, 9.81
    text = """
[sweep]
base = "tiny.toml"
[sweep.parameters]
"threads.count" = [1, 3]
"F_l_bar" = [0.5, 2.0]
"F_v_bar" = [10.0]
"YI_bar" = [1e-9]
[sweep.set]
"spider.mass" = 2e-6
[sweep.derived]
"time.t_end" = "max(0.05, 2 * spider.mass / (air.viscosity * threads.count * threads.length))"
"""
    plan = load_sweep(write(tmp_path, text))
    assert len(plan.tasks) == 4
    for task in plan.tasks:
        d = task.data
        n, l_t, r_t = d["threads"]["count"], d["threads"]["length"], d["threads"]["radius"]
        E0 = registry.fields["morley"](d["field"]).far_field()
        W_s = d["spider"]["mass"] * g
        Q = d["charge"]["total"]
        assert d["spider"]["mass"] == 2e-6
        assert Q * E0 / W_s == pytest.approx(task.params["F_l_bar"], rel=1e-12)
        mu = d["air"]["viscosity"]
        assert mu * n ** 2 * math.sqrt(g) * l_t ** 3.5 / (k_e * Q ** 2) == pytest.approx(10.0, rel=1e-12)
        Y = d["threads"]["youngs_modulus"]
        assert n ** 2 * Y * math.pi * r_t ** 4 / 4 / (k_e * Q ** 2) == pytest.approx(1e-9, rel=1e-12)
        assert d["time"]["t_end"] == pytest.approx(max(0.05, 2 * 2e-6 / (mu * n * l_t)))
        assert task.params["charge.total"] == Q and task.params["time.t_end"] == d["time"]["t_end"]
        assert task.inputs["F_l_bar"] == pytest.approx(task.params["F_l_bar"])
    assert {"F_l_bar", "charge.total", "air.viscosity", "threads.youngs_modulus", "time.t_end"} <= set(plan.columns)


def test_results_table_never_loses_or_duplicates_rows(tmp_path):
    path = tmp_path / "results.csv"
    table = ResultsTable(path)
    table.add({"case_id": "a", "status": "finished", "x": 1.5})
    table.add({"case_id": "b", "status": "failed", "message": "bad, \"quoted\"\nline"})
    table.add({"case_id": "c", "status": "finished", "x": 0.1, "y": True})  # new column: rewrite
    table.add({"case_id": "b", "status": "finished", "x": 2.0})              # retried: replaced
    rows = read_results(path)
    assert [r["case_id"] for r in rows] == ["a", "b", "c"]
    assert rows[0]["x"] == 1.5 and rows[1]["x"] == 2.0 and rows[2]["y"] is True and rows[0]["y"] is None
    reloaded = ResultsTable(path)
    reloaded.add({"case_id": "d", "status": "finished", "x": 3.0})
    assert [r["case_id"] for r in read_results(path)] == ["a", "b", "c", "d"]


# --------------------------------------------------------------------------
# Running campaigns


@pytest.fixture(scope="module")
def serial_campaign(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("serial")
    path = write(tmp, SIX)
    stats = run_sweep(path, tmp / "out", echo=False)
    return tmp, path, stats


def test_serial_sweep_writes_one_row_per_case(serial_campaign):
    tmp, path, stats = serial_campaign
    out = tmp / "out"
    assert stats["finished"] == 6 and stats["failed"] == 0 and stats["ranks"] == 1
    rows = check_table(out, 6)
    combos = {(r["charge.total"], r["threads.count"]) for r in rows}
    assert combos == {(q, n) for q in (0.5e-9, 1e-9, 2e-9) for n in (1, 2)}
    for row in rows:
        resolved = (out / "cases" / row["case_id"] / "case.toml").read_text()
        assert f"count = {row['threads.count']}" in resolved
    manifest = json.loads((out / "sweep.json").read_text())
    assert manifest["sessions"][-1]["ran"] == 6 and not manifest["sessions"][-1]["interrupted"]
    # Running it again skips everything and changes no row.
    before = (out / "results.csv").read_text()
    again = run_sweep(path, out, echo=False)
    assert again["ran"] == 0 and again["skipped"] == 6
    assert (out / "results.csv").read_text() == before
    listing = list_cases(path, out)
    assert [c["state"] for c in listing] == ["finished"] * 6


def test_where_filter_and_list(tmp_path):
    path = write(tmp_path, SIX)
    result = gossamer("sweep", str(path), "--list", "--where", "threads.count=2")
    assert result.returncode == 0, result.stderr
    lines = result.stdout.strip().splitlines()
    assert len(lines) == 3 and all("threads.count=2" in line and " new " in line for line in lines)
    assert not (tmp_path / "out").exists()


@pytest.mark.mpi
@pytest.mark.skipif(MPIRUN is None, reason="mpirun not installed")
def test_mpi_sweep_on_two_ranks_matches_the_serial_one(serial_campaign, tmp_path):
    serial_out = serial_campaign[0] / "out"
    path = write(tmp_path, SIX)
    out = tmp_path / "out"
    result = mpirun(2, "sweep", str(path), "--out", str(out))
    assert result.returncode == 0, result.stderr + result.stdout
    rows = check_table(out, 6)
    assert {r["rank"] for r in rows} == {0, 1}  # both ranks computed cases
    assert "[6/6] done 6, failed 0" in result.stderr and "left" in result.stderr
    serial = {r["case_id"]: r for r in read_results(serial_out / "results.csv")}
    assert set(serial) == {r["case_id"] for r in rows}  # same ids: ids come from the resolved case
    for row in rows:
        assert row["final_velocity_z"] == pytest.approx(serial[row["case_id"]]["final_velocity_z"], rel=1e-9)
        assert row["newton_iterations"] == serial[row["case_id"]]["newton_iterations"]
    log = (out / "campaign.log").read_text().splitlines()
    assert sum(" end " in line for line in log) == 6


def test_failing_cases_are_recorded_and_the_campaign_goes_on(tmp_path):
    text = """
[sweep]
base = "tiny.toml"
mode = "zip"
[sweep.parameters]
"threads.count" = [1, 0, 1]
"solver.max_iterations" = [25, 25, 1]
"solver.ftol" = [1e-8, 1e-8, 1e-30]
"solver.stol" = [1e-12, 1e-12, 1e-30]
"time.dt_min" = [1e-12, 1e-12, 1e-3]
"""
    path = write(tmp_path, text)
    out = tmp_path / "out"
    result = gossamer("sweep", str(path), "--out", str(out))
    assert result.returncode == 1, result.stderr  # completed, with failures
    rows = {r["threads.count"] if r["solver.max_iterations"] == 25 else "newton": r
            for r in read_results(out / "results.csv")}
    assert len(rows) == 3
    assert rows[1]["status"] == "finished"
    assert rows[0]["status"] == "failed" and "threads.count" in rows[0]["message"] and "Fix:" in rows[0]["message"]
    assert rows["newton"]["status"] == "failed" and "no convergence" in rows["newton"]["message"]
    summary = json.loads((out / "cases" / rows["newton"]["case_id"] / "summary.json").read_text())
    assert summary["status"] == "failed"
    assert "done 1, failed 2" in result.stderr
    # Failed cases are skipped on a restart, and run again when asked.
    again = run_sweep(path, out, echo=False)
    assert again["ran"] == 0 and again["failed"] == 2
    retried = run_sweep(path, out, retry_failed=True, echo=False)
    assert retried["ran"] == 2 and retried["failed"] == 2
    record = json.loads((out / "cases" / rows["newton"]["case_id"] / "record.json").read_text())
    assert record["attempt"] == 2
    assert len(read_results(out / "results.csv")) == 3


@pytest.mark.mpi
@pytest.mark.skipif(MPIRUN is None, reason="mpirun not installed")
def test_interrupted_sweep_resumes_without_losing_or_repeating_cases(tmp_path):
    text = SIX.replace("[1, 2]", "[1, 2]\n\"spider.radius\" = [1e-3, 1.1e-3]")  # 12 cases
    path = write(tmp_path, text)
    out = tmp_path / "out"
    process = subprocess.Popen([*GOSSAMER, "sweep", str(path), "--out", str(out)], stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.time() + 60
    try:
        while time.time() < deadline:
            results = out / "results.csv"
            if results.exists() and len(results.read_text().splitlines()) >= 1 + 3:
                break
            time.sleep(0.05)
    finally:
        os.killpg(process.pid, signal.SIGKILL)  # as a job's time limit would
        process.wait(timeout=30)
    rows_before = read_results(out / "results.csv")
    assert 3 <= len(rows_before) < 12, "the campaign was not interrupted in the middle"
    started = {}
    interrupted = []
    for case_dir in (out / "cases").iterdir():
        if (case_dir / "summary.json").exists():
            started[case_dir.name] = json.loads((case_dir / "record.json").read_text())["started"]
        else:
            interrupted.append(case_dir.name)
    # Also a case directory left without summary by an earlier crash.
    plan = load_sweep(path)
    untouched = [t.case_id for t in plan.tasks if not (out / "cases" / t.case_id).exists()]
    (out / "cases" / untouched[0]).mkdir()
    (out / "cases" / untouched[0] / "history.csv").write_text("t\n")
    interrupted.append(untouched[0])

    result = mpirun(2, "sweep", str(path), "--out", str(out))
    assert result.returncode == 0, result.stderr
    rows = check_table(out, 12)
    assert all(r["status"] == "finished" for r in rows)
    for ident, t0 in started.items():  # finished before the kill: not run again
        assert json.loads((out / "cases" / ident / "record.json").read_text())["started"] == t0
    for ident in interrupted:  # interrupted: run again from the start
        record = json.loads((out / "cases" / ident / "record.json").read_text())
        assert record["status"] == "finished" and record["started"] > max(started.values())
    ends = [line.split()[2] for line in (out / "campaign.log").read_text().splitlines()
            if line.split()[1] == "end" and line.split()[3] == "finished"]
    assert len(ends) == len(set(ends)), "a case ran twice to completion"
    assert set(ends) <= {r["case_id"] for r in rows} and len(ends) >= 12 - 1


def test_stop_after_ends_the_session_and_the_next_one_continues(tmp_path):
    path = write(tmp_path, SIX)
    out = tmp_path / "out"
    first = run_sweep(path, out, stop_after=0.0, echo=False)
    assert first["ran"] == 0 and first["left"] == 6
    assert read_results(out / "results.csv") == []
    session = json.loads((out / "sweep.json").read_text())["sessions"][-1]
    assert session["left"] == 6 and not session["interrupted"]
    result = gossamer("sweep", str(path), "--out", str(out), "--where", "threads.count=1")
    assert result.returncode == 0, result.stderr
    rows = read_results(out / "results.csv")
    assert len(rows) == 3 and {r["threads.count"] for r in rows} == {1}
    assert [c["state"] for c in list_cases(path, out)].count("new") == 3


def test_case_ids_that_look_like_numbers_stay_text(tmp_path):
    path = tmp_path / "results.csv"
    table = ResultsTable(path)
    for ident in ("1e5663822654", "000123456789", "12345678901e"):
        table.add({"case_id": ident, "status": "finished", "x": 1.0})
    assert [r["case_id"] for r in read_results(path)] == ["1e5663822654", "000123456789", "12345678901e"]


@pytest.mark.parametrize("path", sorted((ROOT / "cases").glob("*/*.sweep.toml")), ids=lambda p: f"{p.parent.name}/{p.name}")
def test_every_sweep_file_of_the_project_expands_into_valid_cases(path):
    """The campaigns of cases/paper and cases/steady load, and every case of theirs validates."""
    plan = load_sweep(path)
    assert plan.tasks and all(task.error is None for task in plan.tasks), \
        [task.error for task in plan.tasks if task.error][:1]


def test_a_rank_done_before_the_others_waits_for_them_asleep(monkeypatch):
    """quiet_barrier polls a non-blocking barrier and sleeps between polls: a rank whose cases are done
    must not spin a core in the first collective at exit (PETSc's finalisation) while another rank still
    runs a case on it. Here the barrier completes at its fourth poll: three pauses, no busy loop."""
    import gossamer.apps.sweep.scheduler as scheduler

    class Request:
        polls = 0

        def Test(self):
            Request.polls += 1
            return Request.polls > 3

    class Comm:
        def Ibarrier(self):
            return Request()

    pauses = []
    monkeypatch.setattr(scheduler.time, "sleep", pauses.append)
    scheduler.quiet_barrier(Comm(), pause=0.05)
    assert Request.polls == 4 and pauses == [0.05] * 3


WAITING = """
import resource, sys, time
from mpi4py import MPI
from gossamer.apps.sweep.scheduler import quiet_barrier
comm = MPI.COMM_WORLD
if comm.Get_rank() == 0:
    time.sleep(2.0)
    quiet_barrier(comm)
    time.sleep(2.0)
    comm.Barrier()
else:
    cpu = [0.0, 0.0]
    for k, wait in enumerate((quiet_barrier, lambda c: c.Barrier())):
        before = resource.getrusage(resource.RUSAGE_SELF).ru_utime
        wait(comm)
        cpu[k] = resource.getrusage(resource.RUSAGE_SELF).ru_utime - before
    print(*cpu)
"""


@pytest.mark.skipif(MPIRUN is None, reason="mpirun not installed")
def test_quiet_barrier_spends_no_core_where_mpis_own_barrier_spins():
    """Under mpirun, rank 1 waits 2 s for rank 0 in quiet_barrier, then 2 s in MPI's Barrier: the first
    uses under 0.3 s of CPU (measured 0.002 s), the second (Open MPI polls) over 0.5 s (measured 0.97 s
    with the other core busy), so the check can fail."""
    env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
               OMPI_MCA_rmaps_base_oversubscribe="1")
    result = subprocess.run([MPIRUN, "-n", "2", sys.executable, "-c", WAITING], capture_output=True, text=True,
                            timeout=60, env=env)
    assert result.returncode == 0, result.stderr
    quiet, spinning = (float(v) for v in result.stdout.split())
    assert quiet < 0.3 and spinning > 0.5
