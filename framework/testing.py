"""Finite-difference checks of force terms, public for plugin authors.

    from gossamer.testing import check_term
    check_term(MyTerm, case_dict)          # raises AssertionError with a report

For each stencil block, the term's local Jacobian applied to a random
direction d is compared with the central difference
(F(q + h d) - F(q - h d)) / 2h (error O(h^2)), and the Taylor remainder
|F(q + h d) - F(q) - h J d| must fall like h^2 (like h with a wrong Jacobian).
Terms with internal state (reference frames) are first committed at q, so the
check sees the state a Newton iteration at q would see.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .case import case_from_dict
from .force_term import ForceTerm, StepContext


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


def step_context(scene, q, dt=1e-3, seed=1) -> StepContext:
    """A step from a slightly different old state with a random old velocity."""
    rng = np.random.default_rng(seed)
    dl = scene.reference_length / scene.nodes_per_thread
    q_old = q - 0.01 * dl * rng.standard_normal(q.size)
    v_old = 0.01 * dl / dt * rng.standard_normal(q.size)
    return StepContext(t_old=0.0, dt=dt, q_old=q_old, v_old=v_old)


@dataclass
class BlockReport:
    term: str
    block: int
    fd_error: float        # relative error of J d against the central difference
    taylor_rate: float     # slope of log |F(q+hd) - F(q) - h J d| against log h
    scale: float           # norm of the directional derivative


def direction(scene, rng) -> np.ndarray:
    d = rng.standard_normal(scene.ndof)
    d[scene.position_dof] *= scene.reference_length / scene.nodes_per_thread
    d[~scene.position_dof] *= 0.1
    d[scene.fixed] = 0.0
    return d


EPS = np.finfo(float).eps


def check_blocks(term: ForceTerm, q, step, seed=2, h=1e-6, steps=(1e-3, 5e-4, 2.5e-4, 1.25e-4)):
    """One BlockReport per stencil block of ``term`` at state ``q``."""
    term.accept_step(q, step)
    term.begin_step(step.q_old, step)
    rng = np.random.default_rng(seed)
    d = direction(term.scene, rng)
    stencils = term.stencils()
    base = term.evaluate(q, step, jacobian=True)
    plus = term.evaluate(q + h * d, step, jacobian=False)
    minus = term.evaluate(q - h * d, step, jacobian=False)
    shifted = [term.evaluate(q + s * d, step, jacobian=False) for s in steps]
    reports = []
    for b, idx in enumerate(stencils):
        F, J = base[b]
        if J is None:
            J = np.zeros(idx.shape + (idx.shape[1],))
        dloc = d[idx]
        Jd = np.einsum("nij,nj->ni", J, dloc)
        fd = (plus[b][0] - minus[b][0]) / (2 * h)
        scale = float(np.linalg.norm(fd))
        # Round-off in F(q +- h d) limits the central difference to ~eps |F| / h.
        roundoff = 10 * EPS * (np.linalg.norm(plus[b][0]) + np.linalg.norm(minus[b][0])) / (2 * h)
        mismatch = max(float(np.linalg.norm(Jd - fd)) - roundoff, 0.0)
        error = mismatch / scale if scale > 0 else float(np.linalg.norm(Jd))
        remainders = [np.linalg.norm(shifted[k][b][0] - F - s * Jd) for k, s in enumerate(steps)]
        floors = [100 * EPS * (np.linalg.norm(F) + np.linalg.norm(shifted[k][b][0])) for k in range(len(steps))]
        rate = taylor_rate(steps, remainders, floors)
        reports.append(BlockReport(term.name, b, error, rate, scale))
    return reports


def taylor_rate(steps, remainders, floors=None) -> float:
    """Slope of log(remainder) against log(step), over the steps above round-off."""
    r = np.asarray(remainders, dtype=float)
    keep = r > (np.asarray(floors) if floors is not None else 0.0)
    if keep.sum() < 2:
        return np.inf  # linear in q: the remainder is round-off only
    return float(np.polyfit(np.log(np.asarray(steps)[keep]), np.log(r[keep]), 1)[0])


def check_term(term_or_class, case: dict | None = None, states=("straight", "bent", "twisted"),
               fd_rtol: float = 1e-5, min_rate: float = 1.8, config: dict | None = None, manager=None):
    """Check a term's Jacobian against finite differences on several states; raise on failure.

    ``term_or_class`` is a ForceTerm class (built on the case's scene with
    ``config``) or a factory ``scene -> term``. Returns the reports.
    """
    from .plugins import build_registry, plugin_manager
    from .scene import build_scene
    from .simulation import build_field

    case = case_from_dict(case or {})
    registry = build_registry(manager or plugin_manager())
    scene = build_scene(case, build_field(case, registry))
    reports = []
    for k, kind in enumerate(states):
        term = (term_or_class(scene, config or {}) if isinstance(term_or_class, type)
                else term_or_class(scene))
        q = perturbed_states(scene, kind, seed=k)
        step = step_context(scene, q)
        for report in check_blocks(term, q, step, seed=10 + k):
            reports.append((kind, report))
    failures = [f"{kind}: block {r.block} FD error {r.fd_error:.2e} (limit {fd_rtol:g}), "
                f"Taylor rate {r.taylor_rate:.2f} (limit {min_rate})"
                for kind, r in reports
                if r.scale > 0 and (r.fd_error > fd_rtol or r.taylor_rate < min_rate)]
    if failures:
        name = reports[0][1].term if reports else "?"
        raise AssertionError(f"force term '{name}' fails the Jacobian check:\n  " + "\n  ".join(failures))
    return reports
