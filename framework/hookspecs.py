"""Hook specifications: the contract between Gossamer and its plugins.

A plugin is a module (or object) with functions marked ``@gossamer.hookimpl``
and named like the specifications below. It is found through the entry-point
group ``gossamer`` (built-in plugins use the same group) or registered by hand.
Hooks run when the plugin manager is built and once per accepted time step;
the Newton loop never calls a hook: it calls the registered classes directly.
"""

import pluggy

hookspec = pluggy.HookspecMarker("gossamer")
hookimpl = pluggy.HookimplMarker("gossamer")


@hookspec
def gossamer_register_forces(registry):
    """Add force-term classes to ``registry`` with ``registry.add_force(cls)``.

    ``cls`` subclasses :class:`gossamer.ForceTerm`; its ``name`` is the name a
    case uses in ``[plugins] extra/disable`` and ``[plugins.<name>]``.
    """


@hookspec
def gossamer_register_fields(registry):
    """Add electric-field models with ``registry.add_field(cls)``.

    ``cls`` subclasses :class:`gossamer.FieldModel`; its ``name`` is what
    ``[field] model = "..."`` selects and its ``parameters`` are the other
    keys of ``[field]``.
    """


@hookspec
def gossamer_step_done(event):
    """Observe one accepted time step.

    ``event`` is a :class:`gossamer.StepEvent` (time, dt, Newton iterations,
    the DOF vector and velocity, the scene). Observers must not modify it.
    """
