"""Time the benchmark scenes from rest to t_end on one core and write a table.

    .venv/bin/python -m benchmarks [S1 S8t ...] [--t-end 1.0] [--csv benchmarks/results.csv]
    .venv/bin/python -m benchmarks --scaling [--csv benchmarks/scaling.csv] [--plot docs/images/scaling.png]
    .venv/bin/python -m benchmarks S8t S8u --repeat 5    # the fastest of five runs, and the slowest
    .venv/bin/python -m benchmarks S8t S8u --set air.hydrodynamics=slender_body --label slender_body

Scenes (l_t = 0.5 m, N_t = 100, Morley field, Q_t = 2.5 nC per thread for the multi-thread ones):
S1 one thread (the chamber case), S2t/S2u, S8t/S8u two and eight threads with tip / uniform
charge, S32u and S100u 32 and 100 threads with uniform charge, S100ul 100 uniform threads at
the paper's lift F_l_bar = 2.5 (3.31 nC in all). Each scene runs in its own
process (so peak memory is its own, and its vector width follows the scene:
``gossamer.core.vector_width``, the column ``wide_vectors``) with BLAS held to
one thread; the compiled kernels take every core unless ``GOSSAMER_THREADS``
says otherwise (the column ``threads``). ``numpy_ms`` is
one straightforward vectorised numpy all-pairs Coulomb force evaluation over the scene's
charged nodes, the yardstick of the performance targets (whole run < numpy_ms x Newton
iterations).
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):  # BLAS; numba: GOSSAMER_THREADS
    os.environ[_var] = "1"

import argparse  # noqa: E402
import csv  # noqa: E402
import json  # noqa: E402
import resource  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]

# The "u" scenes: the converged line density (the paper case pins the paper's equal share).
UNIFORM = {"charge.distribution": "uniform"}
SCENES = {
    "S1": ("morley_chamber.toml", {}),
    "S2t": ("multi_thread_tip.toml", {"threads.count": 2, "charge.total": 5.0e-9}),
    "S2u": ("multi_thread_uniform.toml", {"threads.count": 2, "charge.total": 5.0e-9, **UNIFORM}),
    "S8t": ("multi_thread_tip.toml", {"threads.count": 8, "charge.total": 20.0e-9}),
    "S8u": ("multi_thread_uniform.toml", {"threads.count": 8, "charge.total": 20.0e-9, **UNIFORM}),
    "S32u": ("multi_thread_uniform.toml", {"threads.count": 32, "charge.total": 80.0e-9, **UNIFORM}),
    "S100u": ("multi_thread_uniform.toml", {"threads.count": 100, "charge.total": 250.0e-9, **UNIFORM}),
    # 100 uniform threads at the paper's lift F_l_bar = Q_t E0 / W_s = 2.5 (3.31 nC in all, 1 mg spider):
    # 1/5700 of S100u's Coulomb forces, so no explosive start.
    "S100ul": ("multi_thread_uniform.toml", {"threads.count": 100, "charge.total": 3.31e-9, **UNIFORM}),
}

# Scaling series: n_t threads of N_t = 100 nodes (100 to 10,000 nodes), 2.5 nC per thread.
SCALING_THREADS = (1, 2, 4, 8, 16, 32, 64, 100)

COLUMNS = ["scene", "status", "t_end", "wall_s", "cpu_s", "steps", "rejected", "newton_its", "linear_its",
           "newton_per_step", "dt_max_used", "peak_mb", "wall_per_sim_s", "ms_per_step", "ms_per_newton", "numpy_ms",
           "terminal_velocity", "tip_spread", "repeats", "wall_s_max", "wide_vectors", "threads"]
SHOWN = COLUMNS[:16] + ["repeats", "wall_s_max", "wide_vectors", "threads"]


def scene_case(name: str, t_end: float, extra: list[str]):
    from gossamer.core.case import load_case

    if name in SCENES:
        file, overrides = SCENES[name]
    else:  # scaling scenes: "n16t", "n64u"
        n_t, kind = int(name[1:-1]), name[-1]
        file = "multi_thread_tip.toml" if kind == "t" else "multi_thread_uniform.toml"
        overrides = {"threads.count": n_t, "charge.total": 2.5e-9 * n_t, **(UNIFORM if kind == "u" else {})}
    sets = [f"{k}={v!r}" for k, v in overrides.items()] + [f"time.t_end={t_end}", "output.vtk=false"] + extra
    return load_case(ROOT / "cases" / "paper" / file, sets)


def numpy_all_pairs(x, charge, k_e=8.9875517923e9, repeats=3):
    """One plain vectorised numpy all-pairs Coulomb force evaluation (n^2 arrays):
    (best wall ms over ``repeats``, the forces (n, 3) in N)."""
    import numpy as np

    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        r = x[:, None, :] - x[None, :, :]
        d = np.linalg.norm(r, axis=2)
        np.fill_diagonal(d, np.inf)
        forces = (k_e * (charge[:, None] * charge[None, :]) / d ** 3)[:, :, None] * r
        forces = forces.sum(axis=1)
        best = min(best, time.perf_counter() - t0)
    return 1e3 * best, forces


def wall_budget(seconds: float):
    """A step observer that ends the scene once ``seconds`` of wall time are spent."""
    from gossamer import RunFailure, hookimpl

    start = time.perf_counter()

    class WallBudget:
        @hookimpl
        def gossamer_step_done(self, event):
            if time.perf_counter() - start > seconds:
                raise RunFailure(f"{BUDGET} of {seconds:g} s spent at t = {event.t:.6g} s")

    return WallBudget()


BUDGET = "benchmark wall budget"
NUMPY_UP_TO = 10_001  # charged nodes for which the numpy yardstick is measured (S100u and its spider)


def scene_simulation(name: str, extra: list[str], t_end: float = 1.0, manager=None):
    """A Simulation of benchmark scene ``name`` with ``--set`` overrides ``extra``: PETSc started, no output.

    The Simulation chooses the vector width by the scene (``gossamer.core.vector_width``).
    """
    from gossamer.drivers.simulation import Simulation
    from gossamer.solve.newton import init_petsc

    init_petsc([])
    return Simulation(scene_case(name, t_end, extra), None, manager=manager, echo=False)


def run_scene(name: str, t_end: float, extra: list[str], budget: float | None = None) -> dict:
    """Run one scene in this process; the row of the table.

    With ``budget`` (wall s) the scene stops after the first step past it, and
    the row holds what was done up to there (status 'budget', t_end reached).
    """
    from gossamer.core.registry import plugin_manager

    manager = plugin_manager()
    if budget:
        manager.register(wall_budget(budget))
    sim = scene_simulation(name, extra, t_end, manager)
    nodes = sim.scene.charged_nodes
    x0 = sim.scene.positions(sim.scene.q0)[nodes]
    summary = sim.run()
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    # After the run and its peak memory: the n x n arrays take 7 GB at 10,000 charged nodes.
    numpy_ms = numpy_all_pairs(x0, sim.scene.charge[nodes])[0] if nodes.size <= NUMPY_UP_TO else None
    wall = summary["wall_time"]
    status = "budget" if BUDGET in summary["message"] else summary["status"]
    return {"scene": name, "status": status, "t_end": summary["t_end"],
            "wall_s": round(wall, 3), "cpu_s": round(summary["cpu_time"], 3),
            "steps": summary["steps"], "rejected": summary["rejected_steps"],
            "newton_its": summary["newton_iterations"], "linear_its": summary["linear_iterations"],
            "newton_per_step": round(summary["newton_iterations"] / max(summary["steps"], 1), 2),
            "dt_max_used": summary["dt_max_used"],
            "peak_mb": round(peak, 1), "wall_per_sim_s": round(wall / max(summary["t_end"], 1e-12), 3),
            "ms_per_step": round(1e3 * wall / max(summary["steps"], 1), 2),
            "ms_per_newton": round(1e3 * wall / max(summary["newton_iterations"], 1), 2),
            "numpy_ms": round(numpy_ms, 2) if numpy_ms is not None else None,
            "terminal_velocity": summary["terminal_velocity"], "tip_spread": summary["tip_spread"],
            "wide_vectors": summary["wide_vectors"], "threads": summary["threads"]}


def run_in_child(name: str, t_end: float, extra: list[str], timeout: float, budget: float | None) -> dict:
    """One scene in a fresh process, so each peak memory is the scene's own."""
    command = [sys.executable, "-m", "benchmarks", "--child", name, "--t-end", str(t_end)]
    if budget:
        command += ["--budget", str(budget)]
    for item in extra:
        command += ["--set", item]
    t0 = time.perf_counter()
    try:
        done = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return {"scene": name, "status": f"timeout after {timeout:g} s", "t_end": t_end}
    if done.returncode != 0:
        tail = (done.stderr.strip().splitlines() or ["no output"])[-1]
        return {"scene": name, "status": f"error: {tail}", "t_end": t_end}
    row = json.loads(done.stdout.strip().splitlines()[-1])
    row["wall_total_s"] = round(time.perf_counter() - t0, 3)
    return row


