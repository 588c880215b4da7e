"""gossamer.vector_width: numba's CPU features for 512-bit vectors, unless the user chose them."""

import os

import pytest

from gossamer.vector_width import prefer_wide_vectors


ASKED = {"GOSSAMER_VECTOR_WIDTH": "512"}


def test_nothing_changes_unless_asked():
    for environ in ({}, {"GOSSAMER_VECTOR_WIDTH": "256"}):
        before = dict(environ)
        assert prefer_wide_vectors(environ) is False
        assert environ == before


def test_a_users_own_numba_cpu_settings_win():
    for key in ("NUMBA_CPU_NAME", "NUMBA_CPU_FEATURES"):
        environ = {**ASKED, key: "generic"}
        assert prefer_wide_vectors(environ) is False
        assert environ == {**ASKED, key: "generic"}


def test_wide_vectors_only_where_the_host_has_avx512():
    binding = pytest.importorskip("llvmlite.binding")
    host = binding.get_host_cpu_features()
    environ = dict(ASKED)
    changed = prefer_wide_vectors(environ)
    assert changed == bool(host.get("avx512f", False))
    if changed:
        assert environ["NUMBA_CPU_FEATURES"] == host.flatten() + ",-prefer-256-bit"
        assert environ["GOSSAMER_NUMBA_CPU_FEATURES"] == environ["NUMBA_CPU_FEATURES"]
    else:
        assert environ == ASKED


def test_features_set_for_another_host_are_computed_anew():
    pytest.importorskip("llvmlite.binding")
    other = "+sse2,-avx,-prefer-256-bit"                 # as an MPI rank on another host may inherit them
    environ = {**ASKED, "NUMBA_CPU_FEATURES": other, "GOSSAMER_NUMBA_CPU_FEATURES": other}
    fresh = dict(ASKED)
    assert prefer_wide_vectors(environ) == prefer_wide_vectors(fresh)
    assert environ == fresh


def test_importing_gossamer_set_the_features_numba_compiles_with():
    import numba

    import gossamer  # noqa: F401

    if "-prefer-256-bit" in os.environ.get("NUMBA_CPU_FEATURES", ""):
        assert numba.config.CPU_FEATURES == os.environ["NUMBA_CPU_FEATURES"]
    else:
        assert numba.config.CPU_FEATURES == (os.environ.get("NUMBA_CPU_FEATURES") or None)
