"""Newton on the displacements and the matrix-free terms' inner unknowns together: the mixed formulation.

A term with ``inner_size`` unknowns of its own (the slender-body drags) puts them into Newton's vector after
the free DOFs, in units of the reference force, and their equations (``inner_residual``) after the
residual's rows. Then the term solves nothing inside an evaluation: its equations converge with Newton's.
Their linearisation is the term's ``ActionSystem`` with z = dy - L dq (``ActionSystem.unknowns_change``
gives dy = z + L dq), so a Newton linear solve is an ``AugmentedSolve`` whose right-hand side fills the
constraint rows too.
"""

from __future__ import annotations

import numpy as np


class InnerUnknowns:
    """The inner unknowns of an assembler's terms in Newton's vector, after its ``n_free`` displacements."""

    def __init__(self, assembler):
        self.terms = [term for term in assembler.action_terms if term.inner_size]
        self.offsets = np.cumsum([0] + [term.inner_size for term in self.terms])
        self.size = int(self.offsets[-1])
        self.n_free = assembler.n_free
        self.scale = assembler.scene.reference_force
        self.first = np.zeros(self.size)   # the start of the current Newton solve (start)

    @staticmethod
    def apply_to(assembler) -> bool:
        """Whether Newton takes the mixed formulation: every term that hands out an action system has inner
        unknowns for it (and there is one)."""
        systems = [term for term in assembler.action_terms if term.has_action_system]
        return bool(systems) and all(term.inner_size for term in systems)

    def parts(self, y: np.ndarray) -> list:
        return np.split(y, self.offsets[1:-1])

    def start(self, q: np.ndarray, step, again: bool = False) -> np.ndarray:
        """Newton's start for the unknowns: the terms' (``inner_unknowns``), or ``again`` the current solve's
        start (a solve that goes on from its guess after a non-finite iterate, whose drags the terms now hold)."""
        if not again:
            self.first = np.concatenate([term.inner_unknowns(q, step) for term in self.terms]) / self.scale
        return self.first.copy()

    def finish(self, y: np.ndarray | None) -> None:
        """After a Newton solve: the terms keep its unknowns ``y`` as the start of the next solve, or, where it
        failed (None), the start of this one: a diverged iterate is no start for a retry with a smaller dt."""
        self.give(self.first if y is None else y)
        self.release()

    def give(self, y: np.ndarray) -> None:
        for term, part in zip(self.terms, self.parts(y)):
            term.set_inner_unknowns(part * self.scale)

    def release(self) -> None:
        for term in self.terms:
            term.set_inner_unknowns(None)

    def residual(self, q: np.ndarray, step) -> np.ndarray:
        return np.concatenate([term.inner_residual(q, step) for term in self.terms]) / self.scale

    def to_augmented(self, solve, x: np.ndarray) -> np.ndarray:
        """Newton's (du, dy) as the augmented (du, z / system scale) of ``solve`` (an AugmentedSolve)."""
        n = self.n_free
        dq = solve.displacement(x[:n])
        zs = [(dy * self.scale - system.unknowns_change(dq, np.zeros(system.size))) / system.scale
              for (_, system), dy in zip(solve.systems, self.parts(x[n:]))]
        return np.concatenate([x[:n], *zs])

    def from_augmented(self, solve, u: np.ndarray) -> np.ndarray:
        """The augmented (du, z / system scale) as Newton's (du, dy)."""
        du, zs = solve.split(u)
        dq = solve.displacement(du)
        return np.concatenate([du, *[system.unknowns_change(dq, z) / self.scale
                                     for (_, system), z in zip(solve.systems, zs)]])

    def rows_to_augmented(self, solve, b: np.ndarray) -> np.ndarray:
        """Newton's right-hand side (residual rows, equations / reference force) as the augmented one's
        (constraint rows / system scale)."""
        n = self.n_free
        return np.concatenate([b[:n], *[part * self.scale / system.scale
                                        for (_, system), part in zip(solve.systems, self.parts(b[n:]))]])

    def rows_from_augmented(self, solve, r: np.ndarray) -> np.ndarray:
        """The inverse of :meth:`rows_to_augmented` (each system's size is its term's ``inner_size``)."""
        n = self.n_free
        return np.concatenate([r[:n], *[part * system.scale / self.scale
                                        for (_, system), part in zip(solve.systems, self.parts(r[n:]))]])


class MixedOperator:
    """PETSc python-Mat context: Newton's Jacobian on (du, dy), for line searches that apply it (bt)."""

    def __init__(self, inner: InnerUnknowns, solve_at):
        self.inner, self.solve_at = inner, solve_at   # solve_at(): the AugmentedSolve at the linearisation

    def mult(self, mat, x, y):
        solve = self.solve_at()
        u = self.inner.to_augmented(solve, x.getArray(readonly=True))
        y.setArray(self.inner.rows_from_augmented(solve, solve.matvec(u)))