def fastest_of(runs: list[dict]) -> dict:
    """The row of the fastest finished (or budget-stopped) run, with the count and the slowest wall time.

    This machine's timings move by up to 2x from run to run with identical
    iteration counts (a shared virtual machine), so the fastest of several
    runs is the reproducible figure; the slowest shows the spread.
    """
    timed = [r for r in runs if "wall_s" in r]
    if not timed:
        return runs[-1]
    best = dict(min(timed, key=lambda r: r["wall_s"]))
    best["repeats"] = len(timed)
    best["wall_s_max"] = max(r["wall_s"] for r in timed)
    return best


def write_csv(path: Path, rows: list[dict], fields: list[str] | None = None) -> None:
    """Append rows; a file written before a column was added is rewritten with the new header.

    ``fields``: the columns (default: the scenes' table).
    """
    fields = fields or COLUMNS + ["wall_total_s"]
    old = []
    if path.exists():
        with open(path, newline="") as f:
            reader = csv.DictReader(f)
            if reader.fieldnames != fields:
                old = list(reader)
    mode = "w" if old or not path.exists() else "a"
    with open(path, mode, newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields, extrasaction="ignore")
        if mode == "w":
            writer.writeheader()
        writer.writerows(old + rows)


def fitted_exponent(nodes, cost) -> float:
    """Slope of log(cost) against log(nodes), least squares."""
    import numpy as np

    return float(np.polyfit(np.log(nodes), np.log(cost), 1)[0])


