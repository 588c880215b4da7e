"""Running a campaign: one case in its directory, rank 0's table and hand-out of cases, the other ranks.

Rank 0 owns results.csv and hands out cases one at a time to whichever rank
asks (most expensive first); it computes cases too and answers the other
ranks between the time steps of its own case. A failing case is recorded and
the campaign goes on; running the same command again resumes it.
"""

from __future__ import annotations

import copy
import fcntl
import os
import shutil
import signal
import socket
import sys
import time
import traceback
from collections import deque
from datetime import datetime, timezone
from pathlib import Path

from gossamer.apps.sweep.plan import LEADING, Plan, Task, load_sweep, parse_where, same, select
from gossamer.core.case import Case
from gossamer.core.errors import CaseError, GossamerError
from gossamer.core.hookspecs import hookimpl
from gossamer.core.threads import settle_threads
from gossamer.core.vector_width import charged_nodes_of, settle_vector_width
from gossamer.io.files import to_jsonable, write_json
from gossamer.io.progress import CasesBar, interactive
from gossamer.io.results import ResultsTable, flatten_summary



def read_json(path: Path) -> dict | None:
    import json

    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


class CampaignAbort(BaseException):
    """The campaign itself broke (not the case rank 0 was running): not to be caught as a case failure."""


class _Service:
    """Observer that lets rank 0 answer the other ranks between the steps of its own case."""

    def __init__(self, callback):
        self.callback = callback

    @hookimpl
    def gossamer_step_done(self, event):
        try:
            self.callback()
        except Exception as error:
            raise CampaignAbort(f"rank 0 could not serve the other ranks: {type(error).__name__}: {error}") \
                from error


def now_iso() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def run_task(task: Task, out: Path, rank: int = 0, service=None) -> dict:
    """Run one case in out/cases/<id>/ and return its record and summary (never raises for the case)."""
    from gossamer.drivers.simulation import Simulation

    case_dir = out / "cases" / task.case_id
    previous = read_json(case_dir / "record.json") or {}
    if case_dir.exists():
        shutil.rmtree(case_dir)  # an interrupted or retried case starts from scratch
    case_dir.mkdir(parents=True)
    record = {"case_id": task.case_id, "status": "running", "message": "", "params": task.params,
              "rank": rank, "host": socket.gethostname(), "pid": os.getpid(),
              "attempt": int(previous.get("attempt", 0)) + 1, "started": time.time(),
              "started_at": now_iso()}
    write_json(case_dir / "record.json", record)
    wall0 = time.perf_counter()
    summary: dict = {}
    status, message = "failed", ""
    try:
        if task.error is not None:
            message = task.error
        else:
            manager = None
            if service is not None:
                from gossamer.core.registry import plugin_manager

                manager = plugin_manager(extra_plugins=[_Service(service)])
            case = Case(copy.deepcopy(task.data), task.source, Path(task.base_dir))
            summary = Simulation(case, case_dir, manager=manager, echo=False).run()
            status, message = summary.get("status", "failed"), summary.get("message", "")
    except GossamerError as error:
        message = str(error)
    except Exception as error:  # a broken case must not stop the campaign
        message = f"{type(error).__name__}: {error}"
        (case_dir / "error.txt").write_text(traceback.format_exc())
    record.update(status=status, message=" ".join(str(message).split()),
                  wall_time=time.perf_counter() - wall0, finished=time.time(), finished_at=now_iso())
    write_json(case_dir / "record.json", record)
    return {"case_id": task.case_id, "record": record, "summary": to_jsonable(summary)}


