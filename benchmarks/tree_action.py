"""The tree's far action (``plugins.coulomb.far_action = "tree"``) against the direct pass: error and time.

    .venv/bin/python benchmarks/tree_action.py S100u STATE.npz [STATE.npz ...] [--theta 0.5,0.6] [--leaf 16]

States are those ``benchmarks/hard_steps.py march`` saves. For each state,
leaf size and theta: the largest error of the tree's action on a random d
relative to the largest entry of the exact double-precision all-pairs
action, the tree's build (once per Newton iteration) and one action
(fastest of three after a first call), its far evaluations and near pairs, the cost rule's
verdict, and the direct single-precision pass GMRES otherwise takes.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):  # BLAS; numba: GOSSAMER_THREADS
    os.environ[_var] = "1"
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scene")
    parser.add_argument("states", nargs="+")
    parser.add_argument("--theta", default="0.5,0.6")
    parser.add_argument("--leaf", default="16")
    args = parser.parse_args(argv)

    from benchmarks.cluster_action import best_s
    from benchmarks.hard_steps import build, coulomb_term
    from gossamer_plugins.coulomb.direct import single_precision_action
    from gossamer_plugins.coulomb.direct import all_pairs_action
    from gossamer_plugins.coulomb.tree import TreeLinearisation

    sim = build(args.scene, [])
    term = coulomb_term(sim)
    rng = np.random.default_rng(1)
    for path in args.states:
        state = np.load(path)
        x = np.ascontiguousarray(sim.scene.positions(state["q"])[term.nodes])
        d = rng.standard_normal(x.shape)
        zero = np.zeros(x.shape[0])
        exact = all_pairs_action(*np.ascontiguousarray(x.T), zero, zero, zero, term.charge, term.k_e,
                                 *np.ascontiguousarray(d.T), 1.0)
        direct_s, _ = best_s(lambda: single_precision_action(x, term.charge, term.k_e, d), 3)
        print(f"{Path(path).name} (t = {float(state['t']):.3g} s, {x.shape[0]} nodes): "
              f"direct single-precision action {1e3 * direct_s:.1f} ms")
        for leaf in (int(v) for v in args.leaf.split(",")):
            for theta in (float(v) for v in args.theta.split(",")):
                build_s, tree = best_s(lambda: TreeLinearisation(x, term.charge, term.k_e, theta, leaf), 2)
                action_s, out = best_s(lambda: tree.action(d), 3)
                error = np.abs(out - exact).max() / np.abs(exact).max()
                print(f"  leaf {leaf}, theta {theta}: error {error:.1e}, build {1e3 * build_s:.1f} ms, action "
                      f"{1e3 * action_s:.1f} ms, {tree.far_evals} far evaluations, {tree.near_pairs} near pairs, "
                      f"{'pays' if tree.pays else 'does not pay'}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
