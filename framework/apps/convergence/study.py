"""A convergence study: runs of one case with one numerical setting changed, their errors and observed orders."""


from __future__ import annotations

import copy
import json
import math
import sys
import time as clock
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from gossamer.apps.convergence.report import markdown_table, plot_work_precision, write_csv
from gossamer.core.case import set_dotted
from gossamer.core.errors import CaseError

STUDIES = ("dt", "nodes", "tolerance", "controller", "tangent")



@dataclass
class Settings:
    """What a convergence study varies; the defaults suit a case with t_end ~ 1 s."""

    fixed_dt: list = field(default_factory=lambda: [0.04, 0.02, 0.01, 0.005])
    reference_dt: float | None = None           # default: min(fixed_dt) / 8
    dt_max: list = field(default_factory=lambda: [0.1, 0.03, 0.01, 0.003])
    nodes: list = field(default_factory=lambda: [10, 20, 40, 80])
    reference_nodes: int | None = None          # default: 2 * max(nodes)
    nodes_dt: float = 0.01                      # fixed step of the node study
    ftol: list = field(default_factory=lambda: [1e-3, 1e-5, 1e-8, 1e-11])
    shape_time: float | None = None             # default: t_end
    shape_points: int = 11

    def resolved(self) -> "Settings":
        s = copy.deepcopy(self)
        s.fixed_dt = sorted({float(v) for v in s.fixed_dt}, reverse=True)
        s.dt_max = sorted({float(v) for v in s.dt_max}, reverse=True)
        s.nodes = sorted({int(v) for v in s.nodes})
        s.ftol = sorted({float(v) for v in s.ftol}, reverse=True)
        if s.reference_dt is None:
            s.reference_dt = min(s.fixed_dt + [s.nodes_dt]) / 8.0
        if s.reference_nodes is None:
            s.reference_nodes = 2 * max(s.nodes)
        return s


# --------------------------------------------------------------------------
# Closed form: one vertical thread (or uncharged threads) in a uniform field


def closed_form(data: dict) -> dict | None:
    """Terminal velocity and relaxation time of a rigid, vertical, straight thread bundle.

    (Q_t + Q_s) E0 = (m_s + n_t m_t) g + (n_t eta_par l_t + 6 pi mu r_s) v_t, tau = M / c, with
    eta_par = 2 pi mu/(ln(l_t/r_t) - 1/2), m_t = rho pi r_t^2 l_t. The discrete model drags each
    thread over its whole length along the vertical, so its steady state is this formula exactly.
    Returns None when the case does not keep every force along z (several charged threads, a
    tilted start, wind, a non-uniform field, constraints, extra terms or no drag).
    """
    th, sp = data["threads"], data["spider"]
    charged = "charge" in data and (data["charge"]["total"] != 0.0
                                    or (data["charge"]["spider_in_coulomb"] and sp["charge"] != 0.0))
    if "air" not in data or any(data["air"]["velocity"]):
        return None
    if th["count"] > 1 and charged:
        return None
    direction = np.asarray(th["direction"], dtype=float)
    if np.linalg.norm(direction[:2]) > 1e-12 * np.linalg.norm(direction) or direction[2] <= 0:
        return None
    field_ = data.get("field")
    if field_ is not None and field_.get("model") != "uniform":
        return None
    plugins = data["plugins"]
    if plugins["extra"] or plugins["disable"] or data["constraints"]["fixed_nodes"]:
        return None
    if not plugins.get("rft_drag", {}).get("include_spider", True):
        return None
    mu, g = data["air"]["viscosity"], data["gravity"]["g"]
    n, l, r = th["count"], th["length"], th["radius"]
    eta_par = 2.0 * math.pi * mu / (math.log(l / r) - 0.5)
    c = n * eta_par * l + 6.0 * math.pi * mu * sp["radius"]
    M = sp["mass"] + n * th["density"] * math.pi * r * r * l
    E0 = 0.0
    if field_ is not None:
        E0 = field_.get("E0", -120.0)
    Q = (data["charge"]["total"] + sp["charge"]) if "charge" in data else 0.0
    force = Q * E0 - M * g
    return {"v_t": force / c, "tau": M / c, "drag_coefficient": c, "mass": M, "net_force": force,
            "eta_par": eta_par}