def make_row(task: Task, record: dict, summary: dict) -> dict:
    """One row of results.csv: leading columns, parameters, inputs, every scalar of the summary."""
    row = {"case_id": task.case_id, "status": record.get("status", "failed"),
           "message": record.get("message", ""), "wall_time": record.get("wall_time"),
           "rank": record.get("rank"), "host": record.get("host"), "finished_at": record.get("finished_at")}
    row.update(task.params)
    row.update(task.inputs)
    for key, value in flatten_summary(summary or {}).items():
        if key in ("status", "message", "case_id"):
            continue
        name = "sim_wall_time" if key == "wall_time" else key
        if name in row:
            if same(row[name], value) or (row[name] is None and value is None):
                continue  # the summary repeats an input quantity (E0, F_l_bar, ...)
            name = "summary." + key
        row[name] = value
    return row




TAG_READY, TAG_DONE, TAG_TASK, TAG_STOP = 11, 12, 13, 14


def _hms(seconds: float) -> str:
    seconds = int(round(seconds))
    h, rest = divmod(seconds, 3600)
    m, s = divmod(rest, 60)
    return f"{h}h{m:02d}m{s:02d}s" if h else (f"{m}m{s:02d}s" if m else f"{s}s")


class Campaign:
    """Rank 0 of a sweep: resume, hand out cases, collect rows, report progress."""

    def __init__(self, plan: Plan, tasks: list[Task], out: Path, comm=None, retry_failed=False,
                 dedicated_master=False, echo=True, stop_after: float | None = None):
        self.plan, self.tasks, self.out = plan, tasks, Path(out)
        self.stop_after = stop_after
        self.comm = comm
        self.size = comm.Get_size() if comm is not None else 1
        self.master_works = self.size == 1 or not dedicated_master
        self.retry_failed, self.echo = retry_failed, echo
        self.by_id = {t.case_id: t for t in tasks}
        self.pending: deque[Task] = deque()
        self.running: dict[int, Task] = {}
        self.done = self.failed = self.skipped = self.ran = 0
        self.walls: list[tuple[float, float]] = []  # (cost, wall) of the cases run now
        self.workers = set(range(1, self.size))
        self.ready: set[int] = set()
        self.last_service = 0.0
        self.last_print = 0.0
        self.where: list[str] = []
        self.bar = None  # a CasesBar on a terminal (gossamer.io.progress), else progress lines

    # -- output ----------------------------------------------------------
    def say(self, text: str) -> None:
        if self.echo and self.bar is not None:
            self.bar.write(f"sweep: {text}")
        elif self.echo:
            print(f"sweep: {text}", file=sys.stderr, flush=True)

    def log(self, text: str) -> None:
        with open(self.out / "campaign.log", "a") as handle:
            handle.write(f"{now_iso()} {text}\n")

    def progress(self, last: str = "") -> None:
        total = len(self.tasks)
        elapsed = time.perf_counter() - self.wall0
        left = "?"
        if self.walls:
            rate = sum(w for _, w in self.walls) / max(sum(c for c, _ in self.walls), 1e-300)
            remaining = sum(t.cost for t in self.pending) + 0.5 * sum(t.cost for t in self.running.values())
            ranks = self.size if self.master_works else max(self.size - 1, 1)
            left = "~" + _hms(rate * remaining / ranks)
        elif not self.pending and not self.running:
            left = "0s"
        self.last_print = time.perf_counter()
        if self.bar is not None:
            self.bar.show(self.done + self.failed, self.failed, len(self.running), left)
            return
        self.say(f"{last}[{self.done + self.failed}/{total}] done {self.done}, failed {self.failed}, "
                 f"running {len(self.running)}, waiting {len(self.pending)}; "
                 f"elapsed {_hms(elapsed)}, left {left}")

    # -- resume ------------------------------------------------------------
    def classify(self) -> None:
        """Skip finished (and failed) cases, give them a row if they lack one; queue the rest."""
        todo = []
        for task in self.tasks:
            case_dir = self.out / "cases" / task.case_id
            summary = read_json(case_dir / "summary.json")
            record = read_json(case_dir / "record.json") or {}
            finished = summary is not None and summary.get("status") == "finished"
            failed = (not finished) and ((summary is not None and summary.get("status") == "failed")
                                         or record.get("status") == "failed")
            if finished or (failed and not self.retry_failed):
                if not record or record.get("status") == "running":
                    record = {**record, "status": summary.get("status"), "message": summary.get("message", ""),
                              "wall_time": summary.get("wall_time")}
                row = self.table.get(task.case_id)
                if row is None or row.get("status") != record.get("status"):
                    self.table.add(make_row(task, record, summary or {}))
                self.skipped += 1
                if finished:
                    self.done += 1
                else:
                    self.failed += 1
                continue
            if task.case_id in self.table:
                self.table.drop(task.case_id)  # a row without its run directory: run it again
            if case_dir.exists():
                self.log(f"rerun {task.case_id} (interrupted or retried)")
            todo.append(task)
        todo.sort(key=lambda t: -t.cost)  # expensive first: the tail of the campaign stays short
        self.pending.extend(todo)

    # -- bookkeeping -----------------------------------------------------
    def started(self, task: Task, rank: int) -> None:
        self.running[rank] = task
        self.log(f"start {task.case_id} rank {rank}")

    def finished(self, result: dict, rank: int) -> None:
        task = self.running.pop(rank)
        record, summary = result["record"], result["summary"]
        self.table.add(make_row(task, record, summary))
        status = record["status"]
        self.log(f"end {task.case_id} {status} rank {rank} wall {record['wall_time']:.3f}")
        self.ran += 1
        if status == "finished":
            self.done += 1
        else:
            self.failed += 1
        self.walls.append((task.cost, record["wall_time"]))
        label = ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                          for k, v in task.params.items())
        why = f" ({record['message'][:120]})" if status != "finished" else ""
        self.progress(f"{task.case_id} {status} in {record['wall_time']:.1f} s on rank {rank} "
                      f"[{label}]{why}\n       ")

    def accepting(self) -> bool:
        """False once --stop-after has passed: running cases end, no new one starts."""
        return self.stop_after is None or time.perf_counter() - self.wall0 < self.stop_after

    # -- MPI ---------------------------------------------------------------
    def give(self, rank: int) -> None:
        if self.pending and self.accepting():
            task = self.pending.popleft()
            self.started(task, rank)
            self.comm.send(task, dest=rank, tag=TAG_TASK)
        else:
            self.comm.send(None, dest=rank, tag=TAG_STOP)
            self.workers.discard(rank)

    def service(self, force: bool = False) -> None:
        """Answer every waiting message of the other ranks (rank 0 only, never blocks)."""
        if self.comm is None or self.size == 1:
            return
        now = time.perf_counter()
        if not force and now - self.last_service < 0.01:
            return
        self.last_service = now
        from mpi4py import MPI

        status = MPI.Status()
        while self.comm.Iprobe(source=MPI.ANY_SOURCE, tag=MPI.ANY_TAG, status=status):
            source, tag = status.Get_source(), status.Get_tag()
            message = self.comm.recv(source=source, tag=tag)
            if tag == TAG_DONE:
                self.finished(message, source)
            self.ready.add(source)
            if tag in (TAG_READY, TAG_DONE):
                self.give(source)
        if now - self.last_print > 60.0:
            self.progress()

    # -- the whole campaign ------------------------------------------------
    def run(self) -> dict:
        out = self.out
        out.mkdir(parents=True, exist_ok=True)
        lock = open(out / ".sweep.lock", "w")
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            lock.close()
            raise CaseError(str(out), "", "another sweep is running in this directory",
                            "wait for it to end, or give another --out") from None
        self.wall0 = self.last_print = time.perf_counter()
        started_at = now_iso()
        interrupted = True

        def terminate(signum, frame):  # a job's time limit: leave through the finally below
            raise SystemExit(128 + signum)

        previous = signal.signal(signal.SIGTERM, terminate)
        try:
            self.table = ResultsTable(out / "results.csv", LEADING)
            if not self.table.path.exists():
                self.table.rewrite()  # the header, so that the table exists from the start
            self.write_manifest(None)
            self.classify()
            total = len(self.tasks)
            how = (f"{self.size} ranks" + ("" if self.master_works else " (rank 0 only coordinates)")
                   if self.size > 1 else "1 process (serial)")
            self.say(f"{self.plan.sweep_file.name}: {total} cases -> {out}; {self.skipped} done earlier "
                     f"({self.failed} failed), {len(self.pending)} to run on {how}"
                     + (f"; {self.plan.duplicates} duplicate combinations merged" if self.plan.duplicates else ""))
            self.log(f"session start: {len(self.pending)} to run, {self.skipped} skipped, {self.size} ranks")
            if self.echo and interactive():
                self.bar = CasesBar(total, self.done + self.failed)
            # Give every rank its first case before rank 0 starts one of its own (building a
            # large case can take seconds, during which rank 0 answers nobody).
            wait_until = time.perf_counter() + 10.0
            while len(self.ready) < self.size - 1 and self.pending and time.perf_counter() < wait_until:
                self.service(force=True)
                time.sleep(0.002)
            while self.master_works and self.pending and self.accepting():
                self.service(force=True)
                if not self.pending or not self.accepting():
                    break
                task = self.pending.popleft()
                self.started(task, 0)
                result = run_task(task, out, 0, self.service if self.size > 1 else None)
                self.finished(result, 0)
            while self.workers:
                self.service(force=True)
                time.sleep(0.01)
            interrupted = False
        finally:
            wall = time.perf_counter() - self.wall0
            session = {"started_at": started_at, "wall_time": wall, "ranks": self.size,
                       "master_works": self.master_works, "ran": self.ran, "skipped": self.skipped,
                       "finished": self.done, "failed": self.failed, "left": len(self.pending),
                       "interrupted": interrupted, "where": self.where}
            if hasattr(self, "table"):
                self.write_manifest(session)
                state = "interrupted" if interrupted else (f"stopped, {len(self.pending)} left"
                                                           if self.pending else "complete")
                self.log(f"session end: wall {wall:.1f} s, ran {self.ran}, {state}")
            if self.bar is not None:
                self.bar.close()
                self.bar = None
            signal.signal(signal.SIGTERM, previous)
            fcntl.flock(lock, fcntl.LOCK_UN)
            lock.close()
        if self.pending:
            self.say(f"stopped after {_hms(wall)} (--stop-after): {len(self.pending)} cases left; "
                     f"run the same command again to continue")
        self.say(f"campaign {'complete' if not self.pending else 'session over'} in {_hms(wall)} ({wall:.1f} s) "
                 f"on {self.size} rank(s): {self.done} finished, {self.failed} failed, {self.ran} run now "
                 f"-> {out / 'results.csv'}")
        return {"cases": len(self.tasks), "finished": self.done, "failed": self.failed, "ran": self.ran,
                "skipped": self.skipped, "left": len(self.pending), "wall_time": wall, "ranks": self.size}

    def write_manifest(self, session: dict | None) -> None:
        path = self.out / "sweep.json"
        manifest = read_json(path) or {}
        sessions = manifest.get("sessions", [])
        if session is not None:
            sessions.append(session)
        shutil.copyfile(self.plan.sweep_file, self.out / "sweep.toml")
        manifest.update({
            "sweep_file": str(self.plan.sweep_file), "base": str(self.plan.base_file), "mode": self.plan.mode,
            "figure": self.plan.figure, "description": self.plan.description, "columns": self.plan.columns,
            "cases": sorted(set(manifest.get("cases", [])) | {t.case_id for t in self.tasks}),
            "sessions": sessions,
        })
        write_json(path, manifest)


