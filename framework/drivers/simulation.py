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

from gossamer.core.case import Case, suggest
from gossamer.core.constants import normalised_quantities
from gossamer.core.errors import CaseError, PluginError, RunFailure
from gossamer.core.force_term import MatrixFreeTerm, StepContext
from gossamer.core.observables import ShapeTracker, steady_state
from gossamer.core.registry import build_registry, plugin_manager
from gossamer.core.scene import build_scene
from gossamer.core.threads import settle_threads
from gossamer.core.vector_width import describe_width, settle_vector_width, wide_vectors
from gossamer.drivers.settings import automatic_settings
from gossamer.io.checkpoint import load_checkpoint, save_checkpoint
from gossamer.io.files import write_atomic, write_json
from gossamer.io.history import HistoryWriter
from gossamer.io.progress import run_progress
from gossamer.io.vtk import SeriesWriter
from gossamer.solve.assembler import Assembler
from gossamer.solve.newton import NewtonSolver
from gossamer.solve.stepping import Integrator, StepFailure


@dataclass
class StepEvent:
    """What observers of ``gossamer_step_done`` receive."""

    t: float
    dt: float
    newton_iterations: int
    q: np.ndarray
    v: np.ndarray
    scene: object
    linear_iterations: int = 0
    residual: float = 0.0  # the scaled residual's max-norm at the end of the step's Newton solve
    rejected: int = 0      # steps tried and rejected before this one was accepted


def build_field(case: Case, registry):
    if not case.has("field"):
        return None
    model = case["field"]["model"]
    if model not in registry.fields:
        raise CaseError(case.source, "field.model", f"unknown field model '{model}'",
                        suggest(model, registry.fields).replace("valid keys", "registered models"))
    return registry.fields[model](case["field"], case.source)


def unknown_term_fix(name: str, registry) -> str:
    """The fix for a term name no plugin registers: a close name, or how to see what is installed."""
    close = suggest(name, registry.forces)
    if close.startswith("did you mean"):
        return close
    return ("registered terms: " + ", ".join(sorted(registry.forces)) + "; `gossamer plugins` lists what is "
            "installed in this environment (a plugin package must be pip-installed where gossamer is)")


def select_terms(scene, case: Case, registry):
    """Active force terms and, for the others, why they were left out."""
    plugins = case["plugins"]
    for key in ("extra", "disable"):
        for name in plugins[key]:
            if name not in registry.forces:
                raise CaseError(case.source, f"plugins.{key}", f"unknown force term '{name}'",
                                unknown_term_fix(name, registry))
    for name, value in plugins.items():
        if name in ("extra", "disable"):
            continue
        if name not in registry.forces or not isinstance(value, dict):
            raise CaseError(case.source, f"plugins.{name}", f"no force term '{name}' takes options",
                            unknown_term_fix(name, registry))
    active, left_out = [], {}
    for name in sorted(registry.forces, key=lambda n: (registry.forces[n].order, n)):
        cls = registry.forces[name]
        if name in plugins["disable"]:
            left_out[name] = "disabled by [plugins] disable"
            continue
        if not cls.automatic and name not in plugins["extra"]:
            left_out[name] = "not requested ([plugins] extra)"
            continue
        reason = cls.left_out(scene)
        if reason and name in plugins["extra"]:
            raise CaseError(case.source, "plugins.extra", f"force term '{name}' is requested but cannot run in "
                            f"this scene: {reason}", f"give the scene what the term needs, or remove '{name}' "
                            "from [plugins] extra")
        if reason:
            left_out[name] = reason
            continue
        active.append(cls(scene, plugins.get(name, {})))
    return active, left_out


SUMMARY_QUANTITIES = ("E0", "W_s", "F_l_bar", "F_v_bar", "YI_bar")  # the normalised quantities in summary.json


