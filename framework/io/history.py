"""history.csv: one row per accepted step, flushed as the run goes."""

from __future__ import annotations

import csv
from pathlib import Path

COLUMNS = ["t", "dt", "x", "y", "z", "vx", "vy", "vz", "newton_its", "linear_its", "residual", "rejected"]


class HistoryWriter:
    """Spider trajectory and solver statistics per accepted step."""

    def __init__(self, path: Path, append: bool = False):
        new = not (append and Path(path).exists())
        self.file = open(path, "a" if not new else "w", newline="")
        self.writer = csv.writer(self.file)
        if new:
            self.writer.writerow(COLUMNS)
            self.file.flush()

    def write(self, t, dt, position, velocity, newton_its, linear_its, residual, rejected):
        self.writer.writerow([repr(float(t)), repr(float(dt)), *(repr(float(v)) for v in position),
                              *(repr(float(v)) for v in velocity), int(newton_its), int(linear_its),
                              f"{residual:.3e}", int(rejected)])
        self.file.flush()

    def close(self):
        self.file.close()
