"""Time the compiled all-pairs Coulomb kernels: ns per pair, best of five, on 1 or more threads.

    .venv/bin/python benchmarks/kernels.py [800 3200 10000] [--threads 1 2] [--csv FILE]

Random positions in a 0.5 m box, uniform charges; the action is applied to a
random displacement. Prints n, the forces' and the action's ms per call and
ns per pair (n (n - 1) / 2 pairs); the action both in double and in single precision.
With GOSSAMER_VECTOR_WIDTH=512 in the environment the kernels compile for
512-bit vectors (gossamer.core.vector_width), and the forces refine the inverse
distance from single precision's estimate where the Coulomb term then does
(``refined_inverse_distance``; ``--refine on`` or ``off`` to compare).
With ``--threads`` each size is timed on each thread count (numba.set_num_threads)
and ``--csv`` appends the rows (benchmarks/results-kernel-threads.csv): the kernels'
own parallel scaling, which bounds a whole run's on the same machine. Beside them,
``chain_ms`` times a latency-bound scalar recurrence of the same length per thread
task (no vectors, no memory traffic): where it scales and the kernels do not, the
threads share the vector units (or the memory bandwidth), not the work.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):  # BLAS; numba: GOSSAMER_THREADS
    os.environ[_var] = "1"
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
from numba import njit, prange  # noqa: E402


def best_seconds(function, args, repeats: int, rounds: int = 5) -> float:
    best = np.inf
    for _ in range(rounds):
        t0 = time.perf_counter()
        for _ in range(repeats):
            function(*args)
        best = min(best, (time.perf_counter() - t0) / repeats)
    return best


@njit(parallel=True)
def chain(steps: int, tasks: int):
    """``tasks`` latency-bound recurrences of ``steps`` steps each, in parallel."""
    out = np.empty(tasks)
    for task in prange(tasks):
        x = 1.0 + task
        for _ in range(steps):
            x = x * 0.9999999 + 1e-7   # each step waits on the last: one multiply-add's latency
        out[task] = x
    return out


def scalar_chain(n: int, tasks: int = 64):
    """A recurrence of n^2 / 2 steps in all, the pairs of n nodes, in ``tasks`` parallel pieces."""
    return chain(max(1, n * n // (2 * tasks)), tasks)


def main(argv=None) -> int:
    import numba

    from gossamer.core.vector_width import refined_inverse_distance, wide_vectors
    from gossamer_plugins.coulomb.direct import all_pairs_action, all_pairs_forces

    parser = argparse.ArgumentParser(prog="benchmarks/kernels.py")
    parser.add_argument("sizes", nargs="*", type=int, default=[800, 3200, 10000])
    parser.add_argument("--threads", nargs="+", type=int, default=[1], help="thread counts to time on")
    parser.add_argument("--refine", choices=("auto", "on", "off"), default="auto",
                        help="the forces' refined inverse distance (auto: as the Coulomb term chooses)")
    parser.add_argument("--csv", help="append the rows to this CSV file")
    args = parser.parse_args(argv)
    refine = refined_inverse_distance() if args.refine == "auto" else args.refine == "on"
    rng = np.random.default_rng(0)
    k_e = 8.9875517923e9
    kernels = ("forces", "action", "single", "chain")
    rows = []
    print(f"{'n':>7} {'threads':>7} {'forces ms':>10} {'ns/pair':>8} {'action ms':>10} {'ns/pair':>8} "
          f"{'single ms':>10} {'ns/pair':>8} {'chain ms':>10}")
    for n in args.sizes:
        x = [np.ascontiguousarray(c) for c in (0.5 * rng.random((3, n)))]
        d = [np.ascontiguousarray(c) for c in rng.standard_normal((3, n))]
        charge = np.full(n, 2.5e-11)
        single, zero = np.float32, np.zeros(n)
        forces_args = (*x, charge, k_e, 0.0, refine)
        action_args = (*x, zero, zero, zero, charge, k_e, *d, 1.0)
        # The single-precision pass on O(1) data in high and low parts, as the Coulomb term hands it over.
        high = [c.astype(single) for c in x]
        low = [(c - h).astype(single) for c, h in zip(x, high)]
        single_args = (*high, *low, np.ones(n, single), k_e, *[c.astype(single) for c in d], single(1.0))
        calls = ((all_pairs_forces, forces_args), (all_pairs_action, action_args), (all_pairs_action, single_args),
                 (scalar_chain, (n,)))
        for function, call_args in calls:
            function(*call_args)  # compiled (or loaded from the cache) before timing
        repeats = max(1, int(1e7 / n ** 2))
        pairs = n * (n - 1) / 2
        for threads in args.threads:
            settled = numba.get_num_threads()
            numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
            try:
                times = [best_seconds(function, call_args, repeats) for function, call_args in calls]
            finally:
                numba.set_num_threads(settled)
            print(f"{n:>7} {threads:>7}" + "".join(f" {1e3 * t:>10.3f} {1e9 * t / pairs:>8.2f}" for t in times[:3])
                  + f" {1e3 * times[3]:>10.3f}")
            rows.append({"n": n, "threads": threads, "wide_vectors": wide_vectors(), "refine": refine,
                         **{f"{name}_ms": round(1e3 * t, 4) for name, t in zip(kernels, times)}})
    if args.csv:
        from benchmarks.__main__ import write_csv

        write_csv(Path(args.csv), rows, list(rows[0]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
