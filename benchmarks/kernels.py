"""Time the compiled all-pairs Coulomb kernels: ns per pair, best of five, one core.

    .venv/bin/python benchmarks/kernels.py [800 3200 10000]

Random positions in a 0.5 m box, uniform charges; the action is applied to a
random displacement. Prints n, the forces' and the action's ms per call and
ns per pair (n (n - 1) / 2 pairs); the action both in double and in single precision.
With GOSSAMER_VECTOR_WIDTH=512 in the environment the kernels compile for
512-bit vectors (gossamer.core.vector_width) and the forces refine the inverse
distance from single precision's estimate, as the Coulomb term then does.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):  # BLAS; numba: GOSSAMER_THREADS
    os.environ[_var] = "1"
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402


def best_seconds(function, args, repeats: int, rounds: int = 5) -> float:
    best = np.inf
    for _ in range(rounds):
        t0 = time.perf_counter()
        for _ in range(repeats):
            function(*args)
        best = min(best, (time.perf_counter() - t0) / repeats)
    return best


def main(argv=None) -> int:
    from gossamer.core.vector_width import wide_vectors
    from gossamer_plugins.coulomb.direct import all_pairs_action, all_pairs_forces

    sizes = [int(a) for a in (argv if argv is not None else sys.argv[1:])] or [800, 3200, 10000]
    rng = np.random.default_rng(0)
    k_e = 8.9875517923e9
    print(f"{'n':>7} {'forces ms':>10} {'ns/pair':>8} {'action ms':>10} {'ns/pair':>8} {'single ms':>10} {'ns/pair':>8}")
    for n in sizes:
        x = [np.ascontiguousarray(c) for c in (0.5 * rng.random((3, n)))]
        d = [np.ascontiguousarray(c) for c in rng.standard_normal((3, n))]
        charge = np.full(n, 2.5e-11)
        single, zero = np.float32, np.zeros(n)
        forces_args = (*x, charge, k_e, 0.0, wide_vectors())
        action_args = (*x, zero, zero, zero, charge, k_e, *d, 1.0)
        # The single-precision pass on O(1) data in high and low parts, as the Coulomb term hands it over.
        high = [c.astype(single) for c in x]
        low = [(c - h).astype(single) for c, h in zip(x, high)]
        single_args = (*high, *low, np.ones(n, single), k_e, *[c.astype(single) for c in d], single(1.0))
        for function, args in ((all_pairs_forces, forces_args), (all_pairs_action, action_args),
                               (all_pairs_action, single_args)):
            function(*args)  # compiled (or loaded from the cache) before timing
        repeats = max(1, int(1e7 / n ** 2))
        pairs = n * (n - 1) / 2
        times = [best_seconds(all_pairs_forces, forces_args, repeats),
                 best_seconds(all_pairs_action, action_args, repeats),
                 best_seconds(all_pairs_action, single_args, repeats)]
        print(f"{n:>7}" + "".join(f" {1e3 * t:>10.3f} {1e9 * t / pairs:>8.2f}" for t in times))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
