"""The force-term contract every force plugin implements.

Sign convention (the one place it is stated): a term returns the generalised
*force* it exerts on its stencil's DOFs (N on positions, N m on twist angles)
and the derivative of that force with respect to the same DOFs, dF/dq. The
assembler forms the backward-Euler residual (paper, Eq. 8)

    R(q) = M/dt^2 (q - q_old - dt v_old) - sum_terms F(q)

and its Jacobian M/dt^2 - sum_terms dF/dq (paper, Eq. 9). A conservative term
with energy E returns F = -dE/dq and dF/dq = -d2E/dq2.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from .case import Key, coerce, suggest
from .errors import CaseError


@dataclass
class StepContext:
    """What a term may read about the step being solved (t_new = t_old + dt)."""

    t_old: float
    dt: float
    q_old: np.ndarray
    v_old: np.ndarray

    @property
    def t_new(self) -> float:
        return self.t_old + self.dt


class ForceTerm:
    """Base class of force terms.

    Subclasses set ``name``, ``description`` and ``options`` (configuration
    keys read from ``[plugins.<name>]``), implement :meth:`stencils` and
    :meth:`evaluate`, and may override :meth:`left_out`, :meth:`begin_step`
    and :meth:`accept_step`.
    """

    name: ClassVar[str] = ""
    description: ClassVar[str] = ""
    options: ClassVar[dict[str, Key]] = {}
    has_jacobian: ClassVar[bool] = True
    # Terms whose Jacobian is partly applied matrix-free (see jacobian_action).
    has_action: ClassVar[bool] = False
    # Whether that matrix-free part is symmetric (a potential's Hessian): then the solver
    # can apply the operator's transpose, which some PETSc solvers need (newtontr).
    action_symmetric: ClassVar[bool] = False
    # Terms that the scene selects by themselves; others only via [plugins] extra.
    automatic: ClassVar[bool] = True

    def __init__(self, scene, config: dict[str, Any] | None = None):
        self.scene = scene
        self.config = self.resolve_options(config or {}, scene.case_source)

    @classmethod
    def resolve_options(cls, given: dict[str, Any], source: str = "<case>") -> dict[str, Any]:
        out = {}
        for key, value in given.items():
            where = f"plugins.{cls.name}.{key}"
            if key not in cls.options:
                raise CaseError(source, where, f"force term '{cls.name}' has no option '{key}'",
                                suggest(key, cls.options) if cls.options else "remove it; this term has no options")
            out[key] = coerce(source, where, cls.options[key], value)
        for key, spec in cls.options.items():
            out.setdefault(key, spec.default)
        return out

    @classmethod
    def left_out(cls, scene) -> str | None:
        """Why the scene does not need this term, or None if it does."""
        return None

    def stencils(self) -> list[np.ndarray]:
        """Global DOF indices, one int array (n_stencils, width) per block; asked once."""
        raise NotImplementedError

    def block_has_jacobian(self, index: int) -> bool:
        """Whether stencil block ``index`` contributes to the Jacobian (default: has_jacobian)."""
        return self.has_jacobian

    def lean_dropped(self, index: int) -> np.ndarray | None:
        """Which stencils of block ``index`` (bool, one per stencil) the lean preconditioner leaves out.

        Only for Newton-Krylov solves: the operator keeps them, so only the
        GMRES iteration count can change, not the solution (default None: keep all).
        """
        return None

    def begin_step(self, q_old: np.ndarray, step: StepContext) -> None:
        """Called once before the Newton solve of a step (e.g. store old frames)."""

    def method_note(self) -> str | None:
        """A line for the run's description on a choice the term made for this scene (default None: none)."""
        return None

    def evaluate(self, q: np.ndarray, step: StepContext, jacobian: bool = True):
        """Local forces and Jacobians, one ``(F, dFdq)`` pair per stencil block.

        ``F`` has shape (n_stencils, width); ``dFdq`` (n_stencils, width, width),
        or None when ``jacobian`` is False or the term has no Jacobian.
        """
        raise NotImplementedError

    def jacobian_action(self, q: np.ndarray, step: StepContext, dq: np.ndarray, rtol: float = 0.0) -> list:
        """(dF/dq) dq for the blocks whose Jacobian is not in COO form, for terms with ``has_action``.

        ``dq`` is a full DOF vector; one entry per stencil block: an array
        (n_stencils, width) for blocks without a COO Jacobian, None for the
        others. The solver then runs Newton-Krylov: the COO part is the
        preconditioner, COO plus this action the operator. ``rtol`` is the
        relative error the caller accepts (0: full precision; GMRES passes a
        tenth of its own tolerance), so a term may spend less on a looser
        action, e.g. single precision. Terms may leave the argument out.
        """
        raise NotImplementedError

    def ring_rows(self, q: np.ndarray, frames: np.ndarray, relative: np.ndarray,
                  row_thread: np.ndarray) -> np.ndarray | None:
        """The matrix-free part's dF/dx on the rows of some threads, for the ring preconditioner.

        ``frames`` (n_t, 3, 3): each thread's frame (radial, tangential,
        axial) in global axes; ``relative[d]`` = R_t^T R_{t+d}; ``row_thread``
        (n_t,) bool marks the threads whose rows to take. Returns (n_t, 3 N_t,
        3 N_t) in N/m: block d sums R_t^T (dF_t/dx_{t+d}) R_{t+d} over the
        marked threads t, positions along the threads indexing the rows and
        columns (pairs with the spider add to block 0's diagonal only); a
        fresh array, as the ring scales it in place.
        None (default): the term cannot, and the ring preconditioner refuses.
        """
        return None

    def accept_step(self, q_new: np.ndarray, step: StepContext) -> None:
        """Called once when a step is accepted (commit internal state)."""

    def state(self) -> dict[str, np.ndarray]:
        """Internal state to checkpoint (arrays); empty for stateless terms."""
        return {}

    def restore(self, saved: dict[str, np.ndarray]) -> None:
        """Inverse of :meth:`state`."""


class FieldModel:
    """Base class of electric-field models E(z) along z (V/m).

    Subclasses set ``name``, ``description`` and ``parameters`` (keys of the
    ``[field]`` section) and implement :meth:`value` returning E(z) and dE/dz.
    """

    name: ClassVar[str] = ""
    description: ClassVar[str] = ""
    parameters: ClassVar[dict[str, Key]] = {}

    def __init__(self, config: dict[str, Any] | None = None, source: str = "<case>"):
        given = dict(config or {})
        given.pop("model", None)
        self.config = {}
        for key, value in given.items():
            where = f"field.{key}"
            if key not in self.parameters:
                raise CaseError(source, where, f"field model '{self.name}' has no parameter '{key}'",
                                suggest(key, self.parameters))
            self.config[key] = coerce(source, where, self.parameters[key], value)
        for key, spec in self.parameters.items():
            self.config.setdefault(key, spec.default)

    def value(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """E(z) in V/m and dE/dz in V/m^2, vectorised over z."""
        raise NotImplementedError

    def far_field(self) -> float:
        """E0 of the paper's normalised quantities (V/m): the field the spider meets once airborne."""
        raise NotImplementedError
