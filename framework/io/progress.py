"""Progress of a run on the terminal: a live bar on a terminal, plain lines in a log, CI or under mpirun.

The bar (tqdm) shows the simulated time against t_end, dt, the Newton iterations of the last step, the wall
time and an estimate of the rest; the plain lines say the same every ``output.progress`` wall seconds.
"""

from __future__ import annotations

import os
import shutil
import sys
import time


def interactive(stream=None) -> bool:
    """Whether ``stream`` (stderr) is a terminal of a process that runs alone (not a rank of mpirun)."""
    stream = stream or sys.stderr
    under_mpi = any(name in os.environ for name in ("OMPI_COMM_WORLD_SIZE", "PMI_SIZE", "PMIX_RANK"))
    return bool(getattr(stream, "isatty", lambda: False)()) and not under_mpi


def size() -> dict:
    """tqdm's ncols and nrows: the terminal's, or 100 x 24 where it reports none (a new pseudo-terminal, where
    tqdm would otherwise hide its bar below row 0)."""
    columns, lines = shutil.get_terminal_size((100, 24))
    return {"ncols": columns or 100, "nrows": lines or 24}


class PlainLines:
    """A line every ``every`` wall seconds (none with every = 0)."""

    def __init__(self, say, t_end: float, every: float):
        self.say, self.t_end, self.every = say, t_end, every
        self.last = time.perf_counter()

    def update(self, t: float, dt: float, newton: int, z: float, vz: float) -> None:
        now = time.perf_counter()
        if self.every and now - self.last >= self.every:
            self.last = now
            self.say(f"t={t:.5g}/{self.t_end:g} s  dt={dt:.3g} s  newton={newton}  z={z:.5g} m  vz={vz:.4g} m/s")

    def close(self) -> None:
        pass


class Bar:
    """A tqdm bar over the simulated time (s)."""

    def __init__(self, t_end: float, t0: float, stream=None):
        from tqdm import tqdm

        self.bar = tqdm(total=t_end, initial=t0, file=stream or sys.stderr, unit="s", unit_scale=False,
                        bar_format="{l_bar}{bar}| t={n:.4g}/{total:g} s [{elapsed}<{remaining}{postfix}]",
                        desc="run", leave=True, mininterval=0.2, **size())

    def update(self, t: float, dt: float, newton: int, z: float, vz: float) -> None:
        self.bar.set_postfix_str(f"dt={dt:.2g} s newton={newton} z={z:.4g} m", refresh=False)
        self.bar.update(t - self.bar.n)

    def close(self) -> None:
        self.bar.close()  # a second close does nothing


def run_progress(say, t_end: float, t0: float, every: float, echo: bool, stream=None):
    """The progress display of a run: a bar on a terminal, else plain lines; nothing when not echoing."""
    if not echo or not every:
        return PlainLines(say, t_end, 0.0)
    if interactive(stream):
        return Bar(t_end, t0, stream)
    return PlainLines(say, t_end, every)


class CasesBar:
    """A tqdm bar over a campaign's cases: done out of all, failures and an estimate of the rest."""

    def __init__(self, total: int, done: int, stream=None):
        from tqdm import tqdm

        self.bar = tqdm(total=total, initial=done, file=stream or sys.stderr, unit="case", desc="sweep",
                        bar_format="{l_bar}{bar}| {n}/{total} cases [{elapsed}{postfix}]", **size())

    def write(self, text: str) -> None:
        """A line above the bar."""
        self.bar.write(text, file=self.bar.fp)

    def show(self, done: int, failed: int, running: int, left: str) -> None:
        self.bar.set_postfix_str(f"failed {failed}, running {running}, left {left}", refresh=False)
        self.bar.update(done - self.bar.n)

    def close(self) -> None:
        self.bar.close()
