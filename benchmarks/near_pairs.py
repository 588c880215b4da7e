"""Time the slender-body near field at a benchmark scene's start state: ms per call and ns per near pair.

    .venv/bin/python benchmarks/near_pairs.py [S8t] [--repeat 20] [--set KEY=VALUE ...]

At the scene's start bundle (every node has every thread within its near-pair
distance) it times, best of ``--repeat`` on one thread: the near pairs' build
(``NearPairs``: the pair search, their order and their matrices W), the
matrices alone (``kernels.pair_matrices``) and the near pairs' part of one
Jacobian action (``kernels.pair_derivatives``, random drags and displacement).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "GOSSAMER_THREADS"):
    os.environ[_var] = "1"
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402


def best_of(repeat: int, call) -> float:
    """The least wall time of ``repeat`` calls (s)."""
    best = np.inf
    for _ in range(repeat):
        start = time.perf_counter()
        call()
        best = min(best, time.perf_counter() - start)
    return best


def main(argv=None) -> int:
    from benchmarks.__main__ import ROOT, SCENES
    from gossamer.core.case import load_case
    from gossamer.drivers.simulation import Simulation
    from gossamer_plugins.slender_body.kernels import pair_derivatives, pair_matrices
    from gossamer_plugins.slender_body.mobility import NearPairs

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scene", nargs="?", default="S8t", choices=sorted(SCENES))
    parser.add_argument("--repeat", type=int, default=20)
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = parser.parse_args(argv)
    case_file, overrides = SCENES[args.scene]
    sets = [f"{key}={value!r}" for key, value in overrides.items()] + ["air.hydrodynamics='slender_body'", *args.set]
    sim = Simulation(load_case(ROOT / "cases" / "paper" / case_file, sets), None, echo=False)
    mob = next(term for term in sim.terms if term.name == "slender_body").mobility
    x = np.ascontiguousarray(sim.scene.positions(sim.scene.q0))
    rng = np.random.default_rng(0)
    F, dx, out = rng.standard_normal(x.shape), rng.standard_normal(x.shape), np.zeros_like(x)

    def build():
        return NearPairs(x, mob.neighbours, mob.share, mob.inner, mob.outer)

    near = build()
    distance = np.empty(near.target.size)
    times = {
        "build": best_of(args.repeat, build),
        "pair_matrices": best_of(args.repeat, lambda: pair_matrices(x, near.target, near.source, mob.neighbours,
                                                                    mob.share, mob.inner, mob.outer, near.W,
                                                                    distance)),
        "pair_derivatives": best_of(args.repeat, lambda: pair_derivatives(x, dx, near.start, near.source,
                                                                          mob.neighbours, mob.share, mob.inner,
                                                                          mob.outer, F, out)),
    }
    print(f"{args.scene}: {x.shape[0]} nodes, {near.target.size} near pairs, best of {args.repeat}, one thread")
    for name, seconds in times.items():
        print(f"{name:17s} {1e3 * seconds:8.3f} ms  {1e9 * seconds / near.target.size:6.1f} ns per pair")
    sim.solver.destroy()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