def rigid_trajectory(form: dict, t: np.ndarray, z0: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """z(t), v(t) of the rigid bundle from rest: v = v_t (1 - exp(-t/tau)) (the thread's sag aside)."""
    v_t, tau = form["v_t"], form["tau"]
    t = np.asarray(t, dtype=float)
    decay = np.exp(-t / tau)
    return z0 + v_t * (t - tau * (1.0 - decay)), v_t * (1.0 - decay)


# --------------------------------------------------------------------------
# One run


def relative_shape(scene, q: np.ndarray) -> np.ndarray:
    """(n_t, N_t + 1, 3): every thread's nodes relative to the spider, the spider first."""
    x = scene.positions(q)
    rel = (x[1:] - x[0]).reshape(scene.n_threads, scene.nodes_per_thread, 3)
    return np.concatenate([np.zeros((scene.n_threads, 1, 3)), rel], axis=1)


def material_points(shape: np.ndarray, points: int) -> np.ndarray:
    """(n_t, points, 3): a shape at s/l_t = linspace(0, 1, points), linear along the thread."""
    n_per = shape.shape[1] - 1
    s_nodes = np.arange(n_per + 1) / n_per
    s = np.linspace(0.0, 1.0, points)
    out = np.empty((shape.shape[0], points, 3))
    for j in range(shape.shape[0]):
        for d in range(3):
            out[j, :, d] = np.interp(s, s_nodes, shape[j, :, d])
    return out


class ShapeProbe:
    """Observer that keeps the states bracketing ``t_probe`` to interpolate the shape there."""

    def __init__(self, t_probe: float, scene_shape):
        self.t_probe = t_probe
        self.before = (0.0, scene_shape)
        self.after = None

    def hook(self):
        from gossamer.core.hookspecs import hookimpl

        probe = self

        class Plugin:
            @hookimpl
            def gossamer_step_done(self, event):
                if probe.after is not None:
                    return
                rel = relative_shape(event.scene, event.q)
                if event.t < probe.t_probe * (1 - 1e-12):
                    probe.before = (event.t, rel)
                else:
                    probe.after = (event.t, rel)

        return Plugin()

    def shape(self) -> np.ndarray | None:
        if self.after is None:
            return None
        (t0, a), (t1, b) = self.before, self.after
        w = 0.0 if t1 == t0 else (self.t_probe - t0) / (t1 - t0)
        return (1 - w) * a + w * b


@dataclass
class RunResult:
    key: str
    overrides: dict
    status: str
    message: str
    summary: dict
    track: np.ndarray          # (steps + 1, 3): t, z, v_z of the spider
    shape: np.ndarray | None   # (n_t, points, 3) at the shape time
    wall_time: float           # whole run: building the simulation and the time loop
    cpu_time: float


def run_variant(data: dict, overrides: dict, source: str, settings: Settings) -> RunResult:
    """Run the resolved case ``data`` with dotted ``overrides``; no files are written."""
    from gossamer.core.case import case_from_dict
    from gossamer.core.registry import plugin_manager
    from gossamer.drivers.simulation import Simulation

    raw = copy.deepcopy(data)
    for key, value in overrides.items():
        set_dotted(raw, key, value)
    set_dotted(raw, "output.vtk", False)
    set_dotted(raw, "output.progress", 0.0)
    label = ", ".join(f"{k}={v}" for k, v in overrides.items()) or "as given"
    case = case_from_dict(raw, f"{source} [{label}]")
    wall0, cpu0 = clock.perf_counter(), clock.process_time()
    t_end = case["time"]["t_end"]
    probe = None
    extra = []
    if settings.shape_time is not None and settings.shape_time < t_end * (1 - 1e-12):
        from gossamer.core.scene import build_scene

        scene = build_scene(case)
        probe = ShapeProbe(settings.shape_time, relative_shape(scene, scene.q0))
        extra.append(probe.hook())
    sim = Simulation(case, None, manager=plugin_manager(extra_plugins=extra), echo=False)
    summary = sim.run()
    wall, cpu = clock.perf_counter() - wall0, clock.process_time() - cpu0
    track = np.asarray(sim.spider_track, dtype=float)
    shape = probe.shape() if probe is not None else relative_shape(sim.scene, sim.integrator.q)
    if summary["status"] != "finished" or (probe is None and summary["t_end"] < t_end * (1 - 1e-9)):
        shape = None
    if shape is not None:
        shape = material_points(shape, settings.shape_points)
    finite = np.all(np.isfinite(track)) and (shape is None or np.all(np.isfinite(shape)))
    status, message = summary["status"], summary["message"]
    if status == "finished" and not finite:
        status, message = "failed", "non-finite spider track or shape"
    return RunResult(json.dumps(overrides, sort_keys=True), overrides, status, message, summary, track, shape,
                     wall, cpu)


# --------------------------------------------------------------------------
# Errors and orders


def errors_against(run: RunResult, reference: RunResult | None, vt_reference: float | None) -> dict:
    """vt, z and shape errors of one run against a reference run (and a closed-form v_t)."""
    out = {"vt": None, "vt_reference": vt_reference, "vt_error": None, "vt_rel_error": None,
           "z_error": None, "shape_error": None}
    if run.status != "finished":
        return out
    vt = float(run.track[-1, 2])
    out["vt"] = vt
    if vt_reference is not None:
        out["vt_error"] = abs(vt - vt_reference)
        out["vt_rel_error"] = out["vt_error"] / abs(vt_reference) if vt_reference else None
    if reference is None or reference.status != "finished":
        return out
    t, z = run.track[1:, 0], run.track[1:, 1]
    t_ref, z_ref = reference.track[:, 0], reference.track[:, 1]
    inside = t <= t_ref[-1] * (1 + 1e-12)
    if inside.any():
        out["z_error"] = float(np.max(np.abs(z[inside] - np.interp(t[inside], t_ref, z_ref))))
    if run.shape is not None and reference.shape is not None and run.shape.shape == reference.shape.shape:
        out["shape_error"] = float(np.max(np.linalg.norm(run.shape - reference.shape, axis=-1)))
    return out


def observed_order(h, e) -> float | None:
    """Least-squares slope of log e against log h (positive and finite points only)."""
    pts = [(math.log(a), math.log(b)) for a, b in zip(h, e)
           if a is not None and b is not None and a > 0 and b > 0 and math.isfinite(b)]
    if len(pts) < 2:
        return None
    x, y = np.array(pts).T
    if np.ptp(x) == 0:
        return None
    return float(np.polyfit(x, y, 1)[0])


def pairwise_orders(h, e) -> list:
    out = []
    for (h0, e0), (h1, e1) in zip(zip(h, e), zip(h[1:], e[1:])):
        if None in (e0, e1) or not (e0 > 0 and e1 > 0) or h0 == h1:
            out.append(None)
        else:
            out.append(math.log(e0 / e1) / math.log(h0 / h1))
    return out


# --------------------------------------------------------------------------
# The study


class Study:
    """The runs of a convergence study of one case, their errors and orders."""

    def __init__(self, case, studies=STUDIES, settings: Settings | None = None, echo: bool = True,
                 name: str | None = None):
        unknown = [s for s in studies if s not in STUDIES]
        if unknown:
            raise CaseError("--study", unknown[0], f"unknown study '{unknown[0]}'",
                            "choose from " + ", ".join(STUDIES) + " or all")
        self.case = case
        self.data = copy.deepcopy(case.data)
        self.source = case.source
        self.name = name or Path(case.source).stem
        self.studies = list(studies)
        self.settings = (settings or Settings()).resolved()
        self.echo = echo
        self.cache: dict[str, RunResult] = {}
        self.rows: list[dict] = []
        self.form = closed_form(self.data)
        self.check_settings()

    def check_settings(self):
        s, t_end = self.settings, self.data["time"]["t_end"]
        for name, values in (("fixed_dt", s.fixed_dt), ("dt_max", s.dt_max), ("ftol", s.ftol)):
            if any(not (v > 0 and math.isfinite(v)) for v in values):
                raise CaseError("--" + name.replace("_", "-"), "", "values must be positive numbers",
                                "give for example 0.02,0.01,0.005")
        if any(v < 2 for v in s.nodes) or s.reference_nodes < 2:
            raise CaseError("--nodes", "", "N_t must be at least 2", "give for example 10,20,40")
        if not 0 < s.reference_dt <= min(s.fixed_dt + [s.nodes_dt]):
            raise CaseError("--reference-dt", "", "the reference step must be the smallest",
                            f"give a step below {min(s.fixed_dt + [s.nodes_dt]):g} s")
        if s.shape_time is not None and not 0 < s.shape_time <= t_end:
            raise CaseError("--shape-time", "", f"the shape time must lie in (0, t_end = {t_end:g} s]",
                            "give a time within the run")
        if s.reference_nodes <= max(s.nodes) and "nodes" in self.studies:
            raise CaseError("--reference-nodes", "", "the reference N_t must exceed the study's",
                            f"give more than {max(s.nodes)} nodes")

    def say(self, text):
        if self.echo:
            print(text, file=sys.stderr, flush=True)

    def run(self, overrides: dict) -> RunResult:
        key = json.dumps(overrides, sort_keys=True)
        if key not in self.cache:
            label = ", ".join(f"{k.split('.')[-1]}={v:g}" if isinstance(v, float) else f"{k.split('.')[-1]}={v}"
                              for k, v in overrides.items()) or "as given"
            self.say(f"  run {len(self.cache) + 1}: {label} ...")
            result = run_variant(self.data, overrides, self.source, self.settings)
            self.say(f"    {result.status}: {result.summary['steps']} steps "
                     f"({result.summary['rejected_steps']} rejected), {result.wall_time:.2f} s wall"
                     + (f" -- {result.message[:200]}" if result.message else ""))
            self.cache[key] = result
        return self.cache[key]

    # -- the variants of each study -------------------------------------
    def fixed(self, dt, **more):
        return {"time.dt_initial": dt, "time.dt_max": dt, **more}

    def adaptive(self, dt_max, **more):
        given = self.data["time"]["dt_initial"]
        first = {} if given == "auto" else {"time.dt_initial": min(given, dt_max)}
        return {**first, "time.dt_max": dt_max, "time.controller": "paper", **more}

    def plan(self) -> list[tuple[str, str, float | str, dict, str]]:
        """(study, setting, value, overrides, reference kind) for every run, in order."""
        s, data = self.settings, self.data
        items = []
        if "dt" in self.studies:
            items += [("dt", "fixed dt", dt, self.fixed(dt), "dt") for dt in s.fixed_dt]
            items += [("dt", "dt_max (paper)", dm, self.adaptive(dm), "dt") for dm in s.dt_max]
        if "controller" in self.studies:
            for dm in s.dt_max:
                items.append(("controller", "paper", dm, self.adaptive(dm), "dt"))
                items.append(("controller", "newton", dm,
                              {**self.adaptive(dm), "time.controller": "newton"}, "dt"))
        if "tangent" in self.studies and "air" in data:
            for dm in s.dt_max:
                items.append(("tangent", "exact", dm, self.adaptive(dm), "dt"))
                items.append(("tangent", "lagged", dm,
                              {**self.adaptive(dm), "plugins.rft_drag.lagged_tangent": True}, "dt"))
        if "tolerance" in self.studies:
            for f in s.ftol:
                items.append(("tolerance", "ftol (stol = 1e-4 ftol)", f,
                              {"solver.ftol": f, "solver.stol": 1e-4 * f}, "dt"))
        if "nodes" in self.studies:
            items += [("nodes", "N_t", n, self.fixed(s.nodes_dt, **{"threads.nodes": n}), "nodes")
                      for n in s.nodes]
        return items

    def references(self, kinds) -> dict:
        s = self.settings
        refs = {}
        if "dt" in kinds:
            refs["dt"] = ("dt", "reference", s.reference_dt, self.fixed(s.reference_dt),
                          f"fixed dt = {s.reference_dt:g} s, N_t = {self.data['threads']['nodes']}")
        if "nodes" in kinds:
            refs["nodes"] = ("nodes", "reference", s.reference_nodes,
                             self.fixed(s.nodes_dt, **{"threads.nodes": s.reference_nodes}),
                             f"N_t = {s.reference_nodes}, fixed dt = {s.nodes_dt:g} s")
        return refs

    def execute(self) -> list[dict]:
        plan = self.plan()
        refs = self.references({kind for *_, kind in plan})
        self.say(f"convergence study of {self.source}: {len(plan)} runs + {len(refs)} reference(s)"
                 + (f"; closed-form v_t = {self.form['v_t']:.6g} m/s" if self.form else ""))
        ref_runs = {}
        for kind, (study, setting, value, overrides, text) in refs.items():
            self.say(f"reference ({kind}): {text}")
            ref_runs[kind] = self.run(overrides)
            if ref_runs[kind].status != "finished":
                self.say(f"  the reference failed: {ref_runs[kind].message}")
        vt_ref = {kind: (self.form["v_t"] if self.form else
                         (float(r.track[-1, 2]) if r.status == "finished" else None))
                  for kind, r in ref_runs.items()}
        ref_text = {kind: ("v_t: closed form; z(t), shape: " if self.form else "") + refs[kind][4]
                    for kind in refs}
        for kind, (study, setting, value, overrides, text) in refs.items():
            self.rows.append(self.row(study, setting, value, overrides, ref_runs[kind], None, vt_ref[kind],
                                      ref_text[kind]))
        for study, setting, value, overrides, kind in plan:
            result = self.run(overrides)
            self.rows.append(self.row(study, setting, value, overrides, result, ref_runs[kind], vt_ref[kind],
                                      ref_text[kind]))
        return self.rows

    def row(self, study, setting, value, overrides, result: RunResult, reference, vt_reference, ref_text) -> dict:
        data, s = self.data, result.summary
        get = lambda key, default: overrides.get(key, default)  # noqa: E731
        if reference is None:
            errs = errors_against(result, None, vt_reference if self.form else None)
        else:
            errs = errors_against(result, reference, vt_reference)
        return {
            "case": self.name, "study": study, "setting": setting, "value": value,
            "dt_initial": get("time.dt_initial", data["time"]["dt_initial"]),
            "dt_max": get("time.dt_max", data["time"]["dt_max"]),
            "nodes": get("threads.nodes", data["threads"]["nodes"]),
            "ftol": get("solver.ftol", data["solver"]["ftol"]),
            "stol": get("solver.stol", data["solver"]["stol"]),
            "controller": get("time.controller", data["time"]["controller"]),
            "lagged_tangent": get("plugins.rft_drag.lagged_tangent",
                                  data["plugins"].get("rft_drag", {}).get("lagged_tangent", False)),
            "status": result.status, "steps": s["steps"], "rejected_steps": s["rejected_steps"],
            "newton_iterations": s["newton_iterations"], "wall_time": result.wall_time,
            "cpu_time": result.cpu_time, "loop_wall_time": s["wall_time"], "t_end": s["t_end"],
            **errs,
            "last_residual": s.get("last_residual"), "largest_rejected_dt": s.get("largest_rejected_dt"),
            "force_imbalance": s.get("force_imbalance"), "dt_min_used": s.get("dt_min_used"),
            "dt_max_used": s.get("dt_max_used"), "reference": ref_text,
            "message": result.message,
        }

    # -- orders ------------------------------------------------------------
    def orders(self) -> dict:
        out = {}
        for study, setting, h_of in (("dt", "fixed dt", lambda r: r["value"]),
                                     ("dt", "dt_max (paper)", lambda r: r["value"]),
                                     ("nodes", "N_t", lambda r: 1.0 / r["value"])):
            rows = [r for r in self.rows if r["study"] == study and r["setting"] == setting]
            if len(rows) < 2:
                continue
            h = [h_of(r) for r in rows]
            entry = {}
            for quantity in ("z_error", "vt_error", "shape_error"):
                e = [r[quantity] for r in rows]
                entry[quantity] = {"order": observed_order(h, e), "pairwise": pairwise_orders(h, e)}
            out[f"{study}: {setting}"] = entry
        return out

    # -- output --------------------------------------------------------------
    def write(self, out: Path) -> dict:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        write_csv(out / "convergence.csv", self.rows)
        orders = self.orders()
        meta = {"case": self.source, "name": self.name, "studies": self.studies,
                "settings": asdict(self.settings), "closed_form": self.form, "orders": orders,
                "total_wall_time": sum(r.wall_time for r in self.cache.values()),
                "runs": len(self.cache)}
        from gossamer.io.files import write_json

        write_json(out / "convergence.json", meta)
        plot_work_precision(self.rows, out / "work_precision.png", title=self.name)
        from gossamer.io.files import write_atomic

        write_atomic(out / "convergence.md", markdown_table(self.rows, orders) + "\n")
        return meta


