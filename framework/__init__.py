"""Gossamer: ballooning spiders on charged silk threads.

The public API, everything a plugin author or a script touches (reference:
docs/writing-plugins.md). Names listed here keep their meaning between
releases; the rest of the package is internal.

Hooks (``gossamer.core.hookspecs`` holds the specifications, their docstrings are
the reference manual, ``gossamer plugins --verbose`` prints them):

- ``hookimpl``: marks a plugin's hook implementations
  (``gossamer_register_forces``, ``gossamer_register_fields``, ``gossamer_step_done``);
- ``Registry``: what those hooks receive (``add_force``, ``add_field``);
- ``plugin_manager``, ``build_registry``: the installed plugins (entry-point
  group ``gossamer``), plus any registered by hand (``extra_plugins``).

Contracts:

- ``ForceTerm``: base class of force terms (stencils, forces, exact Jacobians);
- ``MatrixFreeTerm``: opt-in base of terms that apply part of their Jacobian as an action (Newton-Krylov);
  ``ActionSystem``: such an action written with unknowns of the term's own (an inner linear system);
- ``StepContext``: what a term may read about the step (``q_old``, ``v_old``, ``dt``, times);
- ``FieldModel``: base class of electric-field models E(z), dE/dz;
- ``Key`` and its checks ``positive``, ``non_negative``, ``at_least``,
  ``in_range``: a configuration key (type, default, unit, meaning, check).

Scene and DOF layout (``Scene``, built by ``build_scene``):
``node_dofs(nodes)`` (k, 3) position DOFs, ``twist_dofs(edges)`` twist DOFs,
``positions(q)``, ``thetas(q)``, ``edge_nodes``, ``edge_thread``,
``node_thread`` (-1 for the spider), ``thread_nodes(j)``, ``tip_nodes``,
``bend_nodes``/``bend_edges``, ``voronoi_length``, ``rest_length``,
``mass``, ``charge``, ``charged_nodes``, ``field_model``, ``fixed``, ``q0``.

Errors: ``GossamerError`` and its kinds ``CaseError`` (a refused case),
``PluginError`` (a plugin breaks its contract), ``RunFailure`` (a run stops).

Running (docs/python.md): ``run`` (a case to a ``Result``: case, summary,
history, frames, final state), ``load`` (a run directory to a ``Result``),
``sweep`` (a small campaign in this process), ``load_case``,
``case_from_dict``, ``Case``; lower level ``Simulation``, ``run_case``,
``StepEvent``. They import PETSc on first use only.

Testing (``gossamer.testing``): ``check_term`` (finite-difference Jacobian and
Taylor-rate check on straight, bent and twisted states), ``fd_check``,
``taylor_check``, ``jacobian_report``, ``random_state``, ``step_context``,
``scene_for``, ``term_force``.
"""

import os as _os

# The compiled kernels' threads are the parallelism (GOSSAMER_THREADS); a BLAS thread pool beside them only
# spins (the dense work is 3 x 3 blocks, the LU sparse), so BLAS keeps one thread unless the environment
# says otherwise. Numpy reads this when it is first imported.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_var, "1")

from .core.vector_width import prefer_wide_vectors

prefer_wide_vectors()  # before any compiled kernel: numba reads it when it first compiles

from .core.case import Case, Key, at_least, case_from_dict, in_range, load_case, non_negative, positive
from .core.errors import CaseError, GossamerError, PluginError, RunFailure
from .core.force_term import ActionSystem, FieldModel, ForceTerm, MatrixFreeTerm, StepContext
from .core.hookspecs import hookimpl
from .core.registry import Registry, build_registry, plugin_manager
from .core.scene import Scene, build_scene

__all__ = [
    "ActionSystem", "Case", "CaseError", "FieldModel", "ForceTerm", "GossamerError", "Key", "MatrixFreeTerm", "PluginError", "Registry",
    "RunFailure", "Scene", "Simulation", "StepContext", "StepEvent", "at_least", "build_registry",
    "build_scene", "case_from_dict", "hookimpl", "in_range", "load_case", "non_negative",
    "plugin_manager", "positive", "run_case", "testing", "run", "load", "sweep", "Result",
]

_LAZY = {"Simulation": "drivers.simulation", "run_case": "drivers.simulation", "StepEvent": "drivers.simulation",
         "run": "apps.api", "load": "apps.api", "sweep": "apps.api", "Result": "apps.api"}


def __getattr__(name):
    # The simulation module brings the solver (PETSc on first use) and the VTK writer (meshio):
    # import it only when asked for, so `import gossamer` stays light.
    if name in _LAZY:
        from importlib import import_module

        return getattr(import_module(f".{_LAZY[name]}", __name__), name)
    if name == "testing":
        from importlib import import_module

        return import_module(".testing", __name__)
    raise AttributeError(f"module 'gossamer' has no attribute '{name}'")
