"""Shared fixtures: MPI allowed as root, off-screen rendering, one vector width, small scenes."""

import os

os.environ.setdefault("OMPI_ALLOW_RUN_AS_ROOT", "1")
os.environ.setdefault("OMPI_ALLOW_RUN_AS_ROOT_CONFIRM", "1")
os.environ.setdefault("OMPI_MCA_rmaps_base_oversubscribe", "1")
os.environ.setdefault("PYVISTA_OFF_SCREEN", "true")
# One vector width for the whole session, whichever test compiles first (tests/test_vector_width.py runs
# the rule by the case in processes of its own).
os.environ.setdefault("GOSSAMER_VECTOR_WIDTH", "256")

import pytest  # noqa: E402

from gossamer.core.registry import build_registry, plugin_manager  # noqa: E402


@pytest.fixture(scope="session")
def registry():
    return build_registry(plugin_manager())
