"""When a free pseudo-time march of the terminal solve has stopped making progress (docs/terminal.md)."""

from __future__ import annotations

import math

# A free march (no escape under way) whose velocity mismatch and steady residual have both not fallen to this
# share of their least values at the last progress over terminal.stall_steps accepted steps has stalled, if
# those steps span at least STALL_TIMES relaxation times l_t/|V| of pseudo-time (a march of small steps has had
# no time to).
STALL_SHARE = 0.5
STALL_TIMES = 20.0


class Stall:
    """Whether a free pseudo-time march has stopped making progress (:meth:`TerminalSolver.solve`).

    Progress is the velocity mismatch or the steady residual falling to STALL_SHARE of its least value up
    to the last progress (so a swing of both about a level, out of phase, is none); ``steps`` accepted
    steps without it (0: never), spanning at least STALL_TIMES relaxation times, is a stall. A march that
    converges moves one of them by that much within a few steps once dt is large (docs/terminal.md); one
    that neither converges nor can take larger steps holds both at a level, or swings them about one: the
    network keeps moving.
    """

    def __init__(self, steps: int):
        self.steps = steps
        self.mismatch = self.residual = math.inf  # their least values at the last progress
        self.least = (math.inf, math.inf)          # and so far
        self.window: list[tuple[float, ...]] = []  # (pseudo-time, dt, v_z, mismatch, residual) since then

    def stalled(self, t: float, dt: float, vz: float, mismatch: float, residual: float, relax: float) -> bool:
        """Whether the accepted step just taken (ending at pseudo-time t, of dt; s) completes a stall; relax is
        the network's relaxation time l_t/|V| (s)."""
        self.least = (min(self.least[0], mismatch), min(self.least[1], residual))
        if mismatch <= STALL_SHARE * self.mismatch or residual <= STALL_SHARE * self.residual:
            (self.mismatch, self.residual), self.window = self.least, []
            return False
        self.window.append((t, dt, vz, mismatch, residual))
        span = t - self.window[0][0] + self.window[0][1]
        return 0 < self.steps <= len(self.window) and span >= STALL_TIMES * relax

    def ranges(self) -> dict:
        """[least, largest] over the window: pseudo_time and dt (s), v_z (m/s), velocity_mismatch, steady_residual."""
        names = ("pseudo_time", "dt", "v_z", "velocity_mismatch", "steady_residual")
        return {name: [min(column), max(column)] for name, column in zip(names, zip(*self.window))}

    def message(self) -> str:
        w = self.ranges()
        t, dt, vz, mismatch, residual = (w[name] for name in w)
        return (f"terminal solve stalled: over the last {len(self.window)} pseudo-time steps (pseudo-time "
                f"{t[0]:.4g} to {t[1]:.4g} s, dt {dt[0]:.3g} to {dt[1]:.3g} s) v_z stayed between {vz[0]:.6g} "
                f"and {vz[1]:.6g} m/s, the velocity mismatch between {mismatch[0]:.3g} and {mismatch[1]:.3g} "
                f"and the steady residual between {residual[0]:.3g} and {residual[1]:.3g}, neither falling to "
                f"{STALL_SHARE:g} of {self.mismatch:.3g} and {self.residual:.3g}: the network keeps moving and "
                f"may have no stable terminal state. "
                f"Fix: start the solve from a march from rest (terminal.start = \"march\"), run it in time "
                f"(time.mode = \"march\") to see the motion, or raise terminal.stall_steps (0: no early stop)")
