"""One run of a case: scene, active terms, solver, time loop and output.

Everything that can refuse a case (validation, plugins, field model, term
options) happens in the constructor, before anything is written.
"""

from __future__ import annotations

import sys
import time as clock
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .assembler import Assembler
from .case import Case, suggest
from .errors import CaseError, RunFailure
from .force_term import StepContext
from .io.files import write_atomic, write_json
from .io.history import HistoryWriter
from .io.vtk import SeriesWriter
from .plugins import build_registry, plugin_manager
from .scene import build_scene
from .solver import NewtonSolver
from .stepping import Integrator, StepFailure


@dataclass
class StepEvent:
    """What observers of ``gossamer_step_done`` receive."""

    t: float
    dt: float
    newton_iterations: int
    q: np.ndarray
    v: np.ndarray
    scene: object


def build_field(case: Case, registry):
    if not case.has("field"):
        return None
    model = case["field"]["model"]
    if model not in registry.fields:
        raise CaseError(case.source, "field.model", f"unknown field model '{model}'",
                        suggest(model, registry.fields).replace("valid keys", "registered models"))
    return registry.fields[model](case["field"], case.source)


def select_terms(scene, case: Case, registry):
    """Active force terms and, for the others, why they were left out."""
    plugins = case["plugins"]
    for key in ("extra", "disable"):
        for name in plugins[key]:
            if name not in registry.forces:
                raise CaseError(case.source, f"plugins.{key}", f"unknown force term '{name}'",
                                suggest(name, registry.forces).replace("valid keys", "registered terms"))
    for name, value in plugins.items():
        if name in ("extra", "disable"):
            continue
        if name not in registry.forces or not isinstance(value, dict):
            raise CaseError(case.source, f"plugins.{name}", f"no force term '{name}' takes options",
                            suggest(name, registry.forces).replace("valid keys", "registered terms"))
    active, left_out = [], {}
    for name in sorted(registry.forces, key=lambda n: (getattr(registry.forces[n], "order", 50), n)):
        cls = registry.forces[name]
        if name in plugins["disable"]:
            left_out[name] = "disabled by [plugins] disable"
            continue
        if not cls.automatic and name not in plugins["extra"]:
            left_out[name] = "not requested ([plugins] extra)"
            continue
        reason = cls.left_out(scene)
        if reason:
            left_out[name] = reason
            continue
        active.append(cls(scene, plugins.get(name, {})))
    return active, left_out


