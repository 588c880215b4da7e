"""petsc4py started once per process (in a module of its own: importing it compiles nothing, so the
vector width can still follow the case, :mod:`gossamer.core.vector_width`)."""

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
