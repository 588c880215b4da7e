"""The Python API: run a case and read a run back, from scripts and notebooks (docs/python.md).

``gossamer.run(case)`` runs a case (a path, a dict of sections or a ``Case``)
and returns a :class:`Result`; ``gossamer.load(run_dir)`` reads a run
directory that ``gossamer run`` or ``gossamer.run(..., out=DIR)`` wrote,
finished, failed or still running; ``gossamer.sweep(sweep_file, out)`` runs
a small campaign in this process and returns its results table.
"""

from __future__ import annotations

import copy
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gossamer.core.case import Case, load_case, read_toml, set_dotted, validate
from gossamer.core.errors import CaseError
from gossamer.core.hookspecs import hookimpl
from gossamer.io.history import COLUMNS


class History(Mapping):
    """The spider's trajectory and the solver's counts per accepted step: numpy arrays by history.csv column.

    Columns: t, dt (s), x, y, z (m), vx, vy, vz (m/s), newton_its, linear_its, residual (scaled), rejected.
    """

    def __init__(self, columns: dict[str, np.ndarray]):
        self._columns = columns

    def __getitem__(self, name: str) -> np.ndarray:
        return self._columns[name]

    def __iter__(self):
        return iter(self._columns)

    def __len__(self) -> int:
        return len(self._columns)

    @property
    def steps(self) -> int:
        return len(self._columns["t"]) if "t" in self._columns else 0

    def to_pandas(self):
        """A pandas DataFrame of the columns (pandas is not a dependency of Gossamer: install it to use this)."""
        try:
            import pandas
        except ImportError:
            raise ImportError("Result.history.to_pandas() needs pandas: pip install pandas") from None
        return pandas.DataFrame(dict(self._columns))

    @classmethod
    def from_rows(cls, rows: list[tuple]) -> "History":
        table = np.array(rows, dtype=float).reshape(len(rows), len(COLUMNS))
        return cls({name: table[:, k] for k, name in enumerate(COLUMNS)})

    @classmethod
    def read(cls, path: Path) -> "History":
        if not path.exists():
            return cls.from_rows([])
        table = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
        return cls({name: table[:, k] for k, name in enumerate(COLUMNS)})


@dataclass
class Frame:
    """One VTK frame of a run: the time (s), the node positions (n, 3) in m and the point arrays."""

    t: float
    path: Path

    @property
    def mesh(self):
        from gossamer.io.vtk import read_frame

        return read_frame(self.path)

    @property
    def points(self) -> np.ndarray:
        return np.asarray(self.mesh.points)

    @property
    def point_data(self) -> dict[str, np.ndarray]:
        return {name: np.asarray(values) for name, values in self.mesh.point_data.items()}

    def to_pyvista(self):
        """The frame as a pyvista mesh (for plotting in a notebook)."""
        import pyvista

        return pyvista.read(self.path)


class Frames(Sequence):
    """The VTK series of a run, read lazily: ``len(frames)``, ``frames[-1].points``."""

    def __init__(self, run_dir: Path | None):
        self._entries: list[tuple[float, Path]] = []
        pvd = run_dir / "threads.pvd" if run_dir is not None else None
        if pvd is not None and pvd.exists():
            from gossamer.io.vtk import read_collection

            self._entries = read_collection(pvd)

    def __len__(self) -> int:
        return len(self._entries)

    def __getitem__(self, index):
        if isinstance(index, slice):
            return [Frame(t, path) for t, path in self._entries[index]]
        t, path = self._entries[index]
        return Frame(t, path)

    @property
    def times(self) -> np.ndarray:
        return np.array([t for t, _ in self._entries])


@dataclass
class Result:
    """A run: its resolved case, summary.json, history, VTK frames and the state it ended in.

    ``positions`` (n_nodes, 3, m) and ``velocities`` (n_nodes, 3, m/s) are the last state: the
    simulation's own for a run of this process, the last VTK frame's for a run read back (None
    without frames). ``out`` is the run directory, or None for a run that wrote nothing.
    """

    case: Case
    summary: dict
    history: History
    frames: Frames
    out: Path | None = None
    positions: np.ndarray | None = None
    velocities: np.ndarray | None = None

    @property
    def status(self) -> str:
        """finished, failed, or running (a run directory without summary.json)."""
        return self.summary.get("status", "running")


