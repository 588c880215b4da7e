"""Newton's method for one backward-Euler step with PETSc SNES (paper, Algorithm 1).

All PETSc objects live on ``PETSc.COMM_SELF``: one case never spans ranks.
The Jacobian has the assembler's fixed COO pattern (``setPreallocationCOO``
once, ``setValuesCOO`` per iteration). The unknowns are the step's displacements
q - q_old of the free DOFs. A step has converged when the scaled residual
(force rows over the reference force, twist rows over the reference moment)
is below ``ftol`` in the max norm, or when the Newton update is below
``stol`` times the thread length: then the remaining residual is round-off
of stiff forces (EA/dl ~ 1e5 N/m turns eps |x| into ~1e-12 N) and moves no
node by more than the update.

Newton-Krylov solves (terms with a matrix-free action) precondition GMRES
with the LU of a lean share of the COO part by default: the entries that
terms mark with ``lean_dropped`` (Coulomb's near pairs between threads) stay
in the operator but leave the LU. With ``solver.fallback`` a run's first step
and any solve whose GMRES fails on the lean LU go on with the full one, the
latter while the full LU costs at most ``FALLBACK_MAX_COST`` lean ones.
``solver.preconditioner = "ring"`` starts a run on the ring preconditioner
(``gossamer.solve.ring``: block-circulant over the threads, exact while the
threads stand on their start polygon) and leaves it for the lean LU for
good at the first solve whose GMRES fails on it (at most 3
``RING_MAX_LINEAR`` iterations per Newton system) or needs more than
``RING_MAX_LINEAR`` iterations per Newton iteration.

Where a matrix-free term writes its action as a linear system of its own (``ActionSystem``), Newton's KSP
iterates on the displacements and that system's unknowns together (``gossamer.solve.augmented.AugmentedKSP``),
preconditioned by the PC above; where the term also takes inner unknowns (``inner_size``, the slender-body
drags), they join Newton's vector after the free DOFs and their equations its function (the mixed
formulation, ``gossamer.solve.mixed``), and the PC's matrix gets an identity on their rows. A case that
sets ``ksp_type`` gets the plain KSP, with the terms' actions inside its products.

PETSc options come from ``[solver.petsc]`` (nested tables are joined with
``_``) and from the command line under the prefix ``gossamer_``; the command
line wins, and case options are removed from the database after each use so
cases run one after another do not leak options into each other.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as sla

from gossamer.core.errors import CaseError
from gossamer.solve.augmented import AugmentedKSP
from gossamer.solve.mixed import InnerUnknowns, MixedOperator
from gossamer.solve.petsc import init_petsc


PREFIX = "gossamer_"
ACTION_SHARE = 0.1  # the matrix-free action's accepted relative error, as a share of GMRES's rtol
RELAX_MAX = 1e3  # at most this many times ACTION_SHARE rtol as GMRES's residual falls (relaxed_action_rtol)
FUSED_LINE_SEARCHES = ("basic", "bt")  # the Jacobian is wanted at the last point the line search evaluates
ORDERINGS = ("nd", "rcm")  # LU orderings tried on each pattern (see NewtonSolver.cheapest_ordering)
# The lean LU is substructured from an interface of this many DOFs (gossamer.solve.substructure): below,
# PETSc's LU of the small dense crowd costs less than the python preconditioner's calls
# (benchmarks/thresholds.md).
SUBSTRUCTURED_FROM = 150
# After the first step, solves fall back to the full LU only while its counted work is at most this many lean
# ones: beyond, rejecting the step is as fast or faster (benchmarks/thresholds.md).
FALLBACK_MAX_COST = 100.0
# The ring is left for the lean LU after a solve with more GMRES iterations per Newton iteration than this.
RING_MAX_LINEAR = 10.0
LINE_SEARCH = "basic"  # full Newton steps, the paper's Algorithm 1; [solver.petsc] snes_linesearch_type changes it
RING_GMRES_CAP = 3.0  # ring: GMRES iterations per Newton system at most, in units of RING_MAX_LINEAR
# divergence_factor: growth counts only while the residual is above this share of the step's first. Below,
# a tenfold growth is the tail of inexact linear solves near the tolerance, not a departure from Newton's
# basin (benchmarks/thresholds.md).
DIVERGENCE_FLOOR = 1e-2
# Forces that a term solves for (StepContext.force_atol) may err by this share of the residual tolerance.
FORCE_SHARE = 1e-2
# Terms' inner unknowns (MatrixFreeTerm.inner_size) join Newton's (the mixed formulation, gossamer.solve.mixed).
INNER_UNKNOWNS = True


def flatten_options(table: dict, parent: str = "") -> dict[str, str]:
    """``{"ksp": {"type": "preonly"}}`` -> ``{"ksp_type": "preonly"}`` (PETSc option names).

    ``true`` sets a flag (``-snes_monitor``), ``false`` leaves the option out:
    PETSc's monitor and viewer options refuse the words true and false.
    """
    flat = {}
    for key, value in table.items():
        name = f"{parent}_{key}" if parent else str(key)
        name = name.lstrip("-")
        if isinstance(value, dict):
            flat.update(flatten_options(value, name))
        elif isinstance(value, bool):
            if value:
                flat[name] = ""
        elif value is None or value == "":
            flat[name] = ""
        else:
            flat[name] = str(value)
    return flat


class ScopedOptions:
    """Insert options under a prefix for the duration of a ``with`` block."""

    def __init__(self, PETSc, options: dict[str, str], prefix: str = PREFIX):
        self.database = PETSc.Options()
        self.options, self.prefix = options, prefix
        self.inserted: list[str] = []

    def __enter__(self):
        for key, value in self.options.items():
            full = self.prefix + key
            if not self.database.hasName(full):  # the command line wins
                self.database.setValue(full, value)
                self.inserted.append(full)
        return self

    def __exit__(self, *exc):
        for full in self.inserted:
            self.database.delValue(full)
        self.inserted.clear()


@dataclass
class SolveResult:
    converged: bool
    iterations: int
    linear_iterations: int
    reason: str
    residual: float  # max-norm of the scaled residual at the end
    error: Exception | None = None
    fallback: bool = False  # the lean preconditioner's GMRES failed; the full one finished the solve


class NewtonSolver:
    """SNES Newton line-search solver on the free DOFs of an assembler."""

    def __init__(self, assembler, solver_config: dict, PETSc=None):
        # Compiled (numba) code, imported here so that importing the solver builds nothing in numba
        # (gossamer.core.vector_width chooses the width by the case first).
        from gossamer.solve.ring import RingPreconditioner
        from gossamer.solve.substructure import SubstructuredLU, thread_band_keys

        self.PETSc = PETSc or init_petsc()
        self.assembler = assembler
        self.ftol = solver_config["ftol"]
        self.stol = solver_config["stol"] * assembler.scene.reference_length
        self.max_iterations = solver_config["max_iterations"]
        self.divergence_factor = solver_config["divergence_factor"]
        self.previous_residual = self.first_residual = np.inf
        self.step = None
        self.q_old = None
        self.last_residual = np.inf
        self._error = None

        PETSc = self.PETSc
        n = assembler.n_free
        comm = PETSc.COMM_SELF
        self.given = flatten_options(solver_config.get("petsc", {}))
        # Terms with an ActionSystem: GMRES iterates on its unknowns beside the displacements (unless the
        # case chooses a KSP), and where they take inner unknowns Newton solves for those too (mixed).
        self.augmented = (any(term.has_action_system for term in assembler.action_terms)
                          and "ksp_type" not in self.given and not PETSc.Options().hasName(PREFIX + "ksp_type"))
        self.inner = InnerUnknowns(assembler) if (self.augmented and INNER_UNKNOWNS
                                                  and InnerUnknowns.apply_to(assembler)) else None
        size = n + (self.inner.size if self.inner else 0)
        self.x = PETSc.Vec().createSeq(size, comm=comm)
        self.f = PETSc.Vec().createSeq(size, comm=comm)
        self.J = self.coo_matrix(assembler.coo_rows, assembler.coo_cols)
        self.extended = {}   # mixed: id of an n_free COO matrix -> (that matrix with an identity on the inner rows, it)
        self.extend(self.J, assembler.coo_rows, assembler.coo_cols)
        self.operator = None
        self.action_rtol = 0.0
        self.krylov_first = self.krylov_last = 0.0
        self.A = self.J
        if assembler.matrix_free:
            # Newton-Krylov: the operator is the COO part plus the terms' matrix-free action,
            # the preconditioner the COO part alone (or its lean share).
            self.operator = JacobianOperator(self)
            context = self.operator
            if self.inner:
                self.mixed_context = AugmentedKSP(assembler, self.J, self.linearisation, ACTION_SHARE,
                                                  self.keep_error, self.inner)
                context = MixedOperator(self.inner, self.mixed_context.solve_at)
            self.A = PETSc.Mat().createPython([size, size], context=context, comm=comm)
            self.A.setUp()
        keep = assembler.lean_keep if assembler.matrix_free else None
        # COO values of the lean preconditioner, as indices (a take is 3x faster than a mask).
        self.lean_index = None
        self.P_lean = None     # PETSc's matrix for its sparse LU of the lean share, or
        self.lean_lu = None    # the substructured LU of it (threads as bands, the crowd dense)
        self.lean_lu_note = ""
        self.lean_lu_failed = False   # a factorisation of the substructured LU met a zero or non-finite pivot
        if keep is not None and solver_config["preconditioner"] in ("lean", "ring"):
            self.lean_index = np.flatnonzero(keep)
            rows, cols = assembler.coo_rows[self.lean_index], assembler.coo_cols[self.lean_index]
            pc_given = [name for name in [*self.given, *PETSc.Options().getAll()]
                        if name.removeprefix(PREFIX).startswith("pc_")]
            if pc_given:
                self.lean_lu_note = f"PETSc options {', '.join(sorted(set(pc_given)))} given"
            else:
                thread, key = thread_band_keys(assembler.scene, assembler.free)
                self.lean_lu, self.lean_lu_note = SubstructuredLU.plan(n, rows, cols, thread, key,
                                                                       source=self.lean_index)
                small = self.lean_lu is not None and self.lean_lu.n_interface < SUBSTRUCTURED_FROM
                if small:
                    self.lean_lu_note = (f"an interface of {self.lean_lu.n_interface} DOFs, below "
                                         f"{SUBSTRUCTURED_FROM}, where PETSc's LU is as fast")
                    self.lean_lu = None
            if self.lean_lu is None:
                self.P_lean = self.coo_matrix(rows, cols)
                self.extend(self.P_lean, rows, cols)
        self.fallback = solver_config["fallback"]
        self.fallback_max_cost = FALLBACK_MAX_COST
        self.factor_work = {}  # "lean"/"full": counted LU multiply-adds of the ordering taken (if counted)
        self.ring_max_linear = RING_MAX_LINEAR
        self.has_lean = self.P_lean is not None or self.lean_lu is not None
        self.lean_active = self.has_lean
        self.snes, self.options = self.build_snes(self.J if self.P_lean is None else self.P_lean, lean=self.has_lean)
        self.ring = self.snes_ring = self.options_ring = None
        if solver_config["preconditioner"] == "ring" and self.operator is not None:
            self.ring = RingPreconditioner(assembler)
            self.snes_ring, self.options_ring = self.build_snes(self.J, ring=True)
        self.snes_full = self.options_full = None  # built when first needed (first step, fallback)
        if not self.lean_active:
            self.snes_full, self.options_full = self.snes, self.options
        # With full Newton steps every residual is followed by a Jacobian at the same point
        # (unless converged): evaluate both at once. So with backtracking, whose last trial point is
        # the one taken; line searches that end elsewhere (l2, cp) evaluate apart.
        self.fused = self.snes.getLineSearch().getType() in FUSED_LINE_SEARCHES
        self._cached = None

    @property
    def ring_active(self) -> bool:
        """Whether solves still start on the ring preconditioner (the run has not left it)."""
        return self.ring is not None

    @property
    def fallback_pays(self) -> bool:
        """Whether a failed lean solve after the first step may go on with the full LU.

        Only while the full factorisation's counted work is at most
        ``FALLBACK_MAX_COST`` lean ones: beyond that, rejecting the step is as
        fast or faster than solving on the full LU (benchmarks/thresholds.md).
        Unknown (orderings given by hand, full LU not yet built) counts as
        paying.
        """
        if not self.fallback:
            return False
        lean, full = self.factor_work.get("lean"), self.factor_work.get("full")
        return lean is None or full is None or full <= self.fallback_max_cost * lean

    def full_snes(self):
        """The SNES whose preconditioner is the LU of the whole COO part, built when first needed."""
        if self.snes_full is None:
            self.snes_full, self.options_full = self.build_snes(self.J)
        return self.snes_full, self.options_full

    def linearisation(self):
        """(q, step) of the current Jacobian."""
        return self.operator.q, self.step

    def extend(self, M, rows: np.ndarray, cols: np.ndarray) -> None:
        """Mixed: the COO matrix M of the free DOFs with an identity on the inner rows, as SNES's Pmat."""
        if self.inner:
            inner = np.arange(self.assembler.n_free, self.assembler.n_free + self.inner.size)
            self.extended[id(M)] = (self.coo_matrix(np.concatenate([rows, inner]), np.concatenate([cols, inner]),
                                                    self.assembler.n_free + self.inner.size), M)

    def coo_matrix(self, rows: np.ndarray, cols: np.ndarray, size: int | None = None):
        """An AIJ matrix with the fixed COO pattern (rows, cols) of the free DOFs."""
        PETSc, n = self.PETSc, size or self.assembler.n_free
        M = PETSc.Mat().create(comm=PETSc.COMM_SELF)
        M.setSizes([n, n])
        M.setType(PETSc.Mat.Type.AIJ)
        # PETSc may reorder the index arrays it is given: hand it copies.
        M.setPreallocationCOO(rows.astype(PETSc.IntType), cols.astype(PETSc.IntType))
        return M

    def build_snes(self, P, ring: bool = False, lean: bool = False):
        """A SNES on this solver's function with preconditioner matrix P; (snes, its options).

        With ``ring``, GMRES is preconditioned by the ring preconditioner (a PETSc python PC) and P unused;
        with ``lean`` and a substructured lean LU, by that LU (a python PC too).
        """
        substructured = lean and self.lean_lu is not None
        PETSc, assembler = self.PETSc, self.assembler
        snes = PETSc.SNES().create(comm=PETSc.COMM_SELF)
        snes.setOptionsPrefix(PREFIX)
        snes.setFunction(self._function, self.f)
        snes.setJacobian(self._jacobian, self.A, self.extended.get(id(P), (P,))[0])
        snes.setConvergenceTest(self._converged)
        defaults = {
            "snes_type": "newtonls",
            "snes_linesearch_type": LINE_SEARCH,
            "snes_max_it": str(self.max_iterations),
            "snes_max_funcs": str(100 * self.max_iterations),
            "ksp_type": "preonly",
            "pc_type": "lu",
            "pc_factor_mat_ordering_type": "nd",
            "pc_factor_shift_type": "inblocks",
        }
        if assembler.matrix_free:
            # Right preconditioning: GMRES's rtol bounds the true residual, which the rounding of a
            # single-precision action (1e-7 of J d) cannot stall as it did the preconditioned one.
            defaults.update({"ksp_type": "gmres", "ksp_rtol": "1e-4", "ksp_max_it": "100",
                             "ksp_gmres_restart": "100", "ksp_pc_side": "right"})
        ordering_free = "pc_factor_mat_ordering_type" not in self.given and not PETSc.Options().hasName(
            PREFIX + "pc_factor_mat_ordering_type")
        # A substructured lean LU needs no ordering, but the fallback's rule weighs the full LU's counted
        # work against PETSc's lean one.
        if (substructured and self.fallback) or (not substructured and not ring and ordering_free):
            keep = self.lean_index if lean else slice(None)
            ordering = self.cheapest_ordering(assembler.coo_rows[keep], assembler.coo_cols[keep])
            self.factor_work["lean" if lean else "full"] = min(self.factor_flops.values())
            if not substructured:
                defaults["pc_factor_mat_ordering_type"] = ordering
        if ring:
            # A solve the ring cannot carry ends early and goes on with the lean LU.
            defaults["ksp_max_it"] = str(max(1, int(np.ceil(RING_GMRES_CAP * self.ring_max_linear))))
        defaults.update(self.given)
        try:
            with ScopedOptions(PETSc, defaults):
                snes.setFromOptions()
        except PETSc.Error as error:
            raise CaseError(assembler.scene.case_source, "solver.petsc",
                            f"PETSc refused the solver options (PETSc error {error.ierr})",
                            "check the option names and values (gossamer run CASE -gossamer_help lists them)") from None
        if ring or substructured:
            pc = snes.getKSP().getPC()
            pc.setType(PETSc.PC.Type.PYTHON)
            # The ring is looked up per call: leave_ring() frees it.
            solve = (lambda r: self.ring.solve(r)) if ring else self.lean_lu.solve
            if self.inner:      # the identity on the inner rows
                n = assembler.n_free
                solve = (lambda r, top=solve: np.concatenate([top(r[:n]), r[n:]]))
            pc.setPythonContext(SolveContext(solve))
        if self.operator is not None:
            self.action_rtol = ACTION_SHARE * snes.getKSP().getTolerances()[0]
            snes.getKSP().setMonitor(self._krylov_monitor)
            if self.augmented:
                ksp = snes.getKSP()
                ksp.setType(PETSc.KSP.Type.PYTHON)
                ksp.setPythonContext(AugmentedKSP(assembler, self.J, self.linearisation, ACTION_SHARE,
                                                  self.keep_error, self.inner))
        return snes, defaults

    def cheapest_ordering(self, rows: np.ndarray, cols: np.ndarray, candidates=ORDERINGS) -> str:
        """The LU ordering with the fewest factorisation flops on the COO pattern (rows, cols).

        Nested dissection suits the tree-like rod pattern; reverse Cuthill-McKee
        the banded one where Coulomb's near pairs couple the threads layer by
        layer. The pattern is fixed, so each of PETSc's orderings is applied to
        it once and the factors' structure (no pivoting, as PETSc's LU) is
        counted: deterministic, so a resumed run picks the same.
        """
        PETSc, a = self.PETSc, self.assembler
        keep = (rows >= 0) & (cols >= 0)
        pattern = sp.coo_matrix((np.ones(keep.sum()), (rows[keep], cols[keep])),
                                shape=(a.n_free, a.n_free)).tocsr()
        J = PETSc.Mat().createAIJ([a.n_free, a.n_free], csr=(pattern.indptr.astype(PETSc.IntType),
                                  pattern.indices.astype(PETSc.IntType), pattern.data), comm=PETSc.COMM_SELF)
        self.factor_flops = {}
        for ordering in candidates:
            rows, _ = J.getOrdering(ordering)
            self.factor_flops[ordering] = factor_flops(pattern, rows.getIndices())
            rows.destroy()
        J.destroy()
        return min(candidates, key=self.factor_flops.get)

    def _function(self, snes, x, f):
        try:
            state = x.getArray(readonly=True)
            q = self.at(state)
            if self.fused:
                residual, values = self.assembler.residual_and_jacobian(q, self.step)
                self._cached = (state.copy(), values)
            else:
                residual = self.assembler.residual(q, self.step)
            if self.inner:
                residual = np.concatenate([residual, self.inner.residual(q, self.step)])
            f.setArray(residual)
        except Exception as error:  # handed back to solve(); the NaN residual stops SNES
            self._error = self._error or error
            f.set(np.nan)

    def at(self, state: np.ndarray) -> np.ndarray:
        """The full DOF vector of Newton's vector ``state``; mixed: its inner unknowns given to their terms."""
        n = self.assembler.n_free
        if self.inner:
            self.inner.give(state[n:])
        return self.assembler.full_state(state[:n], self.q_old)

    def _jacobian(self, snes, x, A, P):
        """Fill the COO matrix (the operator's sparse part) and, while lean, the lean preconditioner."""
        try:
            state = x.getArray(readonly=True)
            if self._cached is not None and np.array_equal(self._cached[0], state):
                values = self._cached[1]
            else:
                _, values = self.assembler.residual_and_jacobian(self.at(state), self.step)
        except Exception as error:
            self._error = self._error or error
            values = np.full(self.assembler.n_values, np.nan)
        self.set_values(self.J, values)
        if self.operator is not None:
            self.operator.linearise_at(x.getArray(readonly=True)[: self.assembler.n_free])
            A.assemble()
        if self.ring_active:
            self.ring.build(values, self.operator.q)
        elif self.lean_active and self.lean_lu is not None:
            # A failed factorisation solves to NaN: GMRES fails, and the solve falls back or the step is rejected.
            self.lean_lu_failed |= not self.lean_lu.factor(values)
        elif self.lean_active:
            self.set_values(self.P_lean, values.take(self.lean_index))

    def set_values(self, M, values: np.ndarray) -> None:
        """COO values into M, and (mixed) into its extension with the identity on the inner rows."""
        insert = self.PETSc.InsertMode.INSERT_VALUES
        M.setValuesCOO(values, addv=insert)
        M.assemble()
        if id(M) in self.extended:
            extended = self.extended[id(M)][0]
            extended.setValuesCOO(np.concatenate([values, np.ones(self.inner.size)]), addv=insert)
            extended.assemble()

    def keep_error(self, error: Exception) -> None:
        """Keep the first exception raised inside a solve for solve()'s result (the solve then stops)."""
        self._error = self._error or error

    def _krylov_monitor(self, ksp, it, rnorm):
        """Keep GMRES's first and latest residual norms of the current linear solve (relaxed_action_rtol)."""
        if it == 0:
            self.krylov_first = rnorm
        self.krylov_last = rnorm

    def relaxed_action_rtol(self) -> float:
        """The matrix-free action's accepted relative error for GMRES's next product: action_rtol times
        |r_0|/|r_k|, at most RELAX_MAX times.

        GMRES's product k may err by about eps |r_0|/|r_(k-1)| and its residual still reach eps |r_0|
        (inexact Krylov: Simoncini & Szyld 2003; van den Eshof & Sleijpen 2004): the contribution of
        product k to the iterate is scaled by about |r_(k-1)|/|r_0|.
        """
        first, last = self.krylov_first, self.krylov_last
        if not (first > 0.0 and last > 0.0):
            return self.action_rtol
        return relaxed_rtol(self.action_rtol, first / last)

    def _converged(self, snes, it, norms):
        Reason = self.PETSc.SNES.ConvergedReason
        if self._error is not None:
            return Reason.DIVERGED_FUNCTION_DOMAIN
        residual = self.f.norm(self.PETSc.NormType.INFINITY)
        self.last_residual = residual
        if not np.isfinite(residual):
            return Reason.DIVERGED_FNORM_NAN
        if residual <= self.ftol:
            return Reason.CONVERGED_FNORM_ABS
        if it > 0:
            update = snes.getSolutionUpdate().getArray(readonly=True)
            n = self.assembler.n_free
            # Mixed: the inner unknowns (in units of the reference force) must have settled to ftol as well.
            settled = not self.inner or np.abs(update[n:]).max() <= self.ftol
            if np.abs(update[:n]).max() <= self.stol_now and settled:
                return Reason.CONVERGED_SNORM_RELATIVE
        if it >= self.max_iterations:
            return Reason.DIVERGED_MAX_IT
        if it == 0:
            self.first_residual = residual
        diverged = left_newton_basin(it, residual, self.previous_residual, self.first_residual,
                                     self.divergence_factor)
        self.previous_residual = residual
        if diverged:
            return Reason.DIVERGED_DTOL  # a smaller dt is cheaper than more iterations
        return Reason.ITERATING

    def solve(self, guess: np.ndarray, step) -> tuple[np.ndarray, SolveResult]:
        """Solve R(q) = 0 from ``guess`` (full DOF vector); returns the full solution."""
        step = replace(step, force_atol=FORCE_SHARE * self.ftol * self.assembler.scene.reference_force)
        self.step, self.q_old, self._error, self._cached = step, step.q_old, None, None
        # Relative to the larger of the thread length and the distance flown: round-off grows with |x|.
        positions = step.q_old[self.assembler.scene.position_dof]
        self.stol_now = self.stol * max(1.0, np.abs(positions).max() / self.assembler.scene.reference_length)
        self.x.setArray(self.start(guess, step))
        # With the fallback a run's first step, where the threads fly apart from rest, takes the full LU
        # (the ring, where chosen, is exact there).
        self.lean_active = self.has_lean and (step.t_old > 0.0 or not self.fallback or self.ring_active)
        iterations, linear_iterations, fallback = 0, 0, False
        self.lean_lu_failed = False
        if self.ring_active:
            snes, options = self.snes_ring, self.options_ring
        else:
            snes, options = (self.snes, self.options) if self.lean_active else self.full_snes()
        while True:
            with ScopedOptions(self.PETSc, options):
                snes.solve(None, self.x)
            reason = snes.getConvergedReason()
            iterations += snes.getIterationNumber()
            linear_iterations += snes.getLinearSolveIterations()
            linear_failure = reason == self.PETSc.SNES.ConvergedReason.DIVERGED_LINEAR_SOLVE
            if self.ring_active:
                per_newton = snes.getLinearSolveIterations() / max(1, snes.getIterationNumber())
                if not linear_failure and per_newton <= self.ring_max_linear:
                    break
                # The threads have left the ring's symmetry: the lean LU from here on.
                self.leave_ring()
                if not linear_failure:
                    break
                snes, options = self.snes, self.options
                self.go_on_from_last_iterate(guess, step)
                continue
            if not (self.lean_active and self.fallback_pays and linear_failure):
                break
            # GMRES failed on the lean preconditioner: go on from the last iterate with the full one.
            self.lean_active, fallback = False, True
            snes, options = self.full_snes()
            self.go_on_from_last_iterate(guess, step)
        result = SolveResult(
            converged=reason > 0 and self._error is None,
            iterations=iterations,
            linear_iterations=linear_iterations,
            reason=reason_name(self.PETSc, reason) + (" (the substructured lean LU met a zero or non-finite "
                                                      "pivot)" if self.lean_lu_failed else ""),
            residual=float(self.last_residual),
            error=self._error,
            fallback=fallback,
        )
        if self.inner:
            self.inner.finish(self.x.getArray(readonly=True)[self.assembler.n_free:] if result.converged else None)
        q = self.assembler.full_state(self.x.getArray(readonly=True)[: self.assembler.n_free], step.q_old)
        return q, result

    def leave_ring(self) -> None:
        """Take the lean LU for the rest of the run, and free the ring's memory."""
        self.ring = None

    def state(self) -> dict:
        """What a checkpoint must carry for a resumed run to choose as this one: whether it is still on the ring."""
        return {"ring_active": self.ring_active}

    def restore(self, state: dict) -> None:
        """Take up a checkpoint's :meth:`state`; a run that had left the ring does not go back to it."""
        if self.ring_active and not state.get("ring_active", True):
            self.leave_ring()

    def go_on_from_last_iterate(self, guess: np.ndarray, step) -> None:
        """Before a solve goes on with another preconditioner: its last iterate, or the guess where not finite."""
        if not np.all(np.isfinite(self.x.getArray(readonly=True))):
            self.x.setArray(self.start(guess, step, again=True))
        self._cached = None

    def start(self, guess: np.ndarray, step, again: bool = False) -> np.ndarray:
        """Newton's first vector: the guess's displacements (and, mixed, the terms' start of their unknowns)."""
        free = self.assembler.free
        start = guess[free] - step.q_old[free]
        if self.inner:
            self.inner.release()
            start = np.concatenate([start, self.inner.start(guess, step, again)])
        return start

    def destroy(self):
        extra = [m for m in (self.snes_full, self.snes_ring, self.P_lean) if m is not None and m is not self.snes]
        extra += [extended for extended, _ in self.extended.values()]
        for obj in [self.snes, self.J, self.x, self.f, *extra] + ([self.A] if self.operator else []):
            obj.destroy()


