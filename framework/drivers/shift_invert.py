"""The stability check's shift-invert operator (K + s C)^-1 C about a terminal state (docs/terminal.md).

K = -dF/dq and C = -dF/dv on the position rows, s the probe's shift (1/s). The assembled parts come as
sparse matrices; a matrix-free term's action belongs to K, or, where it depends on dt (``action_damps``,
a drag's), splits as A(dt) = C_a/dt + K_a: K_a + s C_a is the action at dt = 1/s and s C_a the change
from 1/s to 1/(2s). Where a term writes its action with unknowns of its own (``ActionSystem``), they join
the iteration (:mod:`gossamer.solve.augmented`); the others' actions sit inside GMRES's products.
"""

from __future__ import annotations

import numpy as np

from gossamer.core.errors import RunFailure
from gossamer.solve.augmented import AugmentedSolve
from gossamer.solve.newton import relaxed_rtol

# The relative error the stability check's GMRES accepts of a matrix-free Jacobian action.
ACTION_RTOL = 1e-10
# Below this the action's round-off, amplified by the near-neutral modes, stalls GMRES on the shifted Jacobian.
SHIFTED_RTOL = 1e-8


def shift_invert(asm, q, context, s: float, C, K, pos):
    """(operator, its size): (K + s C)^-1 C about q, ``context(dt)`` the steps at fixed velocity.

    By the LU of K + s C where everything is assembled; GMRES preconditioned by it otherwise, to
    SHIFTED_RTOL. With inner unknowns the operator acts on (positions, unknowns), its eigenvalues those
    of the positions' pencil.
    """
    from scipy.sparse.linalg import LinearOperator, splu

    n = pos.size
    shifted = (K + s * C).tocsc()
    lu = splu(shifted)
    if not asm.matrix_free:
        return LinearOperator((n, n), matvec=lambda x: lu.solve(C @ x), dtype=float), n
    shifted_step = context(1.0 / s if asm.action_damps else 1.0)
    systems = asm.action_systems(q, shifted_step)
    if any(system is not None for _, system in systems):
        at_shift = AugmentedSolve(asm, q, shifted_step, systems, lambda x: shifted @ x, lu.solve, pos,
                                  action_rtol=ACTION_RTOL)
        return augmented(at_shift, context(0.5 / s), s, C), at_shift.size
    return nested(asm, q, context, s, shifted, C, lu, pos), n


def nested(asm, q, context, s, shifted, C, lu, pos):
    """(K + s C)^-1 C with the actions inside GMRES's products, each to ACTION_RTOL relaxed as GMRES's
    residual falls (inexact Krylov: newton.relaxed_rtol)."""
    from scipy.sparse.linalg import LinearOperator, gmres

    n = pos.size
    progress = [1.0]   # |r_0|/|r_k| of the running GMRES solve

    def action(x, dt):
        du = np.zeros(asm.n_free)
        du[pos] = x
        return asm.jacobian_action(q, context(dt), du, rtol=relaxed_rtol(ACTION_RTOL, progress[0]))[pos]

    damping = C
    if asm.action_damps:
        def shifted_times(x):
            return shifted @ x + action(x, 1.0 / s)

        def damping_times(x):
            return C @ x + (action(x, 0.5 / s) - action(x, 1.0 / s)) / s

        damping = LinearOperator((n, n), matvec=damping_times, dtype=float)
    else:
        def shifted_times(x):
            return shifted @ x + action(x, 1.0)

    full = LinearOperator((n, n), matvec=shifted_times, dtype=float)
    preconditioner = LinearOperator((n, n), matvec=lu.solve, dtype=float)

    def inverse(b):
        progress[0] = 1.0
        y, info = gmres(full, b, rtol=SHIFTED_RTOL, atol=0.0, restart=100, maxiter=20, M=preconditioner,
                        callback=lambda r: progress.__setitem__(0, 1.0 / max(r, 1e-300)), callback_type="pr_norm")
        progress[0] = 1.0
        if info != 0:
            reached(np.linalg.norm(b - full @ y) / max(np.linalg.norm(b), np.finfo(float).tiny))
        return y

    return LinearOperator((n, n), matvec=lambda x: inverse(damping @ x), dtype=float)


def augmented(at_shift: AugmentedSolve, half_step, s: float, C):
    """(K + s C)^-1 C on the displacements and the terms' inner unknowns together.

    The pencil keeps the inner unknowns z: K + lambda C becomes the augmented J(dt) at 1/dt = lambda,
    whose damping part (J(1/(2s)) - J(1/s))/s needs no inner solve; eliminating z gives back the pencil
    of the positions alone, so the eigenvalues are the same. One GMRES solve on the augmented J(1/s) per
    product (``at_shift``, to SHIFTED_RTOL).
    """
    from scipy.sparse.linalg import LinearOperator

    asm, n = at_shift.assembler, at_shift.rows.size
    if asm.action_damps:
        at_half = AugmentedSolve(asm, at_shift.q, half_step, asm.action_systems(at_shift.q, half_step),
                                 None, None, at_shift.rows, action_rtol=ACTION_RTOL)

        def damping(u):
            return at_shift.change(at_half, u, lambda x: s * (C @ x)) / s
    else:
        def damping(u):
            return np.concatenate([C @ u[:n], np.zeros(u.size - n)])

    def times(u):
        y, miss = at_shift.solve(damping(u), rtol=SHIFTED_RTOL, restart=100, maxiter=20)
        reached(miss)
        return y

    return LinearOperator((at_shift.size,) * 2, matvec=times, dtype=float)


def reached(miss: float) -> None:
    """Refuse a stability check whose GMRES on the shifted Jacobian stalled above 1e-6 (relative)."""
    if miss > 1e-6:
        raise RunFailure(f"stability check: GMRES on the shifted Jacobian reached only {miss:.2g} (relative) in "
                         f"2000 iterations. Fix: set terminal.stability = false, or [plugins.coulomb] jacobian = "
                         f"\"exact\" for this size")