class Simulation:
    """Build everything for a case; :meth:`run` marches it to ``t_end``."""

    def __init__(self, case: Case, out_dir: Path | str | None = None, manager=None, echo=True):
        self.case = case
        self.manager = manager or plugin_manager()
        self.registry = build_registry(self.manager)
        field_model = build_field(case, self.registry)
        self.mode = case["time"]["mode"]
        if self.mode == "terminal":  # the far field, uniform: every term is translation invariant
            from gossamer.drivers.terminal import check_case, far_field_model

            check_case(case)
            field_model = far_field_model(case, self.registry, field_model)
        self.scene = build_scene(case, field_model)
        settle_vector_width(int(self.scene.charged_nodes.size))  # before the terms compile their kernels
        self.threads, self.threads_why = settle_threads()
        self.terms, self.left_out = select_terms(self.scene, case, self.registry)
        if self.mode == "terminal":
            from gossamer.drivers.terminal import check_terms

            check_terms(self.terms, case)
        self.assembler = Assembler(self.scene, self.terms)
        self.settings = automatic_settings(case, self.scene, self.assembler)
        self.solver = NewtonSolver(self.assembler, self.settings.solver)
        self.integrator = Integrator(self.scene, self.assembler, self.solver, self.terms,
                                     self.settings.time, self.settings.solver["predictor"])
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
        if self.solver.lean_lu is not None:
            lines.append(f"lean preconditioner: substructured LU ({self.solver.lean_lu_note})")
        elif self.solver.P_lean is not None:
            lines.append("lean preconditioner: PETSc's sparse LU" +
                         (f" (not substructured: {self.solver.lean_lu_note})" if self.solver.lean_lu_note else ""))
        lines.extend(f"{term.name}: {note}" for term in self.terms if isinstance(term, MatrixFreeTerm) and (note := term.method_note()))
        lines.append(f"compiled kernels' vectors: {describe_width()}")
        lines.append(f"compiled kernels' threads: {self.threads} ({self.threads_why})")
        lines.extend(f"automatic {note}" for note in self.settings.notes())
        return "\n".join(lines)

    def current_context(self, dt: float) -> StepContext:
        """A step context whose velocity (q - q_old)/dt is the current one (for drag output)."""
        integ = self.integrator
        return StepContext(integ.t - dt, dt, integ.q - dt * integ.v, integ.v)

    def frame_data(self, dt: float):
        """Per-node force of each active term at the current state, for the VTK frames."""
        try:
            forces = self.assembler.term_forces(self.integrator.q, self.current_context(dt))
        except (PluginError, RunFailure):  # a term refuses this state: the frame keeps the geometry
            return {}
        n3 = 3 * self.scene.n_nodes
        return {f"force_{name}": f[:n3].reshape(-1, 3) for name, f in forces.items()}

    def force_balance(self, dt: float) -> dict:
        """Total z force of each term on the whole network (N) at the current state."""
        forces = self.assembler.term_forces(self.integrator.q, self.current_context(dt))
        n3 = 3 * self.scene.n_nodes
        return {name: float(f[2:n3:3].sum()) for name, f in forces.items()}

    def observables(self, times, vz, dt_last, shape: ShapeTracker, steady: dict | None = None) -> dict:
        """Steady state, normalised quantities and shape figures for summary.json.

        ``steady`` (steady, terminal_velocity, steady_time) replaces the judgement of
        the track (times, vz) when the caller knows it (the terminal solve).
        """
        case = self.case
        E0 = self.scene.field_model.far_field() if self.scene.field_model is not None else None
        norm = normalised_quantities(case, E0)
        v_char = norm["v_charac"] if norm["Q_t"] else None  # v_bar is defined for charged threads only
        v_floor = 1e-3 * abs(v_char) if v_char else 1e-6
        out = dict(steady) if steady is not None else steady_state(
            np.asarray(times), np.asarray(vz), case["output"]["steady_window"], case["output"]["steady_rtol"],
            v_floor)
        out["v_bar"] = out["terminal_velocity"] / v_char if v_char and out["terminal_velocity"] is not None else None
        out.update({k: norm[k] for k in SUMMARY_QUANTITIES})
        out.update(shape.cone(self.integrator.q))
        out["warnings"] = []
        touching = 2.0 * case["threads"]["radius"]
        if out["min_thread_distance"] is not None and out["min_thread_distance"] < touching:
            when = ("in the terminal state" if out["min_thread_distance_time"] is None
                    else f"at t={out['min_thread_distance_time']:.6g} s")
            out["warnings"].append(
                f"nodes of two threads came {out['min_thread_distance']:.3g} m apart {when}, closer than two "
                f"thread radii ({touching:g} m): the threads touched (the model has no contact)")
        try:
            balance = self.force_balance(dt_last)
        except (PluginError, RunFailure):  # the run already failed on this term; keep the summary
            balance = None
        out["force_balance"] = balance
        out["force_imbalance"] = abs(sum(balance.values())) / self.scene.reference_force if balance else None
        return out

    def summary_head(self, status: str, message: str, mode: str) -> dict:
        """The first entries of summary.json, the same for a march and a terminal solve."""
        return {"status": status, "message": message, "mode": mode, "case_id": self.case.case_id,
                "plugins": [t.name for t in self.terms], "left_out": self.left_out, "wide_vectors": wide_vectors(),
                "threads": self.threads,
                "automatic": {key: value for key, (value, _) in self.settings.chosen.items()}}

    def step_done(self, record, rejected: int = 0) -> None:
        """Tell the ``gossamer_step_done`` observers about the step just accepted."""
        if self.observers:
            integ = self.integrator
            self.manager.hook.gossamer_step_done(event=StepEvent(
                integ.t, record.dt, record.iterations, integ.q, integ.v, self.scene, record.linear_iterations,
                record.residual, rejected))

    def run(self, resume: bool = False) -> dict:
        """March to t_end, writing output as it goes; returns the summary.

        With ``resume``, a run directory's checkpoint (written at every frame) is
        loaded and the run continues from it exactly as if never interrupted.
        With ``time.mode = "terminal"`` the terminal state is solved for instead
        (``gossamer.drivers.terminal.run_terminal``; no checkpoint, ``resume`` starts afresh).
        """
        if self.mode == "terminal":
            from gossamer.drivers.terminal import run_terminal

            return run_terminal(self)
        case, scene, integ = self.case, self.scene, self.integrator
        t_end, every = case["time"]["t_end"], case["output"]["every"]
        out = self.out_dir
        p = Progress(scene, integ)
        saved = self.load(p) if resume and out is not None else None
        series = history = None
        if out is not None:
            out.mkdir(parents=True, exist_ok=True)
            if saved is None:
                write_atomic(out / "case.toml", case.to_toml())
            history = HistoryWriter(out / "history.csv", append=saved is not None)
            if case["output"]["vtk"]:
                series = SeriesWriter(out)
                if saved is not None:
                    series.restore(saved["frames"])
        self.say(self.describe() + (f"\nresuming at t={integ.t:.6g} s" if saved else ""))

        wall0, cpu0 = clock.perf_counter(), clock.process_time()
        display = run_progress(self.say, t_end, integ.t, case["output"]["progress"], self.echo)
        status, message = "finished", ""

        def frame():
            """A VTK frame (if asked for) and a checkpoint, every output.every seconds."""
            if series is not None:
                series.write(scene, integ.q, integ.v, integ.t, self.frame_data(p.dt_last))
            while p.next_frame <= integ.t * (1 + 1e-9):
                p.next_frame += every
            self.save(p, series, wall0, cpu0)

        if out is not None and saved is None:
            frame()
        try:
            while integ.t < t_end * (1.0 - 1e-12):
                record, rejected = integ.advance(t_end - integ.t)
                p.record(record, rejected)
                x0, v0 = integ.q[:3], integ.v[:3]
                if history is not None:
                    history.write(integ.t, record.dt, x0, v0, record.iterations, record.linear_iterations,
                                  record.residual, len(rejected))
                if out is not None and integ.t >= p.next_frame * (1 - 1e-9):
                    frame()
                self.step_done(record, len(rejected))
                display.update(integ.t, record.dt, record.iterations, x0[2], v0[2])
        except (StepFailure, RunFailure, PluginError) as error:
            status, message = "failed", str(error)
            display.close()
            self.say(f"run failed: {message}")
        finally:
            display.close()
            if history is not None:
                history.close()
        if out is not None and (series is None or not series.entries or series.entries[-1][0] < integ.t):
            frame()
        self.spider_track = p.track

        summary = {
            **self.summary_head(status, message, "march"),
            "t_end": integ.t,
            "t_end_requested": t_end,
            **p.stats,
            "wall_time": p.wall_before + clock.perf_counter() - wall0,
            "cpu_time": p.cpu_before + clock.process_time() - cpu0,
            "resumed": saved is not None,
            "final_position": integ.q[:3].tolist(),
            "final_velocity": integ.v[:3].tolist(),
            "reference_force": scene.reference_force,
            **self.observables([r[0] for r in p.track], [r[2] for r in p.track], p.dt_last, p.shape),
        }
        if p.stats["steps"] == 0:
            summary["dt_min_used"] = None
        for warning in summary["warnings"]:
            self.say(f"warning: {warning}")
        if out is not None:
            write_json(out / "summary.json", summary)
        self.solver.destroy()
        return summary

    def save(self, p: "Progress", series, wall0: float, cpu0: float) -> None:
        """Checkpoint the state after the frame just written."""
        integ = self.integrator
        arrays = {"q": integ.q, "v": integ.v, "track": np.asarray(p.track)}
        for term in self.terms:
            arrays.update({f"term.{term.name}.{k}": v for k, v in term.state().items()})
        meta = {"case_id": self.case.case_id, "t": integ.t, "dt": integ.dt,
                "controller": dict(vars(integ.controller)), "solver": self.solver.state(), "stats": p.stats,
                "next_frame": p.next_frame, "dt_last": p.dt_last,
                "min_distance": p.shape.min_distance, "min_distance_time": p.shape.min_distance_time,
                "frames": series.entries if series is not None else [],
                "wall": p.wall_before + clock.perf_counter() - wall0,
                "cpu": p.cpu_before + clock.process_time() - cpu0}
        save_checkpoint(self.out_dir, arrays, meta)

    def load(self, p: "Progress") -> dict | None:
        """Restore the state of a checkpoint; trims history.csv to it. None if there is none."""
        loaded = load_checkpoint(self.out_dir)
        if loaded is None:
            return None
        arrays, meta = loaded
        if meta["case_id"] != self.case.case_id:
            raise CaseError(str(self.out_dir), "", f"holds a checkpoint of another case ({meta['case_id']}, "
                            f"this one is {self.case.case_id})", "resume with the same case and overrides, "
                            "or choose another --out")
        integ = self.integrator
        integ.t, integ.dt = meta["t"], meta["dt"]
        integ.q, integ.v = arrays["q"].copy(), arrays["v"].copy()
        vars(integ.controller).update(meta["controller"])
        self.solver.restore(meta.get("solver", {}))
        for term in self.terms:
            prefix = f"term.{term.name}."
            state = {k[len(prefix):]: v for k, v in arrays.items() if k.startswith(prefix)}
            if state:
                term.restore({k: v.copy() for k, v in state.items()})
        p.stats.update(meta["stats"])
        p.stats["dt_min_used"] = np.inf if p.stats["dt_min_used"] is None else p.stats["dt_min_used"]
        p.next_frame, p.dt_last = meta["next_frame"], meta["dt_last"]
        p.track = [tuple(row) for row in arrays["track"]]
        p.shape.min_distance = np.inf if meta["min_distance"] is None else meta["min_distance"]
        p.shape.min_distance_time = meta["min_distance_time"]
        p.wall_before, p.cpu_before = meta["wall"], meta["cpu"]
        trim_history(self.out_dir / "history.csv", integ.t)
        return meta


