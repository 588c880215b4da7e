"""The terminal solve's stability check with slender-body drag: the mobility's unknowns beside the
displacements (``ActionSystem``, gossamer.solve.augmented) against an inner solve in every product.

    .venv/bin/python benchmarks/stability_check.py --threads 8 [--distribution tip|uniform] [--nodes 100]
        [--csv benchmarks/results-stability-check.csv]

The case is cases/paper/multi_thread_tip.toml (or _uniform) at the paper's lift F_l_bar = 2.5
(3.31 nC in all) with ``air.hydrodynamics = "slender_body"``, solved for its terminal state without the
check; then ``TerminalSolver.slow_modes`` runs both ways, one after the other: wall time, the 12
eigenvalues over sigma = |V|/l_t, and the largest difference of those both found.
"""

from __future__ import annotations

import argparse
import csv
import os
import sys
import time
from pathlib import Path

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):  # BLAS; numba: GOSSAMER_THREADS
    os.environ[_var] = "1"
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

LIFT_CHARGE = 3.309716599190283e-09   # C: F_l_bar = 2.5 on the paper's spider


def matched_difference(a: np.ndarray, b: np.ndarray, probe: float) -> float:
    """Largest distance from an eigenvalue of one set to the nearest of the other (in sigma), over the moving
    modes (|lambda| > NEUTRAL_RATE) that both sets reach from the probe.

    The neutral modes (the rigid motions) are a degenerate cluster of which Arnoldi need not find every one,
    so each set's last mode differs with the number of them it found.
    """
    from gossamer.drivers.terminal import NEUTRAL_RATE

    a, b = (x[np.abs(x) > NEUTRAL_RATE] for x in (a, b))
    if not (a.size and b.size):
        return 0.0
    reach = min(np.abs(probe - a).max(), np.abs(probe - b).max())
    gaps = [np.abs(other - x).min() for mine, other in ((a, b), (b, a)) for x in mine if abs(probe - x) <= reach]
    return float(max(gaps))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=8)
    parser.add_argument("--distribution", choices=["tip", "uniform"], default="tip")
    parser.add_argument("--nodes", type=int, default=100)
    parser.add_argument("--csv", help="append the rows to this CSV")
    args = parser.parse_args(argv)

    import numba

    from gossamer.apps.api import resolve_case
    from gossamer.drivers.simulation import Simulation
    from gossamer.drivers.terminal import PROBE, TerminalSolver, start_from_local_drag
    from gossamer.solve.newton import init_petsc
    from gossamer_plugins.slender_body.term import SlenderBodyDrag

    init_petsc([])
    case = resolve_case(ROOT / "cases" / "paper" / f"multi_thread_{args.distribution}.toml",
                        {"threads.count": args.threads, "threads.nodes": args.nodes, "charge.total": LIFT_CHARGE,
                         "air.hydrodynamics": "slender_body", "time.mode": "terminal",
                         "terminal.stability": False, "output.vtk": False})
    sim = Simulation(case, None, echo=False)
    start_from_local_drag(sim)
    solver = TerminalSolver(sim)
    result = solver.solve()
    if not result.converged:
        print(f"the terminal solve did not converge: {result.message}")
        return 1
    V = sim.integrator.v[:3].copy()
    with_system = SlenderBodyDrag.action_system
    found, rows = {}, []
    for way in ("augmented", "nested"):
        SlenderBodyDrag.action_system = with_system if way == "augmented" else (lambda self, q, step: None)
        t0 = time.perf_counter()
        lam, _, _, sigma = solver.slow_modes(V)
        wall = time.perf_counter() - t0
        found[way] = np.sort_complex(lam / sigma)
        rows.append({"distribution": args.distribution, "threads": args.threads, "nodes": args.nodes,
                     "inverse": way, "wall_s": round(wall, 2), "kernel_threads": numba.get_num_threads(),
                     "largest_growth_over_sigma": float(found[way].real.max())})
        print(f"{way}: {wall:.1f} s; lambda/sigma = {np.array2string(found[way], precision=7)}")
    SlenderBodyDrag.action_system = with_system
    gap = matched_difference(found["augmented"], found["nested"], PROBE)
    print(f"largest difference of the eigenvalues both found: {gap:.2g} sigma")
    for row in rows:
        row["difference_over_sigma"] = f"{gap:.2g}"
    if args.csv:
        path = Path(args.csv)
        new = not path.exists()
        with open(path, "a", newline="") as handle:
            writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
            if new:
                writer.writeheader()
            writer.writerows(rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
