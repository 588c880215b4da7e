"""gossamer.vector_width: numba's CPU features for 512-bit vectors, unless the user chose them."""

import os

import pytest

from gossamer.vector_width import prefer_wide_vectors


def test_a_users_own_numba_cpu_settings_win():
    for key in ("NUMBA_CPU_NAME", "NUMBA_CPU_FEATURES"):
        environ = {key: "generic"}
        assert prefer_wide_vectors(environ) is False
        assert environ == {key: "generic"}


def test_wide_vectors_only_where_the_host_has_avx512():
    binding = pytest.importorskip("llvmlite.binding")
    host = binding.get_host_cpu_features()
    environ = {}
    changed = prefer_wide_vectors(environ)
    assert changed == bool(host.get("avx512f", False))
    if changed:
        assert environ["NUMBA_CPU_FEATURES"] == host.flatten() + ",-prefer-256-bit"
    else:
        assert environ == {}


def test_importing_gossamer_set_the_features_numba_compiles_with():
    import numba

    import gossamer  # noqa: F401

    if "-prefer-256-bit" in os.environ.get("NUMBA_CPU_FEATURES", ""):
        assert numba.config.CPU_FEATURES == os.environ["NUMBA_CPU_FEATURES"]
    else:
        assert numba.config.CPU_FEATURES == (os.environ.get("NUMBA_CPU_FEATURES") or None)