class Simulation:
    """Build everything for a case; :meth:`run` marches it to ``t_end``."""

    def __init__(self, case: Case, out_dir: Path | str | None = None, manager=None, echo=True):
        self.case = case
        self.manager = manager or plugin_manager()
        self.registry = build_registry(self.manager)
        field_model = build_field(case, self.registry)
        self.scene = build_scene(case, field_model)
        self.terms, self.left_out = select_terms(self.scene, case, self.registry)
        self.assembler = Assembler(self.scene, self.terms)
        self.solver = NewtonSolver(self.assembler, case["solver"])
        self.integrator = Integrator(self.scene, self.assembler, self.solver, self.terms,
                                     case["time"], case["solver"]["predictor"])
        self.out_dir = Path(out_dir) if out_dir is not None else None
        self.echo = echo
        self.observers = self.manager.hook.gossamer_step_done.get_hookimpls()

    def say(self, text: str) -> None:
        if self.echo:
            print(text, file=sys.stderr, flush=True)

    def describe(self) -> str:
        lines = [f"case {self.case.source} (id {self.case.case_id}): {self.scene.n_threads} thread(s) x "
                 f"{self.scene.nodes_per_thread} nodes, {self.scene.ndof} DOFs "
                 f"({self.assembler.n_free} free), {self.assembler.n_values} Jacobian entries"]
        lines.append("active terms: " + ", ".join(t.name for t in self.terms))
        for name, reason in self.left_out.items():
            lines.append(f"left out: {name} ({reason})")
        return "\n".join(lines)

    def frame_data(self, q, step):
        """Per-node force of each active term, for the VTK frames."""
        forces = self.assembler.term_forces(q, step)
        n3 = 3 * self.scene.n_nodes
        return {f"force_{name}": f[:n3].reshape(-1, 3) for name, f in forces.items()}

    def run(self) -> dict:
        """March to t_end, writing output as it goes; returns the summary."""
        case, scene, integ = self.case, self.scene, self.integrator
        t_end = case["time"]["t_end"]
        every = case["output"]["every"]
        out = self.out_dir
        series = history = None
        if out is not None:
            out.mkdir(parents=True, exist_ok=True)
            write_atomic(out / "case.toml", case.to_toml())
            history = HistoryWriter(out / "history.csv")
            if case["output"]["vtk"]:
                series = SeriesWriter(out)
        self.say(self.describe())

        stats = dict(steps=0, rejected_steps=0, newton_iterations=0, linear_iterations=0,
                     dt_min_used=np.inf, dt_max_used=0.0, largest_rejected_dt=0.0, last_residual=np.nan)
        wall0, cpu0 = clock.perf_counter(), clock.process_time()
        next_frame = 0.0
        status, message = "finished", ""
        last_progress = wall0
        progress_every = case["output"]["progress"]

        def frame():
            step = StepContext(integ.t, max(integ.dt, 1e-300), integ.q, integ.v)
            series.write(scene, integ.q, integ.v, integ.t, self.frame_data(integ.q, step))

        if series is not None:
            frame()
            next_frame = every
        try:
            while integ.t < t_end * (1.0 - 1e-12):
                record, rejected = integ.advance(t_end - integ.t)
                stats["steps"] += 1
                stats["rejected_steps"] += len(rejected)
                stats["newton_iterations"] += record.iterations + sum(r.iterations for r in rejected)
                stats["linear_iterations"] += record.linear_iterations
                stats["dt_min_used"] = min(stats["dt_min_used"], record.dt)
                stats["dt_max_used"] = max(stats["dt_max_used"], record.dt)
                stats["last_residual"] = record.residual
                if rejected:
                    stats["largest_rejected_dt"] = max(stats["largest_rejected_dt"],
                                                       max(r.dt for r in rejected))
                x0, v0 = integ.q[:3], integ.v[:3]
                if history is not None:
                    history.write(integ.t, record.dt, x0, v0, record.iterations, record.linear_iterations,
                                  record.residual, len(rejected))
                if series is not None and integ.t >= next_frame * (1 - 1e-9):
                    frame()
                    while next_frame <= integ.t * (1 + 1e-9):
                        next_frame += every
                if self.observers:
                    self.manager.hook.gossamer_step_done(event=StepEvent(
                        integ.t, record.dt, record.iterations, integ.q, integ.v, scene))
                now = clock.perf_counter()
                if progress_every and now - last_progress >= progress_every:
                    last_progress = now
                    self.say(f"t={integ.t:.5g}/{t_end:g} s  dt={record.dt:.3g} s  newton={record.iterations}"
                             f"  z={x0[2]:.5g} m  vz={v0[2]:.4g} m/s")
        except (StepFailure, RunFailure) as error:
            status, message = "failed", str(error)
            self.say(f"run failed: {message}")
        finally:
            if history is not None:
                history.close()
        if series is not None and (not series.entries or series.entries[-1][0] < integ.t):
            frame()

        summary = {
            "status": status,
            "message": message,
            "case_id": case.case_id,
            "plugins": [t.name for t in self.terms],
            "left_out": self.left_out,
            "t_end": integ.t,
            "t_end_requested": t_end,
            **stats,
            "wall_time": clock.perf_counter() - wall0,
            "cpu_time": clock.process_time() - cpu0,
            "final_position": integ.q[:3].tolist(),
            "final_velocity": integ.v[:3].tolist(),
            "reference_force": scene.reference_force,
        }
        if stats["steps"] == 0:
            summary["dt_min_used"] = None
        if out is not None:
            write_json(out / "summary.json", summary)
        self.solver.destroy()
        return summary


def run_case(case: Case, out_dir=None, echo=True, manager=None) -> dict:
    return Simulation(case, out_dir, manager=manager, echo=echo).run()


def default_out_dir(case_path: str | Path) -> Path:
    return Path("runs") / Path(case_path).stem