class SolveContext:
    """PETSc python-PC context: y = P^-1 x by ``solve`` (the ring's, or the substructured lean LU's; built in
    ``_jacobian``)."""

    def __init__(self, solve):
        self.solve = solve

    def apply(self, pc, x, y):
        y.setArray(self.solve(x.getArray(readonly=True)))


class JacobianOperator:
    """PETSc python-matrix context: J du = (COO part) du + the terms' matrix-free action."""

    def __init__(self, solver: NewtonSolver):
        self.solver = solver
        self.q = None

    def linearise_at(self, displacement: np.ndarray) -> None:
        self.q = self.solver.assembler.full_state(displacement, self.solver.q_old)

    def mult(self, mat, x, y):
        self.apply(self.solver.J.mult, self.solver.assembler.jacobian_action, x, y)

    def multTranspose(self, mat, x, y):
        """J^T du, for solvers that need it (newtontr): the COO part's transpose plus the symmetric action's."""
        self.apply(self.solver.J.multTranspose, self.solver.assembler.jacobian_action_transpose, x, y)

    def apply(self, sparse_product, action, x, y):
        """y = (COO part's product) x + the matrix-free action on x, at the linearisation point."""
        s = self.solver
        sparse_product(x, y)
        y.setArray(y.getArray(readonly=True) + action(self.q, s.step, x.getArray(readonly=True),
                                                      rtol=s.relaxed_action_rtol()))


