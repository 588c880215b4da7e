"""Linear solves with the matrix-free terms' own unknowns (``ActionSystem``) beside the displacements.

For an operator J du = S du + sum of the terms' actions, where a term's action is
action(du, z) with z solving its constraint A z = B du, GMRES runs on (du, z / scale)
together:

    [ S + E a_du    E a_z ] [ du ]   [ b ]
    [    -B           A   ] [ z  ] = [ 0 ]

so that each iteration applies A once, instead of an inner solve with A in every
product of J. The preconditioner, applied from the right, is block upper-triangular:
z = P_A^-1 r_z (the term's ``precondition``), then du = P_S^-1 (r_du - E a_z z) (the
caller's, e.g. the LU of the assembled part). Terms without a system enter S through
their plain action.
"""

from __future__ import annotations

import numpy as np

KSP_PREFIX = "gossamer_augmented_"   # PETSc options of the augmented GMRES (e.g. -gossamer_augmented_ksp_monitor)


class AugmentedSolve:
    """Solves of J du = b on the free rows ``rows`` of ``assembler`` at (q, step).

    ``systems``: (term, ActionSystem or None) of every matrix-free term
    (``Assembler.action_systems``); ``sparse(du)`` the product of the
    assembled part on those rows and ``sparse_solve(r)`` its preconditioner;
    terms without a system are applied by their ``jacobian_action`` to
    ``action_rtol``.
    """

    def __init__(self, assembler, q, step, systems, sparse, sparse_solve, rows, action_rtol=0.0):
        self.assembler, self.q, self.step = assembler, q, step
        self.sparse, self.sparse_solve, self.rows = sparse, sparse_solve, np.asarray(rows)
        self.action_rtol = action_rtol
        self.systems = [(term, system) for term, system in systems if system is not None]
        self.plain = [term for term, system in systems if system is None]
        self.scales = [np.broadcast_to(np.asarray(system.scale, dtype=float), (system.size,))
                       for _, system in self.systems]
        self.offsets = np.cumsum([self.rows.size] + [system.size for _, system in self.systems])
        self.products = 0
        self.iterations = 0      # GMRES iterations of the last solve
        self.solution = None     # the last solve's whole u (du on the rows, then each system's z / scale)

    @property
    def size(self) -> int:
        return int(self.offsets[-1])

    def displacement(self, du_rows: np.ndarray) -> np.ndarray:
        du = np.zeros(self.assembler.n_free)
        du[self.rows] = du_rows
        return self.assembler.full_displacement(du)

    def split(self, u: np.ndarray) -> tuple[np.ndarray, list]:
        """(du on the rows, each system's z in its own units) of an augmented vector."""
        parts = np.split(u, self.offsets[:-1])
        return parts[0], [part * scale for part, scale in zip(parts[1:], self.scales)]

    def matvec(self, u: np.ndarray) -> np.ndarray:
        self.products += 1
        asm, rows = self.assembler, self.rows
        du_rows, zs = self.split(u)
        dq = self.displacement(du_rows)
        top = self.sparse(du_rows)
        for term in self.plain:
            top = top + asm.gather_action(term, term.jacobian_action(self.q, self.step, dq,
                                                                     rtol=self.action_rtol))[rows]
        constraints = []
        for (term, system), z, scale in zip(self.systems, zs, self.scales):
            system.rtol = self.action_rtol
            top = top + asm.gather_action(term, system.action(dq, z))[rows]
            constraints.append(system.constraint(dq, z) / scale)
        return np.concatenate([top, *constraints])

    def precondition(self, r: np.ndarray) -> np.ndarray:
        asm, rows = self.assembler, self.rows
        parts = np.split(r, self.offsets[:-1])
        top, zs = parts[0], []
        zero = np.zeros(asm.scene.ndof)
        for (term, system), part, scale in zip(self.systems, parts[1:], self.scales):
            z = system.precondition(part * scale)
            top = top - asm.gather_action(term, system.action(zero, z))[rows]
            zs.append(z / scale)
        return np.concatenate([self.sparse_solve(top), *zs])

    def change(self, other: AugmentedSolve, u: np.ndarray, sparse_change) -> np.ndarray:
        """(J_other - J_self) u on the augmented space, for ``other`` the same terms at another step.

        ``sparse_change(du)``: the assembled parts' difference on the rows. Only the terms whose action
        depends on dt (``action_damps``) are applied; the others' actions cancel.
        """
        asm, rows = self.assembler, self.rows
        du_rows, zs = self.split(u)
        dq = self.displacement(du_rows)
        top = sparse_change(du_rows)
        for term in self.plain:
            if term.action_damps:
                top = top + (asm.gather_action(term, term.jacobian_action(self.q, other.step, dq, rtol=self.action_rtol))
                             - asm.gather_action(term, term.jacobian_action(self.q, self.step, dq,
                                                                            rtol=self.action_rtol)))[rows]
        constraints = []
        for (term, mine), (_, theirs), z, scale in zip(self.systems, other.systems, zs, self.scales):
            mine.rtol = theirs.rtol = self.action_rtol
            if not term.action_damps:
                constraints.append(np.zeros(mine.size))
                continue
            top = top + (asm.gather_action(term, theirs.action(dq, z)) - asm.gather_action(term, mine.action(dq, z)))[rows]
            constraints.append((theirs.constraint(dq, z) - mine.constraint(dq, z)) / scale)
        return np.concatenate([top, *constraints])

    def solve(self, b: np.ndarray, rtol: float, restart: int = 100, maxiter: int = 20) -> tuple[np.ndarray, float]:
        """u with J u = b, and the relative residual reached (0 where GMRES met ``rtol``).

        ``b`` on the rows alone (the constraints' right-hand side zero) gives du on the rows; ``b`` on the
        whole augmented space gives the whole u. PETSc's GMRES (options prefix ``gossamer_augmented_``),
        at most ``maxiter`` cycles of ``restart`` iterations, preconditioned from the right, so that its
        residual is the system's own: the two blocks' preconditioners scale their rows differently, and a
        left-preconditioned residual can reach rtol while the true one has not.
        """
        from gossamer.solve.petsc import init_petsc

        PETSc = init_petsc()
        n, comm = self.size, PETSc.COMM_SELF
        operator, preconditioner = PythonOperator(self.matvec), PythonOperator(self.precondition)
        A = PETSc.Mat().createPython([n, n], context=operator, comm=comm)
        A.setUp()
        ksp = PETSc.KSP().create(comm=comm)
        ksp.setOptionsPrefix(KSP_PREFIX)
        ksp.setOperators(A)
        ksp.setType(PETSc.KSP.Type.GMRES)
        ksp.setGMRESRestart(restart)
        ksp.setPCSide(PETSc.PC.Side.RIGHT)
        ksp.setTolerances(rtol=rtol, atol=0.0, max_it=restart * maxiter)
        pc = ksp.getPC()
        pc.setType(PETSc.PC.Type.PYTHON)
        pc.setPythonContext(preconditioner)
        ksp.setFromOptions()
        rhs = PETSc.Vec().createWithArray(np.concatenate([b, np.zeros(n - b.size)]), comm=comm)
        solution = rhs.duplicate()
        ksp.solve(rhs, solution)
        error = operator.error or preconditioner.error
        u = solution.getArray(readonly=True).copy()
        self.iterations, self.solution = ksp.getIterationNumber(), u
        miss = 0.0
        if ksp.getConvergedReason() <= 0 and error is None:
            r = rhs.getArray(readonly=True)
            miss = float(np.linalg.norm(r - self.matvec(u)) / max(np.linalg.norm(r), np.finfo(float).tiny))
            miss = miss if np.isfinite(miss) else np.inf
        for obj in (ksp, A, rhs, solution):
            obj.destroy()
        if error is not None:
            raise error
        return u[: b.size], miss

    def predict(self, du_rows: np.ndarray, scale: float = 1.0) -> None:
        """Hand each system the change ``scale`` times the last solution, for the update ``scale * du_rows``
        (``ActionSystem.predict``: a start for the term's next evaluation)."""
        _, zs = self.split(scale * self.solution)
        dq = self.displacement(scale * du_rows)
        for (_, system), z in zip(self.systems, zs):
            system.predict(dq, z)