def worker(comm, out: Path) -> None:
    """A rank other than 0: ask for a case, run it, send its record, until told to stop."""
    from mpi4py import MPI

    rank = comm.Get_rank()
    comm.send({"host": socket.gethostname()}, dest=0, tag=TAG_READY)
    status = MPI.Status()
    while True:
        while not comm.Iprobe(source=0, tag=MPI.ANY_TAG, status=status):
            time.sleep(0.002)  # do not spin a core that a case could use
        task = comm.recv(source=0, tag=status.Get_tag())
        if status.Get_tag() == TAG_STOP:
            return
        comm.send(run_task(task, out, rank), dest=0, tag=TAG_DONE)


def quiet_barrier(comm, pause: float = 0.05) -> None:
    """Wait for every rank of ``comm`` without spinning a core: a rank done before the others would
    otherwise busy-wait in the first collective at exit (PETSc's finalisation), beside a rank still running
    a case."""
    request = comm.Ibarrier()
    while not request.Test():
        time.sleep(pause)


def most_charged_nodes(tasks: list[Task]) -> int:
    """The most charged nodes of any case among ``tasks`` (their scenes built without a field: numpy only).

    A case whose scene cannot be built counts none here; it fails in its own run, and the campaign goes on.
    """
    most = 0
    for task in tasks:
        if task.data is None:
            continue
        try:
            most = max(most, charged_nodes_of(Case(copy.deepcopy(task.data), task.source, Path(task.base_dir))))
        except Exception:  # its own run reports why, as a failed case
            continue
    return most


