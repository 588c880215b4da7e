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
from scipy.sparse.linalg import LinearOperator, gmres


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
            if not term.action_damps:
                constraints.append(np.zeros(mine.size))
                continue
            top = top + (asm.gather_action(term, theirs.action(dq, z)) - asm.gather_action(term, mine.action(dq, z)))[rows]
            constraints.append((theirs.constraint(dq, z) - mine.constraint(dq, z)) / scale)
        return np.concatenate([top, *constraints])

    def solve(self, b: np.ndarray, rtol: float, restart: int = 100, maxiter: int = 20) -> tuple[np.ndarray, float]:
        """u with J u = b, and the relative residual reached (0 where GMRES met ``rtol``).

        ``b`` on the rows alone (the constraints' right-hand side zero) gives du on the rows; ``b`` on the
        whole augmented space gives the whole u.
        """
        n = self.size
        # Preconditioned from the right, so that GMRES's residual is the system's own: the two blocks'
        # preconditioners scale their rows differently, and a left-preconditioned residual can reach rtol
        # while the true one has not.
        A = LinearOperator((n, n), matvec=lambda y: self.matvec(self.precondition(y)), dtype=float)
        rhs = np.concatenate([b, np.zeros(n - b.size)])
        count = [0]
        y, info = gmres(A, rhs, rtol=rtol, atol=0.0, restart=restart, maxiter=maxiter,
                        callback=lambda _: count.__setitem__(0, count[0] + 1), callback_type="pr_norm")
        u = self.precondition(y)
        self.iterations, self.solution = count[0], u
        miss = 0.0
        if info != 0:
            miss = float(np.linalg.norm(rhs - self.matvec(u)) / max(np.linalg.norm(rhs), np.finfo(float).tiny))
        return u[: b.size], miss

    def predict(self, du_rows: np.ndarray, scale: float = 1.0) -> None:
        """Hand each system the change ``scale`` times the last solution, for the update ``scale * du_rows``
        (``ActionSystem.predict``: a start for the term's next evaluation)."""
        _, zs = self.split(scale * self.solution)
        dq = self.displacement(scale * du_rows)
        for (_, system), z in zip(self.systems, zs):
            system.predict(dq, z)


class AugmentedKSP:
    """PETSc python-KSP context: Newton's linear solve J du = b by :class:`AugmentedSolve`.

    The assembled part is the COO matrix ``J`` (``J.mult``), its preconditioner the KSP's own PC (the LU of
    the lean or whole COO part, or the ring); GMRES runs to the KSP's rtol within its max_it. After a
    solve each system is told the change of its unknowns along SNES's update -du
    (``ActionSystem.predict``), so a term can start its next evaluation there.
    """

    def __init__(self, assembler, J, linearisation, action_share: float):
        self.assembler, self.J, self.linearisation = assembler, J, linearisation
        self.action_share = action_share
        self.last = None   # the AugmentedSolve of the last solve

    def solve(self, ksp, b, x):
        from petsc4py import PETSc

        asm = self.assembler
        q, step = self.linearisation()
        pc = ksp.getPC()
        rtol, _, _, max_it = ksp.getTolerances()
        into, out = b.duplicate(), b.duplicate()

        def apply(operator, r):
            into.setArray(r)
            operator(into, out)
            return out.getArray(readonly=True).copy()

        solve = AugmentedSolve(asm, q, step, asm.action_systems(q, step), lambda du: apply(self.J.mult, du),
                               lambda r: apply(pc.apply, r), np.arange(asm.n_free),
                               action_rtol=self.action_share * rtol)
        du, miss = solve.solve(b.getArray(readonly=True), rtol, restart=max_it, maxiter=1)
        into.destroy(), out.destroy()
        x.setArray(du)
        ksp.setIterationNumber(solve.iterations)
        Reason = PETSc.KSP.ConvergedReason
        finite = bool(np.all(np.isfinite(du)))
        ksp.setConvergedReason(Reason.CONVERGED_RTOL if miss == 0.0 and finite else
                               Reason.DIVERGED_NANORINF if not finite else Reason.DIVERGED_MAX_IT)
        if finite:
            solve.predict(du, -1.0)
        self.last = solve
