"""Cost of the pieces of one Newton iteration of a benchmark scene, at its start state.

    .venv/bin/python benchmarks/components.py S100u [--ring] [--set KEY=VALUE ...]

Prints the set-up time (scene, terms, pattern, LU ordering), each force term's
evaluation with its Jacobian, the whole residual and Jacobian, one LU
factorisation of the sparse part and, for Newton-Krylov, of the lean
preconditioner's part (PETSc's LU, and the substructured LU where the run
takes it), one matrix-free Jacobian action (uniform charge above
100 charged nodes or 25 on a thread), exact and at the accuracy GMRES asks
for, and the peak memory; with ``--ring``, the ring preconditioner's build
and solve. One core; no time step is taken, so even S100u answers in about two minutes.
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import time
from pathlib import Path

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):  # BLAS; numba: GOSSAMER_THREADS
    os.environ[_var] = "1"
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402


def best_ms(function, repeats: int) -> float:
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        function()
        best = min(best, time.perf_counter() - t0)
    return 1e3 * best


def peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def ring_pieces(assembler, values: np.ndarray, q: np.ndarray, repeats: int) -> None:
    """The ring preconditioner at q: build and solve times, and the memory numpy allocates for it (tracemalloc)."""
    import tracemalloc

    from gossamer.solve.ring import RingPreconditioner

    tracemalloc.start()
    ring = RingPreconditioner(assembler)
    ring.build(values, q)
    held, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    print(f"  {'ring build':20s} {best_ms(lambda: ring.build(values, q), repeats):9.2f} ms ({ring.modes} blocks of "
          f"{ring.m} x {ring.m}; allocated {peak / 2**20:.0f} MB at the peak, {held / 2**20:.0f} MB held)")
    r = np.random.default_rng(0).standard_normal(assembler.n_free)
    print(f"  {'ring solve':20s} {best_ms(lambda: ring.solve(r), repeats):9.2f} ms")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="benchmarks/components.py")
    parser.add_argument("scene")
    parser.add_argument("--set", action="append", default=[])
    parser.add_argument("--ring", action="store_true", help="also the ring preconditioner's build and solve")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)

    from benchmarks.__main__ import scene_simulation

    t0 = time.perf_counter()
    sim = scene_simulation(args.scene, args.set)
    PETSc = sim.solver.PETSc
    solver, assembler = sim.solver, sim.assembler
    ordering = solver.options["pc_factor_mat_ordering_type"]
    taken = "substructured lean LU" if solver.lean_lu is not None else f"preconditioner LU ordering {ordering}"
    print(f"{args.scene}: {assembler.n_free} unknowns, {assembler.n_values} Jacobian entries; set-up "
          f"{time.perf_counter() - t0:.2f} s ({taken}); peak {peak_mb():.0f} MB")
    integ = sim.integrator
    step = integ.context(integ.dt)
    q = integ.q.copy()
    for term in sim.terms:
        print(f"  {term.name:20s} {best_ms(lambda: term.evaluate(q, step, jacobian=True), args.repeats):9.2f} ms")
    ms = best_ms(lambda: assembler.residual_and_jacobian(q, step), args.repeats)
    print(f"  {'residual + Jacobian':20s} {ms:9.2f} ms")
    _, values = assembler.residual_and_jacobian(q, step)
    if args.ring:
        ring_pieces(assembler, values, q, args.repeats)
    insert = PETSc.InsertMode.INSERT_VALUES
    solver.J.setValuesCOO(values, addv=insert)
    solver.J.assemble()
    _, full_options = solver.full_snes()
    factors = [("LU factorisation", solver.J, full_options["pc_factor_mat_ordering_type"])]
    if solver.lean_index is not None:  # the lean preconditioner: no near pairs between threads
        lean = solver.P_lean
        if lean is None:  # the run takes the substructured LU: PETSc's for comparison
            lean = solver.coo_matrix(assembler.coo_rows[solver.lean_index], assembler.coo_cols[solver.lean_index])
            ordering = solver.cheapest_ordering(assembler.coo_rows[solver.lean_index],
                                                assembler.coo_cols[solver.lean_index])
        t0 = time.perf_counter()
        lean.setValuesCOO(values.take(solver.lean_index), addv=insert)
        lean.assemble()
        print(f"  {'lean values (take, COO)':20s} {1e3 * (time.perf_counter() - t0):9.2f} ms")
        factors.append(("lean LU", lean, ordering))
    if solver.lean_lu is not None:
        sub = solver.lean_lu
        print(f"  {'substructured LU':20s} {best_ms(lambda: sub.factor(values), args.repeats):9.2f} ms "
              f"(from the COO values; {solver.lean_lu_note})")
        r = np.ones(assembler.n_free)
        print(f"  {'substructured solve':20s} {best_ms(lambda: sub.solve(r), args.repeats):9.2f} ms")
    for label, matrix, matrix_ordering in factors:
        ksp = PETSc.KSP().create(comm=PETSc.COMM_SELF)
        ksp.setOperators(matrix)
        ksp.setType("preonly")
        pc = ksp.getPC()
        pc.setType("lu")
        pc.setFactorOrdering(matrix_ordering)
        pc.setFactorShift(PETSc.Mat.FactorShiftType.INBLOCKS)
        t0 = time.perf_counter()
        ksp.setUp()
        factor = pc.getFactorMatrix().getInfo()["nz_used"]
        print(f"  {label:20s} {1e3 * (time.perf_counter() - t0):9.2f} ms ({factor:.0f} factor entries, "
              f"{matrix_ordering})")
        b = matrix.createVecLeft()
        b.set(1.0)
        x = b.duplicate()
        print(f"  {label.split()[0] + ' solve':20s} {best_ms(lambda: ksp.solve(b, x), args.repeats):9.2f} ms")
        ksp.destroy()
        if matrix is not solver.J and matrix is not solver.P_lean:
            matrix.destroy()              # the comparison's own matrix
    if assembler.matrix_free:
        du = np.random.default_rng(0).standard_normal(assembler.n_free)
        for label, rtol in (("Jacobian action", 0.0), ("action for GMRES", solver.action_rtol)):
            ms = best_ms(lambda: assembler.jacobian_action(q, step, du, rtol=rtol), args.repeats)
            print(f"  {label:20s} {ms:9.2f} ms (rtol {rtol:g})")
    print(f"peak memory {peak_mb():.0f} MB")
    solver.destroy()
    return 0


if __name__ == "__main__":
    sys.exit(main())
