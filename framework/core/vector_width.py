"""Let numba's compiler use 512-bit vectors on processors that have them, for the cases that gain.

LLVM tunes processors with AVX-512 to prefer 256-bit vectors, so the
all-pairs Coulomb kernels, whose inner loops are pure reductions, run at
half the width the hardware offers. Lifting the preference speeds those
kernels up, but code that runs 512-bit instructions now and then among
Python work gets slower, as processors lower their clock for them
(benchmarks/thresholds.md). So the width follows the case: with
``GOSSAMER_VECTOR_WIDTH`` unset or ``auto``, a process takes 512-bit
vectors when the first case it builds has ``WIDE_FROM`` charged nodes or
more (:func:`settle_vector_width`: ``Simulation`` calls it with its
scene, a campaign with its most charged case, ``gossamer convergence``
with its base case). That holds while nothing has been compiled before:
the plugins and the solver import their kernels where they use them, so
importing gossamer and loading the plugins compile nothing. ``512`` takes
512-bit vectors in every process from import on (for scripts that
compile something of their own first), ``256`` never.

Either way numba's ``NUMBA_CPU_FEATURES`` becomes the host's features less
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
WIDTHS = ("auto", "256", "512")
# Charged nodes from which 'auto' takes 512-bit vectors: where the all-pairs passes gain more than the
# rest of a Newton iteration loses (benchmarks/thresholds.md).
WIDE_FROM = 1_000
# Processors (LLVM's names) whose 512-bit double-precision square roots and divisions are fast enough that
# the all-pairs forces' refined inverse distance costs more than it saves (benchmarks/thresholds.md).
FAST_SQRT_PROCESSORS = ("znver",)


def prefer_wide_vectors(environ=os.environ) -> bool:
    """With GOSSAMER_VECTOR_WIDTH=512, set numba's CPU features for 512-bit vectors where the host has AVX-512.

    Returns whether it did.
    """
    if wide_vectors(environ):
        del environ["NUMBA_CPU_FEATURES"], environ[MARKER]   # ours, maybe from another host: compute anew
    if environ.get("GOSSAMER_VECTOR_WIDTH") != "512":
        return False
    return lift_256_bit_preference(environ)


def settle_vector_width(charged_nodes: int, environ=os.environ) -> bool:
    """With GOSSAMER_VECTOR_WIDTH unset or 'auto', 512-bit vectors for a case of at least WIDE_FROM charged nodes.

    To be called with the process's first case before anything is compiled
    (numba fixes the width when it builds its first function); later it
    leaves the width as it is. Returns whether the process compiles for
    512-bit vectors. Raises GossamerError for a value of the variable other
    than auto, 256 and 512.
    """
    asked = environ.get("GOSSAMER_VECTOR_WIDTH", "auto")
    if asked not in WIDTHS:
        from gossamer.core.errors import GossamerError

        raise GossamerError(f"environment variable GOSSAMER_VECTOR_WIDTH is {asked!r}. Fix: set it to one of "
                            f"{', '.join(WIDTHS)}, or unset it (auto)")
    if asked == "auto" and charged_nodes >= WIDE_FROM and not numba_target_built():
        lift_256_bit_preference(environ)
    return wide_vectors(environ)


def settle_for_case(case, environ=os.environ) -> bool:
    """:func:`settle_vector_width` for a case's charged nodes."""
    return settle_vector_width(charged_nodes_of(case), environ)


def charged_nodes_of(case) -> int:
    """How many nodes of a case carry charge (its scene built without a field: numpy only, nothing compiled)."""
    from gossamer.core.scene import build_scene

    return int(build_scene(case, None).charged_nodes.size)


def describe_width(environ=os.environ) -> str:
    """The vector width this process compiles for and why, for a run's description."""
    asked = environ.get("GOSSAMER_VECTOR_WIDTH", "auto")
    if wide_vectors(environ):
        return f"512-bit (GOSSAMER_VECTOR_WIDTH={asked})"
    return f"numba's default, 256-bit on processors with AVX-512 (GOSSAMER_VECTOR_WIDTH={asked})"


def numba_target_built() -> bool:
    """Whether numba has built its CPU target in this process (it does so for the first compiled function)."""
    if "numba" not in sys.modules:
        return False
    from numba.core.registry import cpu_target

    return "_toplevel_target_context" in vars(cpu_target)


def lift_256_bit_preference(environ) -> bool:
    """Set numba's CPU features to the host's less prefer-256-bit where it has AVX-512; whether it did."""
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
    if environ is os.environ and "numba" in sys.modules:  # imported before: read the environment again
        from numba.core import config
        config.reload_config()
    return True


def refined_inverse_distance(environ=os.environ, cpu_name=None) -> bool:
    """Whether the all-pairs forces take the inverse distance from single precision's estimate refined by two
    Newton steps (``coulomb.direct.inverse_distance``): with 512-bit vectors, on processors other than
    FAST_SQRT_PROCESSORS. ``cpu_name``: LLVM's name of the processor (default: this host's)."""
    if not wide_vectors(environ):
        return False
    if cpu_name is None:
        from llvmlite import binding
        cpu_name = binding.get_host_cpu_name()
    return not cpu_name.startswith(FAST_SQRT_PROCESSORS)


def wide_vectors(environ=os.environ) -> bool:
    """Whether numba compiles for 512-bit vectors in this process (set by :func:`prefer_wide_vectors`)."""
    return MARKER in environ and environ.get("NUMBA_CPU_FEATURES") == environ[MARKER]