class PythonOperator:
    """PETSc python-Mat and python-PC context: y = apply(x) on numpy arrays. An exception inside is kept
    (``error``) and the output set to NaN, so the solve stops and the caller re-raises it as it was."""

    def __init__(self, apply):
        self.apply_array = apply
        self.error = None

    def mult(self, mat, x, y):
        self.apply(None, x, y)

    def apply(self, pc, x, y):
        if self.error is not None:
            y.set(np.nan)
            return
        try:
            y.setArray(self.apply_array(x.getArray(readonly=True)))
        except Exception as error:
            self.error = error
            y.set(np.nan)


class AugmentedKSP:
    """PETSc python-KSP context: Newton's linear solve J du = b by :class:`AugmentedSolve`.

    The assembled part is the COO matrix ``J`` (``J.mult``), its preconditioner the KSP's own PC (the LU of
    the lean or whole COO part, or the ring); GMRES runs to the KSP's rtol within its max_it. With
    ``inner`` (:class:`gossamer.solve.mixed.InnerUnknowns`) Newton's vector carries the terms' inner
    unknowns after the displacements and b their equations; the PC then acts on both (identity on the
    inner rows). Without, each system is told the change of its unknowns along SNES's update -du after a
    solve (``ActionSystem.predict``), so a term can start its next evaluation there.
    """

    def __init__(self, assembler, J, linearisation, action_share: float, on_error, inner=None):
        self.assembler, self.J, self.linearisation = assembler, J, linearisation
        self.action_share = action_share
        self.on_error = on_error   # called with an exception raised inside a solve (the solve then fails)
        self.inner = inner
        self.pc = None
        self.current = None        # the AugmentedSolve at the current linearisation
        self.rtol = 0.0

    def solve_at(self):
        """The AugmentedSolve at the current linearisation (built once per linearisation)."""
        q, step = self.linearisation()
        solve = self.current
        if solve is None or solve.q is not q or solve.step is not step:
            asm = self.assembler
            n = asm.n_free
            m = 0 if self.inner is None else self.inner.size
            vectors = {}

            def apply(operator, r, size):
                if size not in vectors:
                    from petsc4py import PETSc
                    vectors[size] = (PETSc.Vec().createSeq(size, comm=PETSc.COMM_SELF),
                                     PETSc.Vec().createSeq(size, comm=PETSc.COMM_SELF))
                into, out = vectors[size]
                into.setArray(r)
                operator(into, out)
                return out.getArray(readonly=True)[:n].copy()

            solve = AugmentedSolve(asm, q, step, asm.action_systems(q, step),
                                   lambda du: apply(self.J.mult, du, n),
                                   lambda r: apply(self.pc.apply, np.concatenate([r, np.zeros(m)]), n + m),
                                   np.arange(n), action_rtol=self.action_share * self.rtol)
            self.current = solve
        return solve

    def solve(self, ksp, b, x):
        from petsc4py import PETSc

        Reason = PETSc.KSP.ConvergedReason
        try:
            solve, du, miss = self.augmented_solve(ksp, b.getArray(readonly=True))
        except Exception as error:
            self.on_error(error)
            x.set(np.nan)
            ksp.setConvergedReason(Reason.DIVERGED_NANORINF)
            return
        x.setArray(du)
        ksp.setIterationNumber(solve.iterations)
        finite = bool(np.all(np.isfinite(du)))
        ksp.setConvergedReason(Reason.CONVERGED_RTOL if miss == 0.0 and finite else
                               Reason.DIVERGED_NANORINF if not finite else Reason.DIVERGED_MAX_IT)
        if finite and self.inner is None:
            solve.predict(du, -1.0)

    def augmented_solve(self, ksp, b: np.ndarray):
        """(the AugmentedSolve, Newton's update, its miss) for J du = b at the current linearisation."""
        self.pc = ksp.getPC()
        rtol, _, _, max_it = ksp.getTolerances()
        self.rtol = rtol
        solve = self.solve_at()
        solve.action_rtol = self.action_share * rtol
        if self.inner is None:
            du, miss = solve.solve(b, rtol, restart=max_it, maxiter=1)
            return solve, du, miss
        u, miss = solve.solve(self.inner.rows_to_augmented(solve, b), rtol, restart=max_it, maxiter=1)
        return solve, self.inner.from_augmented(solve, u), miss
