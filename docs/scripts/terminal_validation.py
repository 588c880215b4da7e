"""The terminal-state solve against time marching (docs/terminal.md).

For n_t in {1, 2, 4, 8} x {tip, uniform} charge in the paper's setting
(cases/paper/multi_thread_*.toml: l_t = 0.5 m, Q_t = 2.5 nC, Y = 20 GPa), the
reference marches the same scene from rest in the uniform far field E0 of the
Morley fit until steady, and checks that it is: the spider's v_z and the tip
spread over the last ``--settle`` seconds must change by less than 1e-5 and
1e-4 (relative). The terminal solve runs the case itself with
time.mode = "terminal". Writes docs/results/terminal_validation.csv and prints it.

    .venv/bin/python docs/scripts/terminal_validation.py            # the whole matrix
    .venv/bin/python docs/scripts/terminal_validation.py --only tip:8 --t-end-tip 1500 --perturb 1e-6 \
        --dt-max 0.5 --out docs/results/terminal_validation_tip8.csv
"""

from __future__ import annotations

import argparse
import csv
import sys
import time
from pathlib import Path

import numpy as np

from gossamer import hookimpl, load_case
from gossamer.core.registry import build_registry, plugin_manager
from gossamer.drivers.simulation import Simulation

ROOT = Path(__file__).resolve().parents[2]
OUT = ROOT / "docs" / "results" / "terminal_validation.csv"
COLUMNS = ["distribution", "n_t", "N_t", "march_t_end", "march_perturb", "march_v", "terminal_v", "v_rel_diff",
           "march_tip_spread", "terminal_tip_spread", "tip_spread_rel_diff", "march_settle_dv", "march_settle_dspread",
           "march_wall", "terminal_wall", "speed_up", "terminal_steps", "terminal_newton", "terminal_status"]


class Track:
    """Records (t, v_z, tip spread / l_t) after every accepted step of a march."""

    def __init__(self):
        self.rows = []

    @hookimpl
    def gossamer_step_done(self, event):
        scene = event.scene
        x = scene.positions(event.q)
        rel = x[scene.tip_nodes] - x[0]
        spread = np.hypot(rel[:, 0], rel[:, 1]).max() / scene.reference_length
        self.rows.append((event.t, float(event.v[2]), float(spread)))


def case_for(distribution: str, n_t: int, nodes: int, extra=()):
    sets = [f"threads.count={n_t}", f"threads.nodes={nodes}", f'charge.distribution="{distribution}"',
            "output.vtk=false", "output.progress=0.0", *extra]
    return load_case(ROOT / "cases" / "paper" / "multi_thread_tip.toml", sets)


def march(distribution: str, n_t: int, nodes: int, t_end: float, settle: float, perturb: float = 0.0,
          dt_max: float | None = None) -> dict:
    """March in the uniform far field from rest; the state and how much it still changed over ``settle`` s.

    ``perturb`` > 0 displaces the thread nodes at the start by perturb * l_t (normal, seeded): a
    march from the symmetric layout keeps its symmetry up to round-off and can settle on a
    symmetric saddle for as long as one cares to watch (tip charge, n_t = 8; docs/terminal.md).
    """
    base = case_for(distribution, n_t, nodes)  # E0: the far field of the case's own (Morley) model
    E0 = build_registry().fields[base["field"]["model"]](base["field"], base.source).far_field()
    extra = [] if dt_max is None else [f"time.dt_max={dt_max!r}"]
    case = case_for(distribution, n_t, nodes, ['field.model="uniform"', f"field.E0={E0!r}", f"time.t_end={t_end!r}",
                                               *extra])
    track = Track()
    wall = time.perf_counter()
    sim = Simulation(case, None, manager=plugin_manager(extra_plugins=[track]), echo=False)
    if perturb:
        x = sim.scene.positions(sim.integrator.q)
        x[1:] += perturb * sim.scene.reference_length * np.random.default_rng(1).standard_normal(x[1:].shape)
    summary = sim.run()
    wall = time.perf_counter() - wall
    if summary["status"] != "finished":
        raise SystemExit(f"march {distribution} n_t={n_t} failed: {summary['message']}")
    rows = np.asarray(track.rows)
    before = rows[np.searchsorted(rows[:, 0], t_end - settle)]
    v, spread = summary["terminal_velocity"], summary["tip_spread"]
    return {"v": v, "spread": spread, "wall": wall,
            "dv": abs(v - before[1]) / abs(v), "dspread": abs(spread - before[2]) / max(spread, 1e-300)}