def plot_scaling(rows: list[dict], path: Path) -> None:
    """Cost per step and per simulated second against n_t N_t, log-log, with fitted exponents."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    for kind, label, marker in (("t", "tip charge", "o"), ("u", "uniform charge", "s")):
        done = [r for r in rows if r["scene"].endswith(kind) and r.get("status") == "finished"]
        if len(done) < 2:
            continue
        nodes = [100 * int(r["scene"][1:-1]) for r in done]
        for ax, key, what in ((axes[0], "ms_per_step", "ms per step"), (axes[1], "wall_per_sim_s",
                                                                         "wall s per simulated s")):
            cost = [r[key] for r in done]
            slope = fitted_exponent(nodes, cost)
            ax.loglog(nodes, cost, marker=marker, label=f"{label} (slope {slope:.2f})")
            ax.set_xlabel("total nodes n_t N_t")
            ax.set_ylabel(what)
    for ax in axes:
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
    fig.suptitle("Cost against problem size (one core, N_t = 100, 2.5 nC per thread, first "
                 f"{max(r['t_end'] for r in rows if r.get('status') == 'finished'):g} s)")
    fig.savefig(path, dpi=120)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks")
    parser.add_argument("scenes", nargs="*", default=["S1", "S2t", "S2u", "S8t", "S8u"])
    parser.add_argument("--t-end", type=float, default=1.0)
    parser.add_argument("--csv", default=None, help="append rows to this CSV")
    parser.add_argument("--set", action="append", default=[], help="extra case override")
    parser.add_argument("--timeout", type=float, default=3600.0, help="wall seconds per scene before it is killed")
    parser.add_argument("--budget", type=float, default=None,
                        help="wall seconds per scene: stop after the step past it and report what was done")
    parser.add_argument("--scaling", action="store_true",
                        help=f"the scaling series: n_t in {SCALING_THREADS}, tip and uniform")
    parser.add_argument("--max-threads", type=int, default=100, help="scaling: largest n_t")
    parser.add_argument("--plot", default=None, help="scaling: write the log-log plot here")
    parser.add_argument("--repeat", type=int, default=1,
                        help="runs per scene; the table keeps the fastest and the slowest wall time")
    parser.add_argument("--label", default=None,
                        help="settings that the rows' scene names carry after a comma (e.g. the --set of a model)")
    parser.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)

    if args.child:
        print(json.dumps(run_scene(args.child, args.t_end, args.set, args.budget)), flush=True)
        return 0
    scenes = args.scenes
    if args.scaling:
        scenes = [f"n{n}{kind}" for kind in "tu" for n in SCALING_THREADS if n <= args.max_threads]
    rows = []
    print(" ".join(f"{c:>12s}" for c in SHOWN), flush=True)
    for name in scenes:
        row = fastest_of([run_in_child(name, args.t_end, args.set, args.timeout, args.budget)
                          for _ in range(max(args.repeat, 1))])
        if args.label:
            row["scene"] = f"{row['scene']}, {args.label}"
        rows.append(row)
        print(" ".join(f"{str(row.get(c, '')):>12s}" for c in SHOWN), flush=True)
    if args.csv:
        write_csv(Path(args.csv), rows)
    if args.scaling and args.plot:
        plot_scaling(rows, Path(args.plot))
    return 0


if __name__ == "__main__":
    sys.exit(main())
