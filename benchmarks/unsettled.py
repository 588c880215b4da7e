"""A terminal solve that does not settle, marched on in time from where it stopped.

    .venv/bin/python benchmarks/unsettled.py CASE --dt 2 --steps 250 --skip 50 [--set KEY=VALUE ...] [--save FILE]

Runs CASE's terminal solve (``time.mode = "terminal"``, its start included) until it converges or
stops (a stall, docs/terminal.md), then takes ``--steps`` backward-Euler steps of ``--dt`` seconds in
the same far field and prints, over the steps after the first ``--skip``, the mean, least and largest
of v_bar, the tip spread (l_t), the cone half-angle (deg) and the velocity mismatch (of |V|), and the
means of each half (a drift shows there). Each step's line gives Newton's iterations and the values.
``--save`` keeps the positions and velocities of every step (npz: x, v, t).
Diagnostics only: nothing here is on the solver's path.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from gossamer.core.case import load_case
from gossamer.core.constants import normalised_quantities
from gossamer.core.observables import ShapeTracker
from gossamer.drivers.simulation import Simulation
from gossamer.drivers.terminal import TerminalSolver, start_state, terminal_start

MEASURES = ("v_bar", "tip_spread", "cone_half_angle", "velocity_mismatch")


def march_on(sim, solver: TerminalSolver, dt: float, steps: int, say=print) -> dict:
    """``steps`` backward-Euler steps of ``dt`` (s) from the solver's state; each measure per step, and x, v, t."""
    scene, integ = sim.scene, sim.integrator
    shape = ShapeTracker(scene)
    v_charac = normalised_quantities(sim.case, scene.field_model.far_field())["v_charac"]
    rows = {name: [] for name in MEASURES}
    saved = {"x": [], "v": [], "t": []}
    for k in range(steps):
        wall = time.perf_counter()
        record = solver.take(dt)
        if not record.accepted:
            say(f"step {k}: Newton failed ({record.reason}); the march stops")
            break
        V = integ.v[:3]
        cone = shape.cone(integ.q)
        values = {"v_bar": float(V[2]) / v_charac, "tip_spread": cone["tip_spread"],
                  "cone_half_angle": cone["cone_half_angle"],
                  "velocity_mismatch": solver.velocity_mismatch(solver.velocity_scale(V))}
        for name in MEASURES:
            rows[name].append(values[name])
        saved["x"].append(scene.positions(integ.q).copy())
        saved["v"].append(scene.positions(integ.v).copy())
        saved["t"].append(integ.t)
        say(f"step {k}  t={integ.t:.4g} s  newton={record.iterations}  "
            + "  ".join(f"{name}={values[name]:.6g}" for name in MEASURES)
            + f"  wall={time.perf_counter() - wall:.1f} s")
    return {"measures": {name: np.array(column) for name, column in rows.items()},
            **{name: np.array(column) for name, column in saved.items()}}


def statistics(measures: dict, skip: int) -> dict:
    """Per measure: mean, least, largest over the steps after ``skip``, and the means of the two halves."""
    out = {}
    for name, column in measures.items():
        kept = column[skip:]
        if kept.size == 0:
            continue
        half = kept.size // 2
        out[name] = {"mean": float(kept.mean()), "min": float(kept.min()), "max": float(kept.max()),
                     "halves": [float(kept[:half].mean()) if half else float("nan"), float(kept[half:].mean())]}
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("case", type=Path)
    parser.add_argument("--dt", type=float, default=2.0, help="the march's step (s)")
    parser.add_argument("--steps", type=int, default=250)
    parser.add_argument("--skip", type=int, default=50, help="steps left out of the statistics")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--save", type=Path, help="npz of every step's positions and velocities")
    args = parser.parse_args(argv)
    case = load_case(args.case, [*args.set, "time.mode='terminal'", "output.vtk=false", "output.progress=0.0"])
    sim = Simulation(case, None, echo=False)
    wall = time.perf_counter()
    start_state(sim, terminal_start(case)[0])
    solver = TerminalSolver(sim)
    result = solver.solve()
    print(f"terminal solve ({time.perf_counter() - wall:.0f} s): {result.message}", flush=True)
    marched = march_on(sim, solver, args.dt, args.steps, say=lambda line: print(line, flush=True))
    for name, row in statistics(marched["measures"], args.skip).items():
        print(f"{name:18s} mean {row['mean']:.6g}  min {row['min']:.6g}  max {row['max']:.6g}  "
              f"halves {row['halves'][0]:.6g} {row['halves'][1]:.6g}")
    if args.save:
        np.savez(args.save, x=marched["x"], v=marched["v"], t=marched["t"])
    sim.solver.destroy()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
