"""Shared fixtures: MPI allowed as root, off-screen rendering, small scenes."""

import os

os.environ.setdefault("OMPI_ALLOW_RUN_AS_ROOT", "1")
os.environ.setdefault("OMPI_ALLOW_RUN_AS_ROOT_CONFIRM", "1")
os.environ.setdefault("OMPI_MCA_rmaps_base_oversubscribe", "1")
os.environ.setdefault("PYVISTA_OFF_SCREEN", "true")

import pytest  # noqa: E402

from gossamer.plugins import build_registry, plugin_manager  # noqa: E402


@pytest.fixture(scope="session")
def registry():
    return build_registry(plugin_manager())