class Progress:
    """Counters and records of a run that a checkpoint must carry."""

    def __init__(self, scene, integ):
        self.integ = integ
        self.stats = dict(steps=0, rejected_steps=0, newton_iterations=0, linear_iterations=0,
                          preconditioner_fallbacks=0,
                          dt_min_used=np.inf, dt_max_used=0.0, largest_rejected_dt=0.0, last_residual=np.nan)
        self.track = [(0.0, float(integ.q[2]), 0.0)]  # (t, z, v_z) of the spider per accepted step
        self.shape = ShapeTracker(scene)
        self.shape.update(0.0, integ.q)
        self.next_frame = 0.0
        self.dt_last = integ.dt
        self.wall_before = self.cpu_before = 0.0

    def record(self, record, rejected) -> None:
        s, integ = self.stats, self.integ
        s["steps"] += 1
        s["rejected_steps"] += len(rejected)
        s["newton_iterations"] += record.iterations + sum(r.iterations for r in rejected)
        s["linear_iterations"] += record.linear_iterations + sum(r.linear_iterations for r in rejected)
        s["preconditioner_fallbacks"] += record.fallback + sum(r.fallback for r in rejected)
        s["dt_min_used"] = min(s["dt_min_used"], record.dt)
        s["dt_max_used"] = max(s["dt_max_used"], record.dt)
        s["last_residual"] = record.residual
        if rejected:
            s["largest_rejected_dt"] = max(s["largest_rejected_dt"], max(r.dt for r in rejected))
        self.dt_last = record.dt
        self.track.append((integ.t, float(integ.q[2]), float(integ.v[2])))
        self.shape.update(integ.t, integ.q)


def trim_history(path: Path, t: float) -> None:
    """Drop the rows of history.csv written after time t (a run resumed from a checkpoint at t)."""
    if not path.exists():
        return
    lines = path.read_text().splitlines(keepends=True)
    keep = lines[:1] + [line for line in lines[1:] if float(line.split(",", 1)[0]) <= t * (1 + 1e-12)]
    write_atomic(path, "".join(keep))


def run_case(case: Case, out_dir=None, echo=True, manager=None, resume=False) -> dict:
    """Run ``case`` (writing ``out_dir`` if given) and return its summary; ``gossamer.run`` returns more."""
    return Simulation(case, out_dir, manager=manager, echo=echo).run(resume=resume)


def default_out_dir(case_path: str | Path) -> Path:
    return Path("runs") / Path(case_path).stem
