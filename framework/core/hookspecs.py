"""Hook specifications: the contract between Gossamer and its plugins.

A plugin is a module (or object) with functions marked ``@gossamer.hookimpl``
and named like the specifications below. It is found through the entry-point
group ``gossamer`` of its package's pyproject.toml (built-in plugins use the
same group), or registered by hand with
``gossamer.plugin_manager(extra_plugins=[module])``:

    [project.entry-points.gossamer]
    my_plugin = "my_package.my_module"

Every installed plugin is imported when a run starts (an import error names
the plugin and stops the run), but a force term takes part only in the runs
that select it (``automatic``/``left_out``, ``[plugins] extra``/``disable``).
Hooks run when the plugin manager is built and once per accepted time step;
the Newton loop never calls a hook: it calls the registered classes directly.
``gossamer plugins --verbose`` prints this reference with every installed
term, field model and key. Worked example: docs/writing-plugins.md.
"""

import pluggy

hookspec = pluggy.HookspecMarker("gossamer")
hookimpl = pluggy.HookimplMarker("gossamer")


@hookspec
def gossamer_register_forces(registry):
    """Add force-term classes to ``registry`` with ``registry.add_force(cls)``.

    ``cls`` subclasses :class:`gossamer.ForceTerm`. Class attributes:

    - ``name``: what a case uses in ``[plugins] extra/disable`` and
      ``[plugins.<name>]``; two plugins may not register the same name;
    - ``description``: one line for ``gossamer plugins``; the class
      docstring: the stencil blocks, for ``--verbose``;
    - ``options``: ``{key: gossamer.Key(kind, default, unit, doc, check)}``,
      the keys of ``[plugins.<name>]`` (unknown keys and wrong types are
      refused with a suggestion before the run starts); read them from
      ``self.config`` after ``super().__init__(scene, config)``;
    - ``automatic`` (True): False makes the term take part only when a case
      names it in ``[plugins] extra``;
    - ``has_jacobian`` (True): False for a force that does not depend on q;
    - ``order`` (50): terms are evaluated and listed by (order, name);
    - ``translation_invariant`` (False): True where the force does not change
      when the whole network is translated (the terminal-state solve needs it).

    Methods (q is the full DOF vector, SI units; ``step`` a
    :class:`gossamer.StepContext` with ``q_old``, ``v_old``, ``dt``,
    ``t_old``, ``t_new``):

    - ``left_out(scene)`` (classmethod): a reason string when the scene does
      not need the term (shown by the run and in summary.json), else None;
    - ``__init__(scene, config)``: precompute index arrays and constants;
    - ``stencils()``: a list of int arrays (n_stencils, width) of global DOF
      indices, one per block, asked once. Build them with
      ``scene.node_dofs(nodes)`` (k, 3) and ``scene.twist_dofs(edges)``; every
      index must lie in [0, scene.ndof);
    - ``evaluate(q, step, jacobian=True)``: one ``(F, J)`` per block, F the
      force on the stencil's DOFs (n, width) in N (N m on twist angles), J =
      dF/dq (n, width, width), exact, or None when ``jacobian`` is False or
      ``has_jacobian`` is False. F is a force, not an energy gradient: a
      conservative term returns -dE/dq. Vectorised over the stencils, free
      of side effects (Newton evaluates trial states that may be rejected);
    - ``accept_step(q_new, step)``: after each accepted step; state changes
      (reference frames, a released anchor) happen here only, with
      ``state()`` / ``restore(saved)`` for checkpoints.

    A term that applies part of its Jacobian as an action instead of COO
    values subclasses :class:`gossamer.MatrixFreeTerm` (``has_action``,
    ``block_has_jacobian``, ``jacobian_action``; optionally
    ``action_symmetric``, ``action_damps``, ``lean_dropped``, ``ring_rows``, ``method_note``).

    The assembler refuses a stencil index outside the DOFs, an F or J of the
    wrong shape, a wrong number of blocks (:class:`gossamer.PluginError`)
    and a NaN or Inf in F or J (:class:`gossamer.RunFailure`), each message
    naming the term and the fix. ``gossamer.testing.check_term`` applies the
    same checks, then compares J with finite differences and checks that the
    Taylor remainder falls like h^2 on straight, bent and twisted states.
    """


@hookspec
def gossamer_register_fields(registry):
    """Add electric-field models with ``registry.add_field(cls)``.

    ``cls`` subclasses :class:`gossamer.FieldModel`: the field E(z) along z
    that the electrostatic lift q E(z) e_z reads.

    - ``name``: what ``[field] model = "..."`` selects; ``description``: one line;
    - ``parameters``: ``{key: gossamer.Key(...)}``, the other keys of
      ``[field]``, checked like term options, in ``self.config``;
    - ``value(z)``: E (V/m) and dE/dz (V/m^2) as arrays shaped like z (m),
      vectorised; dE/dz must be exact (it is the lift's Jacobian);
    - ``far_field()``: E0 (V/m), the field the airborne spider meets, used by
      the normalised quantities of summary.json.

    A term reads the scene's model as ``scene.field_model`` (None without a
    ``[field]`` section).
    """


@hookspec
def gossamer_step_done(event):
    """Observe one accepted time step (for logging, extra output, live plots).

    ``event`` is a :class:`gossamer.StepEvent`: ``t`` (s) after the step,
    ``dt`` (s), ``newton_iterations``, ``linear_iterations``, ``residual`` (the
    scaled residual's max-norm), ``rejected`` (tries rejected before the step),
    ``q`` (the DOF vector: positions in m, then twist angles in rad), ``v``
    (dq/dt) and ``scene``. Observers must
    not modify it, and cannot change the run: forces belong in force terms.
    """