def run_sweep(sweep_file, out, overrides=(), where=(), retry_failed=False, dedicated_master=False,
              echo=True, comm=None, stop_after: float | None = None) -> dict:
    """Run (or resume) a campaign on every rank of ``comm`` (COMM_WORLD by default).

    Returns the campaign statistics on rank 0 and ``{"worker": True}`` on the others.
    """
    from gossamer.solve.petsc import init_petsc

    init_petsc()
    from mpi4py import MPI

    comm = comm or MPI.COMM_WORLD
    out = Path(out)
    if comm.Get_rank() != 0:
        error, charged = comm.bcast(None, root=0)
        if error is not None:
            return {"worker": True, "refused": error}
        settle_vector_width(charged)
        settle_threads(comm.Get_size())
        worker(comm, out)
        quiet_barrier(comm)
        return {"worker": True}
    error, charged = None, 0
    try:
        plan = load_sweep(sweep_file, list(overrides))
        tasks = select(plan, parse_where(list(where)))
        if not tasks:
            raise CaseError(str(sweep_file), "--where", "no case of the sweep matches the filters",
                            "check the values given to --where")
        charged = most_charged_nodes(tasks)
        settle_vector_width(charged)  # every rank the same width, before any case's kernels are imported
        settle_threads(comm.Get_size())
    except GossamerError as problem:
        error = problem
    if comm.Get_size() > 1:
        comm.bcast((None if error is None else str(error), charged), root=0)
    if error is not None:
        raise error
    campaign = Campaign(plan, tasks, out, comm if comm.Get_size() > 1 else None, retry_failed,
                        dedicated_master, echo, stop_after)
    campaign.where = list(where)
    stats = campaign.run()
    if comm.Get_size() > 1:   # every worker has been told to stop (an error above ends the job instead)
        quiet_barrier(comm)
    return stats


def list_cases(sweep_file, out, overrides=(), where=()) -> list[dict]:
    """The cases of a sweep and their state in ``out`` (nothing is written)."""
    plan = load_sweep(sweep_file, list(overrides))
    rows = []
    for task in select(plan, parse_where(list(where))):
        case_dir = Path(out) / "cases" / task.case_id if out else None
        state = "new"
        if task.error:
            state = "invalid"
        if case_dir is not None and case_dir.exists():
            summary = read_json(case_dir / "summary.json")
            record = read_json(case_dir / "record.json") or {}
            state = (summary or {}).get("status") or record.get("status") or "interrupted"
            if state == "running":
                state = "interrupted"
        rows.append({"index": task.index, "case_id": task.case_id, "state": state, "params": task.params,
                     "error": task.error})
    return rows


