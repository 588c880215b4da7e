"""petsc4py started once per process, apart from the solver so that a command can start it before any
compiled kernel is imported (:func:`gossamer.vector_width.settle_vector_width` must come first)."""

import sys


def init_petsc(argv=None):
    """Initialise petsc4py once with the given PETSc options (the CLI passes its -gossamer_ ones)."""
    import petsc4py

    if not getattr(init_petsc, "done", False):
        args = [sys.argv[0], *(argv or [])]
        petsc4py.init(args)
        init_petsc.done = True
    from petsc4py import PETSc

    return PETSc
