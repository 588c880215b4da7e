"""FEM-style assembly of the backward-Euler residual and Jacobian (paper, Eqs. 8-9).

The COO pattern is built once per scene from every term's stencils: inertia on
the diagonal, then each block's dense (width x width) local Jacobians, row by
row. Each Newton iteration only fills values in the same order. Fixed DOFs get
the index -1, which PETSc's COO assembly ignores; rows are scaled by the
scene's reference force (positions) or moment (twists) so tolerances are
dimensionless.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from gossamer.core.errors import PluginError, RunFailure
from gossamer.core.force_term import ForceTerm, StepContext, block_has_jacobian, matrix_free


def layer_order(scene) -> np.ndarray:
    """All DOFs ordered layer by layer: by position along the threads, then thread.

    Each layer (the nodes and edges at one height on every thread) couples
    only to its neighbours and, through Coulomb's near pairs, within itself,
    so in this order the Jacobian is banded and its LU factors stay thin.
    """
    n_per, n_nodes = scene.nodes_per_thread, scene.n_nodes
    node = np.arange(3 * n_nodes) // 3
    node_along = np.where(node == 0, -1, (node - 1) % n_per)
    edge = np.arange(scene.n_edges)
    along = np.concatenate([node_along, edge % n_per])
    thread = np.concatenate([scene.node_thread[node], scene.edge_thread])
    return np.lexsort((np.arange(scene.ndof), thread, along))


class Block:
    """One stencil block of one term, with its place in the COO value array."""

    def __init__(self, term: ForceTerm, index: int, stencils: np.ndarray, offset: int):
        self.term, self.index, self.stencils = term, index, stencils
        self.width = stencils.shape[1]
        self.flat = stencils.ravel()
        self.offset = offset
        self.size = stencils.shape[0] * self.width * self.width if block_has_jacobian(term, index) else 0


class Assembler:
    """Residual and Jacobian of the free DOFs from a list of force terms."""

    def __init__(self, scene, terms: list[ForceTerm]):
        self.scene, self.terms = scene, list(terms)
        ndof = scene.ndof
        order = layer_order(scene)
        self.free = order[~scene.fixed[order]]
        self.free_index = np.full(ndof, -1, dtype=np.int64)
        self.free_index[self.free] = np.arange(self.free.size)
        self.row_scale = np.where(scene.position_dof, scene.reference_force,
                                  scene.reference_force * scene.reference_length / scene.nodes_per_thread)

        rows, cols = [self.free], [self.free]
        dropped = [np.zeros(self.free.size, dtype=bool)]
        self.blocks: list[Block] = []
        offset = self.free.size
        for term in self.terms:
            for index, stencils in enumerate(term.stencils()):
                stencils = np.ascontiguousarray(stencils, dtype=np.int64)
                if stencils.ndim != 2 or (stencils.size and (stencils.min() < 0 or stencils.max() >= ndof)):
                    raise PluginError(
                        f"force term '{term.name}': stencil block {index} must be a 2-D integer array of "
                        f"DOF indices in [0, {ndof}); got shape {stencils.shape}. Fix: build stencils "
                        f"with scene.node_dofs() / scene.twist_dofs()")
                block = Block(term, index, stencils, offset)
                self.blocks.append(block)
                if block.size:
                    w = block.width
                    rows.append(np.repeat(stencils, w, axis=1).ravel())
                    cols.append(np.tile(stencils, (1, w)).ravel())
                    drop = term.lean_dropped(index) if matrix_free(term) else None
                    drop = np.zeros(len(stencils), dtype=bool) if drop is None else np.asarray(drop, dtype=bool)
                    if drop.shape != (len(stencils),):
                        raise PluginError(
                            f"force term '{term.name}': lean_dropped({index}) returned shape {drop.shape}, "
                            f"expected ({len(stencils)},). Fix: one bool per stencil of the block, or None")
                    dropped.append(np.repeat(drop, w * w))
                    offset += block.size
        rows_global = np.concatenate(rows)
        self.coo_rows = self.free_index[rows_global].astype(np.int32)
        self.coo_cols = self.free_index[np.concatenate(cols)].astype(np.int32)
        # Each COO value is -dF/dq (mass/dt^2 for the first n_free) over its row's scale: the sign goes in here.
        self.value_scale = -1.0 / self.row_scale[rows_global]
        self.value_scale[: self.free.size] *= -1.0
        self.n_values = offset
        dropped = np.concatenate(dropped)
        # COO entries of the lean preconditioner (None: it would be the full one).
        self.lean_keep = ~dropped if dropped.any() else None
        self.term_blocks = {id(t): [b for b in self.blocks if b.term is t] for t in self.terms}
        self.action_terms = [t for t in self.terms if matrix_free(t)]
        self.inertia_mass = scene.mass[self.free]

    @property
    def n_free(self) -> int:
        return self.free.size

    def full_state(self, displacement: np.ndarray, q_old: np.ndarray) -> np.ndarray:
        """The whole DOF vector from the free unknowns, the step's displacement q - q_old.

        Solving for the displacement keeps M/dt^2 (q - q_old - dt v_old) free of
        the cancellation of large positions when dt is small.
        """
        q = q_old.copy()
        q[self.free] += displacement
        return q

    def _check(self, block: Block, result, jacobian: bool):
        force, jac = result
        n, w = block.stencils.shape
        if np.shape(force) != (n, w):
            raise PluginError(f"force term '{block.term.name}': block {block.index} returned forces of "
                              f"shape {np.shape(force)}, expected {(n, w)}. Fix: one row per stencil")
        if jacobian and block.size and np.shape(jac) != (n, w, w):
            raise PluginError(f"force term '{block.term.name}': block {block.index} returned a Jacobian of "
                              f"shape {np.shape(jac)}, expected {(n, w, w)}. Fix: one (width x width) "
                              f"matrix per stencil, or has_jacobian = False")
        return force, jac

    def evaluate_terms(self, q: np.ndarray, step: StepContext, jacobian: bool):
        """Yield (block, local forces, local Jacobian) for every block."""
        for term in self.terms:
            results = term.evaluate(q, step, jacobian=jacobian and term.has_jacobian)
            blocks = self.term_blocks[id(term)]
            if len(results) != len(blocks):
                raise PluginError(f"force term '{term.name}': evaluate returned {len(results)} blocks for "
                                  f"{len(blocks)} stencil blocks. Fix: one (F, dFdq) pair per block")
            for block, result in zip(blocks, results):
                force, jac = self._check(block, result, jacobian)
                yield block, force, jac

    def force(self, q: np.ndarray, step: StepContext) -> np.ndarray:
        """Sum of all term forces as a full DOF vector."""
        total = np.zeros(self.scene.ndof)
        for block, force, _ in self.evaluate_terms(q, step, jacobian=False):
            total += np.bincount(block.flat, weights=np.ravel(force), minlength=self.scene.ndof)
        return total

    def term_forces(self, q: np.ndarray, step: StepContext) -> dict[str, np.ndarray]:
        """Each term's force as a full DOF vector (for output and diagnostics)."""
        out = {term.name: np.zeros(self.scene.ndof) for term in self.terms}
        for block, force, _ in self.evaluate_terms(q, step, jacobian=False):
            out[block.term.name] += np.bincount(block.flat, weights=np.ravel(force),
                                                minlength=self.scene.ndof)
        return out

    def inertia(self, q: np.ndarray, step: StepContext) -> np.ndarray:
        return self.scene.mass / step.dt ** 2 * (q - step.q_old - step.dt * step.v_old)

    def residual(self, q: np.ndarray, step: StepContext) -> np.ndarray:
        """Scaled residual of the free DOFs, R / row_scale (dimensionless)."""
        r = self.inertia(q, step) - self.force(q, step)
        scaled = r[self.free] / self.row_scale[self.free]
        if not np.all(np.isfinite(scaled)):
            self.raise_non_finite(q, step)
        return scaled

    def residual_and_jacobian(self, q: np.ndarray, step: StepContext):
        """Scaled residual and the matching COO values of the scaled Jacobian."""
        total = np.zeros(self.scene.ndof)
        values = np.empty(self.n_values)
        scale = self.value_scale
        np.multiply(self.inertia_mass / step.dt ** 2, scale[: self.n_free], out=values[: self.n_free])
        from gossamer.solve.kernels import scaled_into   # compiled: imported where it is used

        checksum = values[: self.n_free].sum()
        for block, force, jac in self.evaluate_terms(q, step, jacobian=True):
            total += np.bincount(block.flat, weights=np.ravel(force), minlength=self.scene.ndof)
            if block.size:
                checksum += scaled_into(values, np.ravel(jac), scale, block.offset)
        r = self.inertia(q, step) - total
        scaled = r[self.free] / self.row_scale[self.free]
        # The sum is finite where every value is (it is cheaper than the test of each; checked on overflow).
        finite = np.isfinite(checksum) or np.all(np.isfinite(values))
        if not (np.all(np.isfinite(scaled)) and finite):
            self.raise_non_finite(q, step)
        return scaled, values

    @property
    def matrix_free(self) -> bool:
        """Whether part of the Jacobian is applied matrix-free (Newton-Krylov)."""
        return bool(self.action_terms)

    def jacobian_action(self, q: np.ndarray, step: StepContext, du: np.ndarray, rtol: float = 0.0) -> np.ndarray:
        """The scaled Jacobian's matrix-free part applied to free displacements ``du``.

        Returns -(dF/dq du) / row_scale on the free DOFs for the blocks that
        are not in COO form; COO values times ``du`` plus this is J du.
        ``rtol`` is the relative error the caller accepts.
        """
        dq = self.full_displacement(du)
        return sum((self.gather_action(term, term.jacobian_action(q, step, dq, rtol=rtol))
                    for term in self.action_terms), np.zeros(self.n_free))

    def full_displacement(self, du: np.ndarray) -> np.ndarray:
        """A full DOF vector from free displacements (zero on the fixed DOFs)."""
        dq = np.zeros(self.scene.ndof)
        dq[self.free] = du
        return dq

    def gather_action(self, term, actions: list) -> np.ndarray:
        """One term's per-block action (dF/dq) dq as the scaled Jacobian's part, -(dF/dq dq) / row_scale (free DOFs)."""
        total = np.zeros(self.scene.ndof)
        for block, action in zip(self.term_blocks[id(term)], actions):
            if action is not None:
                total += np.bincount(block.flat, weights=np.ravel(action), minlength=self.scene.ndof)
        return -total[self.free] / self.row_scale[self.free]

    def action_systems(self, q: np.ndarray, step: StepContext) -> list:
        """(term, its ActionSystem at (q, step), or None where it has none) of every matrix-free term."""
        return [(term, term.action_system(q, step)) for term in self.action_terms]

    @property
    def action_damps(self) -> bool:
        """Whether a matrix-free part depends on dt (``MatrixFreeTerm.action_damps``)."""
        return any(t.action_damps for t in self.action_terms)

    @property
    def action_symmetric(self) -> bool:
        """Whether every matrix-free part is symmetric in the unscaled DOFs (``MatrixFreeTerm.action_symmetric``)."""
        return all(t.action_symmetric for t in self.action_terms)

    def jacobian_action_transpose(self, q: np.ndarray, step: StepContext, x: np.ndarray,
                                  rtol: float = 0.0) -> np.ndarray:
        """The transpose of :meth:`jacobian_action` applied to ``x``, for symmetric matrix-free parts.

        The scaled part is -D^-1 K with K symmetric and D the row scales, so its
        transpose is -K D^-1 = D (-D^-1 K) D^-1.
        """
        if not self.action_symmetric:
            names = [t.name for t in self.action_terms if not t.action_symmetric]
            raise PluginError(f"force terms {names} do not declare a symmetric matrix-free Jacobian "
                              f"(action_symmetric), so its transpose is unknown. Fix: use a solver that needs no "
                              f"transpose (the default newtonls), or set action_symmetric where dF/dq is symmetric")
        scale = self.row_scale[self.free]
        return scale * self.jacobian_action(q, step, x / scale, rtol=rtol)

    def raise_non_finite(self, q: np.ndarray, step: StepContext):
        """Name the term that produced NaN or Inf, and where."""
        if not np.all(np.isfinite(q)):
            bad = np.flatnonzero(~np.isfinite(q))[0]
            raise RunFailure(f"non-finite state at t={step.t_new:.6g} s (DOF {bad}); the step diverged")
        for block, force, jac in self.evaluate_terms(q, step, jacobian=True):
            for what, array in (("force", force), ("Jacobian", jac)):
                if array is not None and not np.all(np.isfinite(array)):
                    row = np.flatnonzero(~np.all(np.isfinite(array.reshape(len(array), -1)), axis=1))[0]
                    raise RunFailure(
                        f"force term '{block.term.name}' returned a non-finite {what} at t={step.t_new:.6g} s "
                        f"(stencil {row}: DOFs {block.stencils[row].tolist()}). Fix: check the term near "
                        f"coincident nodes or reduce dt_max")
        raise RunFailure(f"non-finite residual at t={step.t_new:.6g} s")

    def jacobian_matrix(self, values: np.ndarray, lean: bool = False) -> sp.csr_matrix:
        """The scaled Jacobian's COO part as a scipy CSR matrix (duplicates summed), for tests and checks.

        With ``lean``, only the lean preconditioner's share (``lean_keep``; all of it when that is None).
        """
        keep = (self.coo_rows >= 0) & (self.coo_cols >= 0)
        if lean and self.lean_keep is not None:
            keep &= self.lean_keep
        return sp.coo_matrix((values[keep], (self.coo_rows[keep], self.coo_cols[keep])),
                             shape=(self.n_free, self.n_free)).tocsr()