def relaxed_rtol(rtol: float, progress: float) -> float:
    """The relative error a Krylov solve accepts of its next product: rtol times progress = |r_0|/|r_(k-1)|,
    at least 1 and at most RELAX_MAX times (inexact Krylov: Simoncini & Szyld 2003; van den Eshof & Sleijpen
    2004)."""
    return rtol * min(RELAX_MAX, max(1.0, progress))


def left_newton_basin(it: int, residual: float, previous: float, first: float, factor: float) -> bool:
    """Whether Newton iteration ``it`` (residual max-norms: this, the last, the step's first) has left the basin.

    With ``factor`` > 0 (``solver.divergence_factor``): from the second
    iteration on, the residual grew more than ``factor`` times in one
    iteration while still above DIVERGENCE_FLOOR of the first.
    """
    if not factor or it < 2:
        return False
    return residual > factor * previous and residual > DIVERGENCE_FLOOR * first


def factor_flops(pattern: sp.csr_matrix, order: np.ndarray) -> float:
    """Multiply-adds of an LU factorisation without pivoting of ``pattern`` in ``order``.

    Sum over pivots k of nnz(L[:, k]) nnz(U[k, :]); the values are a diagonally
    dominant stand-in, so only the structure counts.
    """
    n = pattern.shape[0]
    permuted = pattern[order][:, order].tocsc()
    permuted.data[:] = 1e-3
    permuted = (permuted + sp.identity(n, format="csc") * (10.0 * pattern.nnz)).tocsc()
    lu = sla.splu(permuted, permc_spec="NATURAL", diag_pivot_thresh=0.0,
                  options={"SymmetricMode": True, "Equil": False})
    column_L = np.diff(lu.L.tocsc().indptr).astype(float)
    row_U = np.diff(lu.U.tocsr().indptr).astype(float)
    return float(np.dot(column_L, row_U))


def reason_name(PETSc, reason: int) -> str:
    names = {getattr(PETSc.SNES.ConvergedReason, k): k for k in dir(PETSc.SNES.ConvergedReason)
             if k.isupper()}
    return names.get(reason, str(reason))