class _HistoryRecorder:
    """A step observer that keeps the history in memory (a run that writes no directory)."""

    def __init__(self):
        self.rows: list[tuple] = []

    @hookimpl
    def gossamer_step_done(self, event):
        x, v = event.q[:3], event.v[:3]
        self.rows.append((event.t, event.dt, *x, *v, event.newton_iterations, event.linear_iterations,
                          event.residual, event.rejected))


def resolve_case(case, overrides: Mapping | None = None) -> Case:
    """A ``Case`` from a path, a dict of sections or a Case, with ``overrides`` ({"threads.count": 4})."""
    overrides = dict(overrides or {})
    if isinstance(case, Case):
        if not overrides:
            return case
        raw, source, base = copy.deepcopy(case.data), case.source, case.base_dir
    elif isinstance(case, (str, Path)):
        path = Path(case)
        raw, source, base = read_toml(path), str(path), path.parent
    elif isinstance(case, Mapping):
        raw, source, base = copy.deepcopy(dict(case)), "<dict>", Path.cwd()
    else:
        raise CaseError("<python>", "case", f"a case is a path, a dict or a gossamer.Case, got {type(case).__name__}",
                        "pass the path of a case file or a dict of sections")
    for key, value in overrides.items():
        set_dotted(raw, key, value, source="overrides")
    return Case(validate(raw, source), source, base)


def run(case, out: str | Path | None = None, overrides: Mapping | None = None, quiet: bool = False) -> Result:
    """Run a case and return its :class:`Result`.

    ``case``: a case file's path, a dict of sections (as a case file, in SI units) or a ``Case``;
    ``overrides``: dotted keys as ``--set`` takes them, ``{"threads.count": 4, "charge.total": 5e-9}``;
    ``out``: a run directory, written exactly as ``gossamer run`` writes it (None: nothing is written;
    the history is kept in memory, there are no frames); ``quiet``: no progress lines.
    Raises ``gossamer.CaseError`` for a refused case, before anything is written.
    """
    from gossamer.core.registry import plugin_manager
    from gossamer.drivers.simulation import Simulation

    resolved = resolve_case(case, overrides)
    recorder = _HistoryRecorder() if out is None else None
    manager = plugin_manager(extra_plugins=[recorder] if recorder is not None else [])
    sim = Simulation(resolved, out, manager=manager, echo=not quiet)
    summary = sim.run()
    if out is not None:
        result = load(out)
    else:
        result = Result(resolved, summary, History.from_rows(recorder.rows), Frames(None))
    n3 = 3 * sim.scene.n_nodes
    result.positions = sim.integrator.q[:n3].reshape(-1, 3).copy()
    result.velocities = sim.integrator.v[:n3].reshape(-1, 3).copy()
    return result


def load(run_dir: str | Path) -> Result:
    """Read a run directory (finished, failed or still running) into a :class:`Result`."""
    run_dir = Path(run_dir)
    if not (run_dir / "case.toml").exists():
        raise CaseError(str(run_dir), "", "is not a run directory (no case.toml)",
                        "give the --out directory of a gossamer run")
    case = load_case(run_dir / "case.toml")
    summary_path = run_dir / "summary.json"
    summary = json.loads(summary_path.read_text()) if summary_path.exists() else {}
    frames = Frames(run_dir)
    result = Result(case, summary, History.read(run_dir / "history.csv"), frames, out=run_dir)
    if len(frames):
        last = frames[-1]
        result.positions = last.points
        result.velocities = last.point_data.get("velocity")
    return result


def sweep(sweep_file: str | Path, out: str | Path, overrides: Mapping | None = None,
          where: Mapping | None = None, quiet: bool = True) -> list[dict]:
    """Run (or resume) a campaign serially in this process; returns its results.csv rows.

    ``overrides`` are dotted case keys of every case (``--set``), ``where`` selects cases by parameter
    (``{"threads.count": [1, 2]}``, ``--where``). Campaigns of many cases belong to ``mpirun -n K gossamer
    sweep``: the same files, spread over the ranks, resumable (docs/campaigns.md).
    """
    from gossamer.apps.sweep.scheduler import run_sweep
    from gossamer.io.results import read_results

    sets = [f"{key}={json.dumps(value)}" for key, value in (overrides or {}).items()]
    filters = [f"{key}={','.join(json.dumps(v) for v in (values if isinstance(values, list) else [values]))}"
               for key, values in (where or {}).items()]
    run_sweep(sweep_file, out, sets, filters, echo=not quiet)
    return read_results(Path(out) / "results.csv")
