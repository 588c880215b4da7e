"""Let numba's compiler use 512-bit vectors on processors that have them.

LLVM tunes processors with AVX-512 (Skylake-SP, Ice Lake, Sapphire Rapids)
to prefer 256-bit vectors, so the all-pairs Coulomb kernels, whose inner
loops are pure reductions, ran at half the width the hardware offers. With
the preference lifted the single-precision Jacobian action at 10,000 nodes
takes 82 against 144 ms (`benchmarks/kernels.py`); the double-precision
forces do not change. Only the vector width changes: the same loops, summed
in another order, agree to rounding.

This sets ``NUMBA_CPU_FEATURES`` to the host's features less
``prefer-256-bit`` before any kernel is compiled, unless the user has set
``NUMBA_CPU_NAME`` or ``NUMBA_CPU_FEATURES`` (theirs wins; set
``NUMBA_CPU_FEATURES`` to the output of
``llvmlite.binding.get_host_cpu_features().flatten()`` to keep LLVM's
default). numba's cache keys compiled code by these features, so the
kernels compile once more after the switch.
"""

import os
import sys


def prefer_wide_vectors(environ=os.environ) -> bool:
    """Set numba's CPU features for 512-bit vectors where the host has AVX-512; whether it did."""
    if "NUMBA_CPU_NAME" in environ or "NUMBA_CPU_FEATURES" in environ:
        return False
    try:
        from llvmlite import binding
        features = binding.get_host_cpu_features()
    except Exception:  # no llvmlite, or a host it cannot query: keep numba's defaults
        return False
    if not features.get("avx512f", False):
        return False
    environ["NUMBA_CPU_FEATURES"] = features.flatten() + ",-prefer-256-bit"
    if "numba" in sys.modules:  # imported before us: read the environment again (nothing compiled yet)
        from numba.core import config
        config.reload_config()
    return True
