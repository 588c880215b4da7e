"""What a terminal solve records: its result (summary.json's ``terminal`` table) and terminal.csv (docs/terminal.md)."""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path


@dataclass
class TerminalResult:
    """What the pseudo-transient solve did and where it stopped."""

    converged: bool = False
    message: str = ""
    steps: int = 0                    # accepted pseudo-time steps
    rejected_steps: int = 0
    newton_iterations: int = 0        # accepted and rejected steps
    linear_iterations: int = 0
    preconditioner_fallbacks: int = 0  # solves finished on the full preconditioner
    pseudo_time: float = 0.0          # s, sum of the accepted dt
    dt_min_used: float = math.inf     # s
    dt_max_used: float = 0.0          # s
    largest_rejected_dt: float = 0.0  # s
    last_residual: float = math.nan   # Newton's scaled residual of the last accepted step
    velocity_mismatch: float = math.inf   # max_i |v_i - V| / s
    velocity_change: float = math.inf     # |V_k - V_{k-1}| / s
    steady_residual: float = math.inf     # |F(q, v = V)|_inf / F_ref
    growth_rate: float | None = None      # 1/s, largest among the slow modes checked (0: stable)
    stable: bool | None = None
    escapes: int = 0                      # unstable states left along their unstable mode
    stability_products: int = 0           # shift-invert products of the stability checks, all of them
    stalled: bool = False                 # stopped early: no progress over terminal.stall_steps steps
    stall_window: dict | None = None      # a stall's window: [least, largest] of each measure over it
    velocity_scale: float = 0.0           # s (m/s)
    rows: list = field(default_factory=list)

    def summary(self, tolerance: float) -> dict:
        return {"converged": self.converged, "tolerance": tolerance, "pseudo_time": self.pseudo_time,
                "velocity_mismatch": self.velocity_mismatch, "velocity_change": self.velocity_change,
                "steady_residual": self.steady_residual, "velocity_scale": self.velocity_scale,
                "stable": self.stable, "growth_rate": self.growth_rate, "escapes": self.escapes,
                "stability_products": self.stability_products,
                "stalled": self.stalled, "stall_window": self.stall_window}


COLUMNS = ["step", "t", "dt", "vx", "vy", "vz", "velocity_mismatch", "velocity_change", "steady_residual",
           "newton_its", "linear_its", "newton_residual", "rejected", "reason", "wall_s"]


class TerminalTable:
    """terminal.csv, written as the solve goes: one row per pseudo-time step (rejected ones flagged, with
    Newton's reason), flushed at once, so that a solve stopped from outside keeps its rows."""

    def __init__(self, path: Path | None):
        self.handle = None if path is None else open(path, "w", newline="")
        if self.handle is not None:
            self.writer = csv.writer(self.handle)
            self.writer.writerow(COLUMNS)
            self.handle.flush()

    def add(self, row: list) -> None:
        if self.handle is None:
            return
        self.writer.writerow([int(row[0]), *(repr(float(v)) for v in row[1:9]), int(row[9]), int(row[10]),
                              repr(float(row[11])), int(row[12]), row[13], f"{row[14]:.3f}"])
        self.handle.flush()

    def close(self) -> None:
        if self.handle is not None:
            self.handle.close()
