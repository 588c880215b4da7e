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

from gossamer.core.case import Key, coerce, suggest
from gossamer.core.errors import CaseError


@dataclass
class StepContext:
    """What a term may read about the step being solved (t_new = t_old + dt, in s)."""

    t_old: float
    dt: float
    q_old: np.ndarray
    v_old: np.ndarray
    # The error (N, 2-norm over its nodes) a term that solves for its forces may leave in them (0: all it can).
    # Newton sets a share of its residual tolerance; checkers and output evaluations leave 0.
    force_atol: float = 0.0

    @property
    def t_new(self) -> float:
        return self.t_old + self.dt

    def velocity(self, q: np.ndarray) -> np.ndarray:
        """Backward Euler's velocity of the step, (q - q_old)/dt (m/s, rad/s); its derivative is I/dt."""
        return (q - self.q_old) / self.dt


def resolve_keys(keys: dict[str, Key], given: dict[str, Any], source: str, where: str, owner: str,
                 fix_unknown: str) -> dict[str, Any]:
    """Check ``given`` against ``keys`` (unknown keys and wrong types are CaseErrors), fill in the defaults.

    ``where`` is the dotted prefix of the keys in the case (``plugins.coulomb``),
    ``owner`` names what they configure in the message (``force term 'coulomb'``).
    """
    out = {}
    for key, value in given.items():
        dotted = f"{where}.{key}"
        if key not in keys:
            raise CaseError(source, dotted, f"{owner} has no {'parameter' if where == 'field' else 'option'} "
                            f"'{key}'", suggest(key, keys) if keys else fix_unknown)
        out[key] = coerce(source, dotted, keys[key], value)
    for key, spec in keys.items():
        out.setdefault(key, spec.default)
    return out


class ForceTerm:
    """Base class of force terms: what every force needs.

    Subclasses set ``name``, ``description`` and ``options`` (configuration
    keys read from ``[plugins.<name>]``), implement :meth:`stencils` and
    :meth:`evaluate`, and may override :meth:`left_out` and the step hooks
    :meth:`accept_step`, :meth:`state` and :meth:`restore`. A term that applies
    part of its Jacobian without a matrix derives from :class:`MatrixFreeTerm`.
    """

    name: ClassVar[str] = ""
    description: ClassVar[str] = ""
    options: ClassVar[dict[str, Key]] = {}
    # Assembly order among the active terms (lower first; ties by name): fixes the sum's rounding.
    order: ClassVar[int] = 50
    # False for a force that does not depend on q: evaluate then returns no Jacobian.
    has_jacobian: ClassVar[bool] = True
    # Terms that the scene selects by themselves; others only via [plugins] extra.
    automatic: ClassVar[bool] = True
    # Whether the force is unchanged when the whole network is translated (the terminal-state solve needs it).
    translation_invariant: ClassVar[bool] = False

    def __init__(self, scene, config: dict[str, Any] | None = None):
        self.scene = scene
        self.config = resolve_keys(self.options, config or {}, scene.case_source, f"plugins.{self.name}",
                                   f"force term '{self.name}'", "remove it; this term has no options")

    @classmethod
    def left_out(cls, scene) -> str | None:
        """Why the scene does not need this term, or None if it does."""
        return None

    def stencils(self) -> list[np.ndarray]:
        """Global DOF indices, one int array (n_stencils, width) per block; asked once."""
        raise NotImplementedError

    def evaluate(self, q: np.ndarray, step: StepContext, jacobian: bool = True):
        """Local forces and Jacobians, one ``(F, dFdq)`` pair per stencil block.

        ``F`` has shape (n_stencils, width); ``dFdq`` (n_stencils, width, width),
        or None when ``jacobian`` is False or the term has no Jacobian.
        """
        raise NotImplementedError

    def accept_step(self, q_new: np.ndarray, step: StepContext) -> None:
        """Called once when a step is accepted (commit internal state)."""

    def state(self) -> dict[str, np.ndarray]:
        """Internal state to checkpoint (arrays); empty for stateless terms."""
        return {}

    def restore(self, saved: dict[str, np.ndarray]) -> None:
        """Inverse of :meth:`state`."""