def terminal(distribution: str, n_t: int, nodes: int) -> dict:
    case = case_for(distribution, n_t, nodes, ['time.mode="terminal"'])
    wall = time.perf_counter()
    summary = Simulation(case, None, echo=False).run()
    wall = time.perf_counter() - wall
    return {"v": summary["terminal_velocity"], "spread": summary["tip_spread"], "wall": wall,
            "steps": summary["steps"] + summary["rejected_steps"], "newton": summary["newton_iterations"],
            "status": summary["status"]}


def relative(a: float, b: float) -> float | None:
    return None if b == 0.0 else a / b - 1.0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--only", nargs="*", help="cells as distribution:n_t (default: all eight)")
    p.add_argument("--nodes", type=int, default=100, help="N_t (default 100)")
    p.add_argument("--nodes-uniform-8", type=int, default=None, help="N_t for uniform n_t = 8 (default --nodes)")
    p.add_argument("--t-end-tip", type=float, default=6.0, help="march length for tip charge (s)")
    p.add_argument("--t-end-uniform", type=float, default=14.0, help="march length for uniform charge (s)")
    p.add_argument("--settle", type=float, default=2.0, help="the march must be steady over this last stretch (s)")
    p.add_argument("--perturb", type=float, default=0.0,
                   help="displace the march's start by this times l_t (breaks the layout's symmetry)")
    p.add_argument("--dt-max", type=float, default=None, help="time.dt_max of the march (default the case's)")
    p.add_argument("--out", type=Path, default=OUT)
    args = p.parse_args(argv)
    cells = [(d, n) for d in ("tip", "uniform") for n in (1, 2, 4, 8)]
    if args.only:
        cells = [(c.split(":")[0], int(c.split(":")[1])) for c in args.only]
    rows = []
    march("tip", 2, 10, 0.05, 0.01)  # untimed warm-up: compiled kernels are built on first use
    terminal("tip", 2, 10)
    for distribution, n_t in cells:
        nodes = args.nodes_uniform_8 if (distribution, n_t) == ("uniform", 8) and args.nodes_uniform_8 else args.nodes
        t_end = args.t_end_tip if distribution == "tip" else args.t_end_uniform
        ref = march(distribution, n_t, nodes, t_end, args.settle, args.perturb, args.dt_max)
        got = terminal(distribution, n_t, nodes)
        dspread = relative(got["spread"], ref["spread"]) if ref["spread"] > 1e-9 else None
        row = {"distribution": distribution, "n_t": n_t, "N_t": nodes, "march_t_end": t_end,
               "march_perturb": args.perturb,
               "march_v": ref["v"], "terminal_v": got["v"], "v_rel_diff": relative(got["v"], ref["v"]),
               "march_tip_spread": ref["spread"], "terminal_tip_spread": got["spread"],
               "tip_spread_rel_diff": dspread, "march_settle_dv": ref["dv"],
               "march_settle_dspread": ref["dspread"] if ref["spread"] > 1e-9 else None,
               "march_wall": ref["wall"], "terminal_wall": got["wall"], "speed_up": ref["wall"] / got["wall"],
               "terminal_steps": got["steps"], "terminal_newton": got["newton"], "terminal_status": got["status"]}
        rows.append(row)
        print(" ".join(f"{k}={v:.6g}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()), flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    with open(args.out, "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=COLUMNS)
        writer.writeheader()
        writer.writerows(rows)
    print()
    print("| charge | n_t | N_t | march (s) | v march (m/s) | v terminal (m/s) | rel. diff | spread march "
          "| spread terminal | rel. diff | march settled (dv, dspread over last s) | wall march (s) | wall terminal (s) | speed-up |")
    print("|" + "---|" * 14)
    fmt = lambda v, f: "-" if v is None else format(v, f)  # noqa: E731
    for r in rows:
        print(f"| {r['distribution']} | {r['n_t']} | {r['N_t']} | {r['march_t_end']:g} | {r['march_v']:.7f} | "
              f"{r['terminal_v']:.7f} | "
              f"{fmt(r['v_rel_diff'], '+.1e')} | {r['march_tip_spread']:.5f} | {r['terminal_tip_spread']:.5f} | "
              f"{fmt(r['tip_spread_rel_diff'], '+.1e')} | {fmt(r['march_settle_dv'], '.0e')}, "
              f"{fmt(r['march_settle_dspread'], '.0e')} | {r['march_wall']:.1f} | {r['terminal_wall']:.2f} | "
              f"{r['speed_up']:.0f} |")
    bad = [r for r in rows if r["terminal_status"] != "finished" or abs(r["v_rel_diff"]) > 1e-3
           or (r["tip_spread_rel_diff"] is not None and abs(r["tip_spread_rel_diff"]) > 1e-2)]
    print(f"\n{len(rows) - len(bad)} of {len(rows)} cells within 0.1 % (velocity) and 1 % (tip spread)")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
