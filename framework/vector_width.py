"""Let numba's compiler use 512-bit vectors on processors that have them, when asked to.

LLVM tunes processors with AVX-512 (Skylake-SP, Ice Lake, Sapphire Rapids)
to prefer 256-bit vectors, so the all-pairs Coulomb kernels, whose inner
loops are pure reductions, ran at half the width the hardware offers. With
the preference lifted, at 10,000 nodes (`benchmarks/kernels.py`, the tiled
kernels): the single-precision Jacobian action 62 against 74 ms, the
double-precision one 112 against 129 ms, and the forces, whose inverse
distance is then refined from single precision's estimate
(``all_pairs_forces(..., refine)``), 69 against 89 ms, in tiles of 64
(before the tiles, with each pair visited twice: 58-91 against 145-151,
184-226 against 304-313 and 108-121 against 173-186 ms). With tiles of
256 (``coulomb_kernels.tile_size``) the three took 46 against 58, 98
against 117 and 58 against 82 ms.
The same loops, summed in another order, agree to rounding.

The price: code that runs 512-bit instructions now and then among Python
work got slower on this machine (S1 0.25 against 0.15-0.19 s, S8u 2.5
against 2.2-2.3 s, best of three, same iteration counts), as processors
lower their clock for such instructions. So it is opt-in:
``GOSSAMER_VECTOR_WIDTH=512`` in the environment, for runs dominated by
the all-pairs kernels (S32u, S100u).

With it, importing gossamer sets ``NUMBA_CPU_FEATURES`` to the host's features less
``prefer-256-bit`` before any kernel is compiled, unless the user has set
``NUMBA_CPU_NAME`` or ``NUMBA_CPU_FEATURES`` (theirs wins; set
``NUMBA_CPU_FEATURES`` to the output of
``llvmlite.binding.get_host_cpu_features().flatten()`` to keep LLVM's
default). The value set is also kept in ``GOSSAMER_NUMBA_CPU_FEATURES``: a
process that inherits both, as MPI ranks on another host of a cluster may,
recomputes them for its own host instead of compiling for another
processor. numba's cache keys compiled code by these features, so the
kernels compile once more after the switch.
"""

import os
import sys

MARKER = "GOSSAMER_NUMBA_CPU_FEATURES"


def prefer_wide_vectors(environ=os.environ) -> bool:
    """With GOSSAMER_VECTOR_WIDTH=512, set numba's CPU features for 512-bit vectors where the host has AVX-512.

    Returns whether it did.
    """
    if wide_vectors(environ):
        del environ["NUMBA_CPU_FEATURES"], environ[MARKER]   # ours, maybe from another host: compute anew
    if environ.get("GOSSAMER_VECTOR_WIDTH") != "512":
        return False
    if "NUMBA_CPU_NAME" in environ or "NUMBA_CPU_FEATURES" in environ:
        return False
    try:
        from llvmlite import binding
        features = binding.get_host_cpu_features()
    except Exception:  # no llvmlite, or a host it cannot query: keep numba's defaults
        return False
    if not features.get("avx512f", False):
        return False
    environ["NUMBA_CPU_FEATURES"] = environ[MARKER] = features.flatten() + ",-prefer-256-bit"
    if "numba" in sys.modules:  # imported before us: read the environment again (nothing compiled yet)
        from numba.core import config
        config.reload_config()
    return True


def wide_vectors(environ=os.environ) -> bool:
    """Whether numba compiles for 512-bit vectors in this process (set by :func:`prefer_wide_vectors`)."""
    return MARKER in environ and environ.get("NUMBA_CPU_FEATURES") == environ[MARKER]