class MatrixFreeTerm(ForceTerm):
    """A force term that applies part of its Jacobian as an action instead of COO values (opt-in).

    The solver detects it (``isinstance``) and, where ``has_action`` is True,
    runs Newton-Krylov: the COO blocks are the preconditioner, COO plus
    :meth:`jacobian_action` the operator. Coulomb with all-pairs charge is one;
    nonlocal hydrodynamics would be another.
    """

    # Whether this instance applies part of its Jacobian matrix-free (a term may decide per scene).
    has_action: bool = True
    # Whether the matrix-free part is symmetric (a potential's Hessian): then the solver
    # can apply the operator's transpose, which some PETSc solvers need (newtontr).
    action_symmetric: ClassVar[bool] = False
    # Whether the matrix-free part depends on dt (a drag: a velocity derivative / dt), not on the positions only.
    action_damps: ClassVar[bool] = False
    # Whether action_system hands out a system: Newton's linear solves then iterate on its unknowns too.
    has_action_system: bool = False
    # Unknowns of the term's own that Newton solves for beside the displacements (the mixed formulation;
    # inner_unknowns, set_inner_unknowns, inner_residual): how many (0: none).
    inner_size: int = 0

    def block_has_jacobian(self, index: int) -> bool:
        """Whether stencil block ``index`` has COO Jacobian values (False: it is applied by the action)."""
        return self.has_jacobian

    def jacobian_action(self, q: np.ndarray, step: StepContext, dq: np.ndarray, rtol: float = 0.0) -> list:
        """(dF/dq) dq for the blocks whose Jacobian is not in COO form.

        ``dq`` is a full DOF vector; one entry per stencil block: an array
        (n_stencils, width) for blocks without a COO Jacobian, None for the
        others. ``rtol`` is the relative error the caller accepts (0: full
        precision; GMRES passes a tenth of its own tolerance), so a term may
        spend less on a looser action, e.g. single precision.
        """
        raise NotImplementedError

    def lean_dropped(self, index: int) -> np.ndarray | None:
        """Which stencils of block ``index`` (bool, one per stencil) the lean preconditioner leaves out.

        The operator keeps them, so only the GMRES iteration count can change,
        not the solution (default None: keep all).
        """
        return None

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

    def method_note(self) -> str | None:
        """A line for the run's description on how the term applies its Jacobian here (default None)."""
        return None

    def action_system(self, q: np.ndarray, step: StepContext) -> "ActionSystem | None":
        """The action at (q, step) as a linear system with unknowns of the term's own, or None (default).

        A term whose :meth:`jacobian_action` solves an inner linear system (the
        slender-body drag's mobility) can hand that system out, so that a solver
        iterates on the displacements and the inner unknowns at once instead of
        nesting one solve in every product (Newton's linear solves and the
        stability check's shift-invert solves, :mod:`gossamer.solve.augmented`).
        A term that returns one sets ``has_action_system``.
        """
        return None


    def inner_unknowns(self, q: np.ndarray, step: StepContext) -> np.ndarray:
        """A start for the term's inner unknowns at (q, step) (``inner_size``, in N: Newton carries them over the
        reference force)."""
        raise NotImplementedError

    def set_inner_unknowns(self, values: np.ndarray | None) -> None:
        """Evaluate with these inner unknowns until called with None (then the term solves for them itself)."""
        raise NotImplementedError

    def inner_residual(self, q: np.ndarray, step: StepContext) -> np.ndarray:
        """The equations of the given inner unknowns at q (``inner_size``, in N; Newton scales them by the
        reference force): zero where they are the ones the term would solve for. Their linearisation is the action system's
        constraint, with the unknowns' change :meth:`ActionSystem.unknowns_change`."""
        raise NotImplementedError


class ActionSystem:
    """A matrix-free Jacobian action written with auxiliary unknowns z: for a full DOF displacement dq,

        jacobian_action(dq) = action(dq, z)   where   constraint(dq, z) = A z - B dq = 0.

    ``size`` is the number of unknowns z, ``scale`` their typical magnitude (a float or one per unknown;
    the solver iterates on z/scale and weighs the constraint by 1/scale). ``precondition(r)`` returns an
    approximation of A^-1 r. Both ``action`` and ``constraint`` are linear in (dq, z); ``action`` returns
    one entry per stencil block as :meth:`MatrixFreeTerm.jacobian_action` does. ``rtol`` is the relative
    error the solver accepts of both products (it sets it before it asks for them; 0: to round-off).
    """

    size: int = 0
    scale: float | np.ndarray = 1.0
    rtol: float = 0.0

    def action(self, dq: np.ndarray, z: np.ndarray) -> list:
        raise NotImplementedError

    def constraint(self, dq: np.ndarray, z: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def precondition(self, r: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def unknowns_change(self, dq: np.ndarray, z: np.ndarray) -> np.ndarray:
        """The change of the term's inner unknowns (``MatrixFreeTerm.inner_size``) along (dq, z)."""
        raise NotImplementedError

    def predict(self, dq: np.ndarray, z: np.ndarray) -> None:
        """Newton's next iterate is q + dq, and (dq, z) solve the constraint: a term may start its next
        evaluation from the inner unknowns this predicts (default: nothing)."""


def matrix_free(term: ForceTerm) -> bool:
    """Whether ``term`` applies part of its Jacobian matrix-free in this scene."""
    return isinstance(term, MatrixFreeTerm) and term.has_action


def block_has_jacobian(term: ForceTerm, index: int) -> bool:
    """Whether block ``index`` of ``term`` has COO Jacobian values."""
    return term.block_has_jacobian(index) if isinstance(term, MatrixFreeTerm) else term.has_jacobian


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
        self.config = resolve_keys(self.parameters, given, source, "field", f"field model '{self.name}'",
                                   "remove it; this model has no parameters")

    def value(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """E(z) in V/m and dE/dz in V/m^2, vectorised over z."""
        raise NotImplementedError

    def far_field(self) -> float:
        """E0 of the paper's normalised quantities (V/m): the field the spider meets once airborne."""
        raise NotImplementedError
