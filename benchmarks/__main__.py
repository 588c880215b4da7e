"""Time the benchmark scenes from rest to t_end on one core and write a table.

    .venv/bin/python -m benchmarks [S1 S8t ...] [--t-end 1.0] [--csv benchmarks/results.csv]

Scenes (l_t = 0.5 m, N_t = 100, Morley field, Q_t = 2.5 nC per thread for the multi-thread ones):
S1 one thread (the chamber case), S2t/S2u, S8t/S8u two and eight threads with tip / uniform
charge, S32u and S100u 32 and 100 threads with uniform charge.
"""

from __future__ import annotations

import argparse
import csv
import resource
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

SCENES = {
    "S1": ("morley_chamber.toml", {}),
    "S2t": ("multi_thread_tip.toml", {"threads.count": 2, "charge.total": 5.0e-9}),
    "S2u": ("multi_thread_uniform.toml", {"threads.count": 2, "charge.total": 5.0e-9}),
    "S8t": ("multi_thread_tip.toml", {"threads.count": 8, "charge.total": 20.0e-9}),
    "S8u": ("multi_thread_uniform.toml", {"threads.count": 8, "charge.total": 20.0e-9}),
    "S32u": ("multi_thread_uniform.toml", {"threads.count": 32, "charge.total": 80.0e-9}),
    "S100u": ("multi_thread_uniform.toml", {"threads.count": 100, "charge.total": 250.0e-9}),
}

COLUMNS = ["scene", "status", "t_end", "wall_s", "cpu_s", "steps", "rejected", "newton_its", "linear_its",
           "peak_mb", "wall_per_sim_s", "terminal_velocity", "tip_spread"]


def run_scene(name: str, t_end: float, extra: list[str]) -> dict:
    from gossamer.case import load_case
    from gossamer.simulation import Simulation

    file, overrides = SCENES[name]
    sets = [f"{k}={v!r}" for k, v in overrides.items()] + [f"time.t_end={t_end}", "output.vtk=false"] + extra
    case = load_case(ROOT / "cases" / "paper" / file, sets)
    summary = Simulation(case, None, echo=False).run()
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return {"scene": name, "status": summary["status"], "t_end": summary["t_end"],
            "wall_s": round(summary["wall_time"], 3), "cpu_s": round(summary["cpu_time"], 3),
            "steps": summary["steps"], "rejected": summary["rejected_steps"],
            "newton_its": summary["newton_iterations"], "linear_its": summary["linear_iterations"],
            "peak_mb": round(peak, 1), "wall_per_sim_s": round(summary["wall_time"] / max(summary["t_end"], 1e-12), 3),
            "terminal_velocity": summary["terminal_velocity"], "tip_spread": summary["tip_spread"]}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks")
    parser.add_argument("scenes", nargs="*", default=["S1", "S2t", "S2u", "S8t"])
    parser.add_argument("--t-end", type=float, default=1.0)
    parser.add_argument("--csv", default=None, help="append rows to this CSV")
    parser.add_argument("--set", action="append", default=[], help="extra case override")
    args = parser.parse_args(argv)
    from gossamer.solver import init_petsc

    init_petsc([])
    rows = []
    print(" ".join(f"{c:>12s}" for c in COLUMNS[:11]), flush=True)
    for name in args.scenes:
        # Each scene in a fresh process would isolate peak memory; here ru_maxrss is cumulative.
        t0 = time.perf_counter()
        row = run_scene(name, args.t_end, args.set)
        row["wall_total_s"] = round(time.perf_counter() - t0, 3)
        rows.append(row)
        print(" ".join(f"{str(row[c]):>12s}" for c in COLUMNS[:11]), flush=True)
    if args.csv:
        path = Path(args.csv)
        new = not path.exists()
        with open(path, "a", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=COLUMNS + ["wall_total_s"])
            if new:
                writer.writeheader()
            writer.writerows(rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
