"""Checks of force terms, public for plugin authors.

    from gossamer.testing import check_term
    check_term(MyTerm, case_dict)          # raises AssertionError with a report

For each stencil block, the term's local Jacobian applied to a random
direction d (or, for blocks applied matrix-free, its ``jacobian_action``) is compared with the central difference
(F(q + h d) - F(q - h d)) / 2h (error O(h^2)), and the Taylor remainder
|F(q + h d) - F(q) - h J d| must fall like h^2 (like h with a wrong Jacobian).
Terms with internal state (reference frames) are first committed at q, so the
check sees the state a Newton iteration at q would see. Before any of that
the term's contract is checked as the assembler checks it (stencils inside
the DOFs, shapes of F and J, finite values), with the assembler's messages.

Building blocks, for closed-form tests of a term:

- ``scene_for(case_dict)``: the scene of a case (with its field model);
- ``random_state(scene, kind, seed)``: a DOF vector, 'straight', 'bent' or 'twisted';
- ``step_context(scene, q)``: a step with a nearby old state and a random old velocity;
- ``term_force(term, q, step)``: a term's force as a full DOF vector;
- ``fd_check`` and ``taylor_check``: the two halves of ``check_term`` at one state;
- ``action_system_error(term, q, step)``: a term's ``action_system`` against its ``jacobian_action``;
- ``jacobian_report(term, q, step)``: the dense Jacobian against finite
  differences, naming the worst entries (``x3.z``, ``theta5``) for debugging.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gossamer.core.case import Case, case_from_dict
from gossamer.core.force_term import ForceTerm, StepContext, matrix_free


def perturbed_states(scene, kind: str, seed: int = 0) -> np.ndarray:
    """A DOF vector of the scene: 'straight' (start state), 'bent' or 'twisted'."""
    rng = np.random.default_rng(seed)
    q = scene.q0.copy()
    if kind == "straight":
        return q
    x = scene.positions(q)
    dl = scene.reference_length / scene.nodes_per_thread
    s = np.zeros(scene.n_nodes)
    s[1:] = ((np.arange(scene.n_edges) % scene.nodes_per_thread) + 1) / scene.nodes_per_thread
    thread = np.maximum(scene.node_thread, 0)
    phase = rng.uniform(0, 2 * np.pi, scene.n_threads)[thread]
    amplitude = 0.15 * scene.reference_length
    x[:, 0] += amplitude * np.sin(np.pi * s) * np.cos(phase) * s
    x[:, 1] += amplitude * np.sin(2 * np.pi * s) * np.sin(phase) * s
    x += 0.05 * dl * rng.standard_normal(x.shape) * (s[:, None] > 0)
    if kind == "twisted":
        scene.thetas(q)[:] = rng.uniform(-0.6, 0.6, scene.n_edges)
    elif kind != "bent":
        raise ValueError(f"unknown state kind '{kind}'")
    return q


def random_state(scene, kind: str = "bent", seed: int = 0) -> np.ndarray:
    """A DOF vector of ``scene``: 'straight' (the start state), 'bent' or 'twisted'.

    Bent: every thread displaced sideways by up to 0.15 l_t in a random plane,
    plus noise of 5 % of an edge on each thread node (the spider stays put).
    Twisted: bent, and twist angles uniform in [-0.6, 0.6] rad. Same seed,
    same state. (Also available under its first name, ``perturbed_states``.)
    """
    return perturbed_states(scene, kind, seed)


def scene_for(case: dict | Case | None = None, manager=None):
    """The :class:`~gossamer.Scene` of a case (a dict as in a case file, or a Case), field model included.

    ``manager`` is a plugin manager (default: the installed plugins); it
    supplies the field models that ``[field] model`` may name.
    """
    from gossamer.core.registry import build_registry, plugin_manager
    from gossamer.core.scene import build_scene
    from gossamer.drivers.simulation import build_field

    case = case if isinstance(case, Case) else case_from_dict(case or {})
    registry = build_registry(manager or plugin_manager())
    return build_scene(case, build_field(case, registry))


def term_force(term: ForceTerm, q, step, jacobian: bool = False):
    """A term's force summed over its blocks as a full DOF vector (ndof,).

    With ``jacobian`` also its dense Jacobian dF/dq (ndof, ndof), for small scenes.
    """
    ndof = term.scene.ndof
    force = np.zeros(ndof)
    jac = np.zeros((ndof, ndof)) if jacobian else None
    results = term.evaluate(q, step, jacobian=jacobian and term.has_jacobian)
    for idx, (F, J) in zip(term.stencils(), results):
        idx = np.asarray(idx, dtype=np.int64)
        force += np.bincount(idx.ravel(), weights=np.ravel(F), minlength=ndof)
        if jacobian and J is not None:
            w = idx.shape[1]
            np.add.at(jac, (np.repeat(idx, w, axis=1).ravel(), np.tile(idx, (1, w)).ravel()), np.ravel(J))
    return (force, jac) if jacobian else force


def step_context(scene, q, dt=1e-3, seed=1) -> StepContext:
    """A step from a slightly different old state with a random old velocity."""
    rng = np.random.default_rng(seed)
    dl = scene.reference_length / scene.nodes_per_thread
    q_old = q - 0.01 * dl * rng.standard_normal(q.size)
    v_old = 0.01 * dl / dt * rng.standard_normal(q.size)
    return StepContext(t_old=0.0, dt=dt, q_old=q_old, v_old=v_old)


@dataclass
class BlockReport:
    """One stencil block's Jacobian check along one random direction d.

    ``term``, ``block``: the term's name and the block's index in ``stencils()``;
    ``fd_error``: the norm of ``J d - (F(q + h d) - F(q - h d))/(2h)`` over ``scale`` (relative); where
    ``scale`` is zero (the true derivative along d vanishes), the norm of ``J d`` over the norm of F times
    the norm of d over an edge length, so that a Jacobian declared for a force that does not change fails too;
    ``taylor_rate``: slope of the log of the norm of ``F(q + s d) - F(q) - s J d`` against log s
    (2 for an exact Jacobian, 1 for a wrong one; inf where the remainder is round-off, a force linear in q);
    ``scale``: the norm of the finite-difference directional derivative (N per unit of d).
    """

    term: str
    block: int
    fd_error: float
    taylor_rate: float
    scale: float


def length_scale(scene) -> float:
    """The length (m) the random directions are scaled by: an edge of the threads."""
    return scene.reference_length / scene.nodes_per_thread


def direction(scene, rng) -> np.ndarray:
    d = rng.standard_normal(scene.ndof)
    d[scene.position_dof] *= length_scale(scene)
    d[~scene.position_dof] *= 0.1
    d[scene.fixed] = 0.0
    return d


EPS = np.finfo(float).eps
# A term's action_system against its jacobian_action: both solve one linear system, each to about 1e-12.
SYSTEM_RTOL = 1e-8


def check_contract(term: ForceTerm, q, step) -> None:
    """Refuse a term as a run would: stencils outside the DOFs, wrong shapes, NaN or Inf.

    Raises the assembler's own :class:`~gossamer.PluginError` (stencils, shapes)
    or :class:`~gossamer.RunFailure` (non-finite values), which name the term and the fix.
    """
    from gossamer.solve.assembler import Assembler

    assembler = Assembler(term.scene, [term])          # checks the stencils
    for _, force, jac in assembler.evaluate_terms(q, step, jacobian=True):    # checks the shapes
        if not (np.all(np.isfinite(force)) and (jac is None or np.all(np.isfinite(jac)))):
            assembler.raise_non_finite(q, step)


def check_blocks(term: ForceTerm, q, step, seed=2, h=1e-6, steps=(1e-3, 5e-4, 2.5e-4, 1.25e-4), frames="adapted"):
    """One BlockReport per stencil block of ``term`` at state ``q``.

    ``frames``: "adapted" commits the term's state (the rod's reference frames) at q itself;
    "carried" commits it at ``step.q_old``, the state a Newton iterate of the step sees.
    """
    term.accept_step(q if frames == "adapted" else step.q_old, step)
    check_contract(term, q, step)
    rng = np.random.default_rng(seed)
    d = direction(term.scene, rng)
    stencils = term.stencils()
    base = term.evaluate(q, step, jacobian=True)
    plus = term.evaluate(q + h * d, step, jacobian=False)
    minus = term.evaluate(q - h * d, step, jacobian=False)
    shifted = [term.evaluate(q + s * d, step, jacobian=False) for s in steps]
    actions = term.jacobian_action(q, step, d) if matrix_free(term) else [None] * len(stencils)
    reports = []
    for b, idx in enumerate(stencils):
        F, J = base[b]
        if J is not None:
            Jd = np.einsum("nij,nj->ni", J, d[idx])
        elif actions[b] is not None:       # applied matrix-free
            Jd = np.asarray(actions[b])
        else:
            Jd = np.zeros(idx.shape)
        fd = (plus[b][0] - minus[b][0]) / (2 * h)
        scale = float(np.linalg.norm(fd))
        # Round-off in F(q +- h d) limits the central difference to ~eps |F| / h.
        roundoff = 10 * EPS * (np.linalg.norm(plus[b][0]) + np.linalg.norm(minus[b][0])) / (2 * h)
        mismatch = max(float(np.linalg.norm(Jd - fd)) - roundoff, 0.0)
        if scale > 0:
            error = mismatch / scale
        else:
            # A block whose derivative is zero (a constant force, a force along d's null space): J d must be
            # zero too, against what a derivative of the force's own size per length scale would give.
            own = float(np.linalg.norm(F)) * float(np.linalg.norm(d[idx])) / length_scale(term.scene)
            error = 0.0 if mismatch == 0.0 else (mismatch / own if own > 0 else np.inf)
        remainders = [np.linalg.norm(shifted[k][b][0] - F - s * Jd) for k, s in enumerate(steps)]
        floors = [100 * EPS * (np.linalg.norm(F) + np.linalg.norm(shifted[k][b][0])) for k in range(len(steps))]
        rate = taylor_rate(steps, remainders, floors)
        reports.append(BlockReport(term.name, b, error, rate, scale))
    return reports


def action_system_error(term: ForceTerm, q, step, seed: int = 3) -> float:
    """How far a term's ``action_system`` is from its ``jacobian_action`` at one state (0 without a system).

    z is solved from the system's constraint by GMRES preconditioned by its own ``precondition``, to 1e-12;
    returns the largest relative difference, over the blocks, of action(d, z) and jacobian_action(d).
    """
    from scipy.sparse.linalg import LinearOperator, gmres

    system = term.action_system(q, step) if matrix_free(term) else None
    if system is None:
        return 0.0
    d = direction(term.scene, np.random.default_rng(seed))
    zero = np.zeros(system.size)
    A = LinearOperator((system.size,) * 2, matvec=lambda z: system.constraint(np.zeros_like(d), z), dtype=float)
    M = LinearOperator((system.size,) * 2, matvec=system.precondition, dtype=float)
    z, info = gmres(A, -system.constraint(d, zero), rtol=1e-12, atol=0.0, restart=200, maxiter=5, M=M)
    if info != 0:
        return np.inf
    worst = 0.0
    for mine, theirs in zip(system.action(d, z), term.jacobian_action(q, step, d)):
        if theirs is None:
            if mine is not None:
                return np.inf
            continue
        scale = float(np.linalg.norm(theirs)) or 1.0
        worst = max(worst, float(np.linalg.norm(np.asarray(mine) - theirs)) / scale)
    return worst


def taylor_rate(steps, remainders, floors=None) -> float:
    """Slope of log(remainder) against log(step), over the steps above round-off."""
    r = np.asarray(remainders, dtype=float)
    keep = r > (np.asarray(floors) if floors is not None else 0.0)
    if keep.sum() < 2:
        return np.inf  # linear in q: the remainder is round-off only
    return float(np.polyfit(np.log(np.asarray(steps)[keep]), np.log(r[keep]), 1)[0])


def check_term(term_or_class, case: dict | Case | None = None, states=("straight", "bent", "twisted"),
               fd_rtol: float = 1e-5, min_rate: float = 1.8, config: dict | None = None, manager=None):
    """Check a term's Jacobian against finite differences on several states; raise on failure.

    ``term_or_class`` is a ForceTerm class (built on the case's scene with
    ``config``, its ``[plugins.<name>]`` options) or a factory ``scene -> term``.
    On each of ``states`` (see :func:`random_state`) the contract is checked
    first (:func:`check_contract`: PluginError / RunFailure naming the term),
    then every block must pass the finite-difference check (``fd_rtol``) and
    the Taylor check (``min_rate``), and a term's ``action_system``, where it
    has one, must give its ``jacobian_action`` (:func:`action_system_error`,
    to SYSTEM_RTOL); an AssertionError lists the failures. Returns the
    (state, BlockReport) pairs.
    """
    scene = scene_for(case, manager=manager)
    reports, system_errors = [], []
    for k, kind in enumerate(states):
        term = (term_or_class(scene, config or {}) if isinstance(term_or_class, type)
                else term_or_class(scene))
        q = perturbed_states(scene, kind, seed=k)
        step = step_context(scene, q)
        for report in check_blocks(term, q, step, seed=10 + k):
            reports.append((kind, report))
        system_errors.append((kind, action_system_error(term, q, step, seed=20 + k)))
    failures = [f"{kind}: block {r.block} FD error {r.fd_error:.2e} (limit {fd_rtol:g}), "
                f"Taylor rate {r.taylor_rate:.2f} (limit {min_rate})"
                for kind, r in reports
                if r.fd_error > fd_rtol or r.taylor_rate < min_rate]
    failures += [f"{kind}: its action_system differs from its jacobian_action by {error:.2e} (limit "
                 f"{SYSTEM_RTOL:g})" for kind, error in system_errors if error > SYSTEM_RTOL]
    if failures:
        name = reports[0][1].term if reports else "?"
        raise AssertionError(f"force term '{name}' fails the Jacobian check:\n  " + "\n  ".join(failures))
    return reports


def _failures(reports, fd_rtol=None, min_rate=None):
    out = []
    for r in reports:
        if fd_rtol is not None and r.fd_error > fd_rtol:
            out.append(f"block {r.block}: FD error {r.fd_error:.2e} (limit {fd_rtol:g})")
        if min_rate is not None and r.taylor_rate < min_rate:
            out.append(f"block {r.block}: Taylor rate {r.taylor_rate:.2f} (limit {min_rate})")
    return out


def fd_check(term: ForceTerm, q, step, rtol: float = 1e-5, seed: int = 2, h: float = 1e-6):
    """Finite-difference Jacobian check of ``term`` at one state; raise AssertionError on failure.

    Per block, |J d - (F(q + h d) - F(q - h d))/2h| / |(F(q + h d) - F(q - h d))/2h|
    must be below ``rtol`` (round-off of the difference, ~eps |F|/h, is
    discounted). Returns the BlockReports.
    """
    reports = check_blocks(term, q, step, seed=seed, h=h)
    failures = _failures(reports, fd_rtol=rtol)
    if failures:
        raise AssertionError(f"force term '{term.name}' fails the finite-difference check:\n  "
                             + "\n  ".join(failures))
    return reports


def taylor_check(term: ForceTerm, q, step, min_rate: float = 1.8, seed: int = 2,
                 steps=(1e-3, 5e-4, 2.5e-4, 1.25e-4)):
    """Taylor-remainder check of ``term`` at one state; raise AssertionError on failure.

    The remainder |F(q + s d) - F(q) - s J d| over the ``steps`` s (times an
    edge length in positions, 0.1 rad in twists) must fall with slope
    >= ``min_rate`` in log-log: 2 for an exact Jacobian, 1 for a wrong one.
    A remainder at round-off level (a force linear in q) counts as passed.
    Returns the BlockReports.
    """
    reports = check_blocks(term, q, step, seed=seed, steps=steps)
    failures = _failures(reports, min_rate=min_rate)
    if failures:
        raise AssertionError(f"force term '{term.name}' fails the Taylor check:\n  " + "\n  ".join(failures))
    return reports


def dof_name(scene, dof: int) -> str:
    """A readable name of a DOF: 'x0.z' (node 0, the spider), 'x7.y', 'theta3' (edge 3)."""
    if dof < 3 * scene.n_nodes:
        return f"x{dof // 3}.{'xyz'[dof % 3]}"
    return f"theta{dof - 3 * scene.n_nodes}"


def jacobian_report(term: ForceTerm, q, step, h: float = 1e-6, worst: int = 5) -> str:
    """The term's dense Jacobian against central differences DOF by DOF, worst entries first.

    For debugging a Jacobian that ``check_term`` refuses, on a small scene
    (2 ndof evaluations). Each line names the entry as dF[row]/d[column],
    e.g. ``dF[x3.z]/d[x4.x]: analytic 1.2e-06, finite difference 1.5e-06``.
    """
    term.accept_step(q, step)
    _, jac = term_force(term, q, step, jacobian=True)
    scene = term.scene
    scale = np.where(scene.position_dof, scene.reference_length / scene.nodes_per_thread, 0.1)
    fd = np.zeros_like(jac)
    for j in np.flatnonzero(~scene.fixed):
        dq = np.zeros(scene.ndof)
        dq[j] = h * scale[j]
        fd[:, j] = (term_force(term, q + dq, step) - term_force(term, q - dq, step)) / (2 * dq[j])
    error = np.abs(jac - fd)
    error[:, scene.fixed] = 0.0
    norm = max(float(np.abs(fd).max()), np.finfo(float).tiny)
    order = np.argsort(error, axis=None)[::-1][:worst]
    lines = [f"force term '{term.name}': largest |J - J_fd| = {error.max():.3e} "
             f"({error.max() / norm:.2e} of max |J_fd|)"]
    for flat in order:
        i, j = np.unravel_index(flat, error.shape)
        if error[i, j] == 0.0:
            break
        lines.append(f"  dF[{dof_name(scene, i)}]/d[{dof_name(scene, j)}]: analytic {jac[i, j]:.6e}, "
                     f"finite difference {fd[i, j]:.6e}")
    return "\n".join(lines)
