"""How many threads the compiled kernels use: the machine's cores, shared among a campaign's ranks.

``GOSSAMER_THREADS`` (a positive integer) sets it; unset or ``auto``, a
process takes numba's limit (``NUMBA_NUM_THREADS``, the machine's cores)
divided by the ranks of its campaign (one process: all of them). A process
settles it once, with its first case or its campaign. The kernels that run
in parallel give the same result for any number of threads (each output is
summed by one thread, in a fixed order).
"""

from __future__ import annotations

import os

from gossamer.core.errors import GossamerError

settled: tuple[int, str] | None = None  # (threads, why) once this process has chosen
# Stencils per parallel task of a kernel that loops over stencils: tasks long enough (tens of
# microseconds) to hide the dispatch, many enough to share out evenly.
STENCILS_PER_TASK = 256
# Stencils from which such a kernel hands its tasks to the threads at all: below, waking the thread pool
# costs more than the second core saves (benchmarks/thresholds.md).
PARALLEL_FROM = 8 * STENCILS_PER_TASK


def threads_asked(environ=os.environ) -> int | None:
    """The positive integer of GOSSAMER_THREADS, or None where it is unset or 'auto'."""
    value = environ.get("GOSSAMER_THREADS", "auto").strip()
    if value in ("", "auto"):
        return None
    if not value.isdigit() or int(value) < 1:
        raise GossamerError(f"GOSSAMER_THREADS is '{value}'. Fix: set it to a positive integer (threads for the "
                            f"compiled kernels) or auto")
    return int(value)


def settle_threads(ranks: int = 1, environ=os.environ) -> tuple[int, str]:
    """Set numba's thread count for this process (once); returns it and the reason, for the run's description."""
    global settled
    if settled is not None:
        return settled
    import numba

    limit = numba.config.NUMBA_NUM_THREADS
    asked = threads_asked(environ)
    if asked is not None:
        count, why = min(asked, limit), f"GOSSAMER_THREADS={asked}"
        if asked > limit:
            why += f", at most NUMBA_NUM_THREADS={limit}"
    elif ranks > 1:
        count, why = max(1, limit // ranks), f"{limit} cores over {ranks} campaign ranks (GOSSAMER_THREADS to change)"
    else:
        count, why = limit, "every core (GOSSAMER_THREADS to limit)"
    numba.set_num_threads(count)
    settled = (count, why)
    return settled
