"""Backward-Euler time stepping with adaptive step size (paper, Eq. 8 and Sec. II B).

Each step solves R(q_new) = 0 by Newton's method; the new velocity is
(q_new - q_old)/dt (paper, Eq. 10). A step whose Newton solve fails is
rejected and retried with a smaller dt; below ``dt_min`` the run stops.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gossamer.core.errors import PluginError
from gossamer.core.force_term import StepContext


class PaperController:
    """The paper's rule (Sec. II B): dt / 10 on failure; dt x 10 after 10 good steps, at most dt_max."""

    factor = 10.0
    grow_after = 10

    def __init__(self, time_config: dict):
        self.dt_max = time_config["dt_max"]
        self.good_steps = 0

    def accepted(self, dt: float, iterations: int, linear_iterations: int = 0, t: float = 0.0) -> float:
        self.good_steps += 1
        if self.good_steps >= self.grow_after:
            self.good_steps = 0
            return min(dt * self.factor, self.dt_max)
        return min(dt, self.dt_max)

    def rejected(self, dt: float) -> float:
        self.good_steps = 0
        return dt / self.factor


class NewtonController:
    """Smooth rule: scale dt by (target / iterations)^(1/2), between 1/2 and 2; dt / 4 on failure.

    With ``target_linear_iterations`` the GMRES iterations per Newton iteration
    count too: dt scales by the smaller of the two ratios, so a Newton-Krylov
    run does not grow dt into solves whose preconditioner no longer holds.
    After ``target_linear_until`` (s, if > 0) only Newton's iterations count:
    a violent start can need the GMRES limit while its later steps do not.
    """

    def __init__(self, time_config: dict):
        self.target = time_config["target_iterations"]
        self.target_linear = time_config["target_linear_iterations"]
        self.target_linear_until = time_config["target_linear_until"]
        self.dt_max = time_config["dt_max"]

    def accepted(self, dt: float, iterations: int, linear_iterations: int = 0, t: float = 0.0) -> float:
        ratio = np.sqrt(self.target / max(iterations, 1))
        linear_counts = not self.target_linear_until or t <= self.target_linear_until
        if self.target_linear and linear_iterations and linear_counts:
            ratio = min(ratio, np.sqrt(self.target_linear * max(iterations, 1) / linear_iterations))
        return min(dt * float(np.clip(ratio, 0.5, 2.0)), self.dt_max)

    def rejected(self, dt: float) -> float:
        return dt / 4.0


CONTROLLERS = {"paper": PaperController, "newton": NewtonController}


def predicted_state(scene, q_old: np.ndarray, v_old: np.ndarray, dt: float, predictor: str) -> np.ndarray:
    """Newton's first guess for a step of ``dt`` (s); fixed DOFs keep their old values.

    - ``velocity``: q_old + dt v_old;
    - ``previous``: q_old;
    - ``edge_lengths``: q_old + dt v_old with every edge put back to its old
      length along its predicted direction, node by node from the spider
      out. A straight-line guess stretches each edge that turns by an angle
      a by a factor 1/cos(a); rebuilt, a whipping tip starts Newton with its
      old axial force instead of a spurious one.
    """
    guess = q_old.copy() if predictor == "previous" else q_old + dt * v_old
    if predictor == "edge_lengths":
        n_t, n_per = scene.n_threads, scene.nodes_per_thread
        x_old, x_new = scene.positions(q_old), scene.positions(guess)
        tail, head = scene.edge_nodes[:, 0], scene.edge_nodes[:, 1]
        edge = x_new[head] - x_new[tail]
        old_length = np.linalg.norm(x_old[head] - x_old[tail], axis=1)
        edge *= (old_length / np.linalg.norm(edge, axis=1))[:, None]
        along = np.cumsum(edge.reshape(n_t, n_per, 3), axis=1).reshape(-1, 3)
        x_new[1:] = x_new[0] + along  # nodes 1.. in thread order, each thread from the spider (node 0)
    guess[scene.fixed] = q_old[scene.fixed]
    return guess


@dataclass
class StepRecord:
    """One attempted step."""

    t: float
    dt: float
    accepted: bool
    iterations: int
    linear_iterations: int
    reason: str
    residual: float
    fallback: bool = False  # the solve finished on the full preconditioner


class Integrator:
    """State (t, q, v) advanced by backward Euler with an adaptive controller."""

    def __init__(self, scene, assembler, solver, terms, time_config: dict, predictor: str):
        self.scene, self.assembler, self.solver, self.terms = scene, assembler, solver, list(terms)
        self.controller = CONTROLLERS[time_config["controller"]](time_config)
        self.dt_min = time_config["dt_min"]
        self.dt_max = time_config["dt_max"]
        self.predictor = predictor
        self.t = 0.0
        self.q = scene.q0.copy()
        self.v = np.zeros(scene.ndof)
        self.dt = time_config["dt_initial"]

    def context(self, dt: float) -> StepContext:
        return StepContext(t_old=self.t, dt=dt, q_old=self.q, v_old=self.v)

    def attempt(self, dt: float) -> tuple[np.ndarray, StepRecord, StepContext]:
        """One Newton solve of a step of size ``dt`` from the current state."""
        step = self.context(dt)
        guess = predicted_state(self.scene, self.q, self.v, dt, self.predictor)
        q_new, result = self.solver.solve(guess, step)
        record = StepRecord(self.t + dt, dt, result.converged, result.iterations,
                            result.linear_iterations, result.reason, result.residual, result.fallback)
        self.last_error = result.error
        return q_new, record, step

    def advance(self, dt_limit: float) -> tuple[StepRecord, list[StepRecord]]:
        """Take one accepted step no longer than ``dt_limit``; returns it and the rejected tries.

        Raises StepFailure when dt falls below ``dt_min``.
        """
        rejected = []
        while True:
            dt = min(self.dt, dt_limit)
            q_new, record, step = self.attempt(dt)
            if record.accepted:
                break
            if isinstance(self.last_error, PluginError):
                raise self.last_error  # a broken contract does not heal with a smaller dt
            rejected.append(record)
            self.dt = self.controller.rejected(dt)
            if self.dt < self.dt_min:
                raise StepFailure(self.t, dt, record, self.last_error)
        for term in self.terms:
            term.accept_step(q_new, step)
        self.v = (q_new - self.q) / dt
        self.q = q_new
        self.t = record.t
        # A step clipped by dt_limit (output time, t_end) does not set the next dt.
        self.dt = self.controller.accepted(max(self.dt, dt), record.iterations, record.linear_iterations, self.t)
        return record, rejected


class StepFailure(Exception):
    """No step above dt_min converged."""

    def __init__(self, t, dt, record, cause=None):
        self.t, self.dt, self.record, self.cause = t, dt, record, cause
        detail = f"; cause: {cause}" if cause else ""
        super().__init__(
            f"no convergence at t={t:.6g} s even with dt={dt:.3g} s (below dt_min): Newton stopped with "
            f"{record.reason} after {record.iterations} iterations, scaled residual {record.residual:.3g}"
            f"{detail}. Fix: lower time.dt_min or time.dt_initial, or raise solver.max_iterations")
