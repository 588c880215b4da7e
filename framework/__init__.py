"""Gossamer: ballooning spiders on charged silk threads.

The public API for plugin authors and scripts:

- ``hookimpl``: marks a plugin's hook implementations;
- ``ForceTerm``, ``FieldModel``, ``StepContext``: the contracts of force and field plugins;
- ``Key``: declares a configuration key (type, default, unit, check);
- ``Scene``: the rod network (DOF layout, masses, charges) a term is built from;
- ``load_case``, ``case_from_dict``, ``Simulation``, ``run_case``: running cases;
- ``gossamer.testing``: finite-difference checks for any force term.
"""

from .case import Case, Key, case_from_dict, load_case
from .errors import CaseError, GossamerError, PluginError, RunFailure
from .force_term import FieldModel, ForceTerm, StepContext
from .hookspecs import hookimpl
from .scene import Scene, build_scene

__all__ = [
    "Case", "CaseError", "FieldModel", "ForceTerm", "GossamerError", "Key", "PluginError",
    "RunFailure", "Scene", "Simulation", "StepContext", "build_scene", "case_from_dict",
    "hookimpl", "load_case", "run_case",
]


def __getattr__(name):
    # Simulation pulls in PETSc; import it only when asked for.
    if name in ("Simulation", "run_case"):
        from . import simulation

        return getattr(simulation, name)
    raise AttributeError(name)
