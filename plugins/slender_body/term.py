"""Slender-body drag: the threads' and the spider's drag with their hydrodynamic interactions.

Selected by ``[air] hydrodynamics = "slender_body"``; it then replaces the
rft_drag and stokes_drag terms. The drag F solves F = -R (w + D F)
(:mod:`gossamer_plugins.slender_body.mobility`; Lighthill 1976): R the RFT
resistance of each node (the spider's with its body's Stokes drag), w =
(x - x_old)/dt - u_air (m/s), D the nonlocal mobility. It is an implicit
function of the positions, solved by GMRES at every evaluation (RFT is its
preconditioner: with D = 0 the solve is F = -R w).

The first three blocks are the RFT and Stokes drag at the background air
velocity with their exact COO Jacobian (the preconditioner); the last, per
node, the rest of the drag, F + R w, whose exact Jacobian is applied
matrix-free (``jacobian_action``: one GMRES solve with I + R D, and
(dD/dx dx) F analytic, kernels.pair_derivatives and stokeslet_action_sum). ``nonlocal = false`` sets D = 0:
the rft_drag and stokes_drag terms exactly.
"""

from __future__ import annotations

import numpy as np

from gossamer import ActionSystem, CaseError, Key, MatrixFreeTerm, RunFailure, hookimpl
from gossamer.core.case import at_least, non_negative
from gossamer_plugins.rft.term import drag_blocks
from gossamer_plugins.slender_body.mobility import LU_FRESH_ITERATIONS, STALE_SHARE, Mobility, apply_blocks
from gossamer_plugins.stokes_drag import stokes_coefficient

# The cells must be long against the radius for a thread to be slender on the scale of its nodes.
MIN_CELL_RADII = 20.0
# Nodes closer than this many thread radii to another node's cell are refused by default.
MIN_DISTANCE_RADII = 4.0
# The drag's GMRES: relative residual of the evaluations (their error is then far below Newton's ftol).
FORCE_RTOL = 1e-12


def hydrodynamics(scene) -> str | None:
    """The case's [air] hydrodynamics, or None without [air]."""
    return scene.case["air"]["hydrodynamics"] if scene.case.has("air") else None


class SlenderBodyDrag(MatrixFreeTerm):
    """Nonlocal slender-body drag; blocks: RFT's three (inner nodes, tips, spider), then one per node.

    The last block (a node's 3 position DOFs) carries no force and no COO
    values: its Jacobian action is the nonlocal part.
    """

    name = "slender_body"
    description = "slender-body drag of threads and spider with their hydrodynamic interactions (Lighthill)"
    order = 30
    translation_invariant = True
    action_damps = True
    options = {
        "nonlocal": Key("bool", True, "-", "the interactions along and between the threads and with the "
                        "spider (false: RFT and Stokes drag exactly)"),
        "inner": Key("float", 2.0, "edges", "below this distance (in rest edge lengths) a node's cell acts "
                     "as its line of Stokeslets, beyond outer as one point Stokeslet, blended smoothly between",
                     at_least(0.5)),
        "outer": Key("float", 3.0, "edges", "see inner (must exceed it)", at_least(1.0)),
        "min_distance": Key("float", 0.0, "m", "refuse states with a node closer than this to another node's "
                            "cell (0: four thread radii)", non_negative),
    }

    @classmethod
    def left_out(cls, scene):
        choice = hydrodynamics(scene)
        if choice is None:
            return "no [air] section"
        return None if choice == "slender_body" else f"[air] hydrodynamics = \"{choice}\""

    def __init__(self, scene, config=None):
        super().__init__(scene, config)
        case, source = scene.case, scene.case_source
        air, th = case["air"], case["threads"]
        if self.config["outer"] <= self.config["inner"]:
            raise CaseError(source, "plugins.slender_body.outer", f"outer ({self.config['outer']:g}) must exceed "
                            f"inner ({self.config['inner']:g})", "set outer above inner, e.g. inner + 2")
        n_t, n_per, length, radius = scene.n_threads, scene.nodes_per_thread, th["length"], th["radius"]
        dl = length / n_per
        if dl < MIN_CELL_RADII * radius:
            raise CaseError(source, "threads.nodes", f"edges of {dl:.3g} m are shorter than {MIN_CELL_RADII:g} "
                            f"thread radii, where slender-body theory on the nodes does not hold",
                            f"use at most {int(length / (MIN_CELL_RADII * radius))} nodes per thread")
        self.u_air = np.asarray(air["velocity"], dtype=float)
        self.blocks, _, self._compiled = drag_blocks(scene, include_spider=True)
        n = scene.n_nodes
        along = (np.arange(n) - 1) % n_per
        prev = np.where(along == 0, 0, np.arange(n) - 1)
        next_ = np.where(along == n_per - 1, -1, np.arange(n) + 1)
        s = (along + 1) * dl
        prev[0], next_[0], s[0] = -1, -1, 0.0
        self.body_drag = stokes_coefficient(case)   # N s/m
        self.mobility = Mobility(prev, next_, s, s - 0.5 * dl, np.minimum(s + 0.5 * dl, length),
                                 np.full(n, 0.5 * dl), np.full(n, length), air["viscosity"], radius, length, dl,
                                 self.config["inner"], self.config["outer"], hub=0,
                                 hub_first=1 + n_per * np.arange(n_t), hub_length=scene.voronoi_length[0],
                                 body_drag=self.body_drag, nonlocal_=self.config["nonlocal"])
        self.has_action = self.has_action_system = bool(self.config["nonlocal"])
        self.min_distance = self.config["min_distance"] or MIN_DISTANCE_RADII * radius
        self.node_stencils = scene.node_dofs(np.arange(n))
        self.drag_stencils = [scene.node_dofs(nodes).reshape(len(nodes), -1) for nodes, _, _ in self.blocks]
        self.force_guess = None
        self.inner_size = 3 * n if self.has_action else 0   # Newton's unknowns of this term: the drags
        self.inner = None              # the drags (n, 3) in N that Newton gives (set_inner_unknowns), or None
        self.inner_at = None           # (q, F + R (w + D F)) of the last evaluation with given drags
        self.cache = []
        self.last_system = None        # the last action_system handed out
        self.fresh_applications = 0    # its preconditioner's applications where its LU was fresh
        x0 = scene.positions(scene.q0)
        if self.has_action:
            near = self.mobility.near_pairs(x0)
            k = int(np.argmin(near.closest))
            if near.closest[k] < self.min_distance:
                raise CaseError(source, "threads.spacing", f"node {k} starts {near.closest[k]:.3g} m from node "
                                f"{near.closest_node[k]}'s cell, closer than {self.min_distance:g} m", "space the threads "
                                "further apart or set [plugins.slender_body] min_distance")

    def stencils(self):
        return self.drag_stencils + [self.node_stencils]

    def block_has_jacobian(self, index: int) -> bool:
        return index < len(self.blocks)

    def method_note(self):
        if not self.has_action:
            return "slender body: nonlocal = false, RFT and Stokes drag"
        return (f"slender body: drags by GMRES on (I + R D) preconditioned by the near field's LU (cells exact "
                f"within {self.config['inner']:g}-{self.config['outer']:g} edges), the nonlocal Jacobian "
                f"matrix-free")

    def velocities(self, q, step):
        x = np.ascontiguousarray(self.scene.positions(q))
        return x, (x - self.scene.positions(step.q_old)) / step.dt - self.u_air

    def solve(self, q, step):
        """The drags at q (mobility.drag), refusing nodes that come too close to another node's cell."""
        x, w = self.velocities(q, step)
        near = self.mobility.near_pairs(x)
        k = int(np.argmin(near.closest))
        if near.closest[k] < self.min_distance:
            raise RunFailure(f"slender_body: node {k} at {x[k].tolist()} m is {near.closest[k]:.3g} m from node "
                             f"{near.closest_node[k]}'s cell (min_distance {self.min_distance:g} m) at "
                             f"t = {step.t_new:.6g} s. Fix: lower [plugins.slender_body] min_distance, or reduce dt")
        if self.inner is not None:
            # Newton's unknowns: the mobility relation is its equation (inner_residual), not solved here.
            F, mob = self.inner, self.mobility
            t = mob.tangents(x)
            R = mob.resistance(t)
            DF = mob.nonlocal_velocity(x, t, F)
            self.inner_at = (q.copy(), (F + apply_blocks(R, w + DF)).ravel())
            return x, w, F, DF, t, R
        try:
            F, DF, t, R = self.mobility.drag(x, w, self.force_guess, FORCE_RTOL, step.force_atol)
        except ArithmeticError as error:
            raise RunFailure(f"slender_body: {error} at t = {step.t_new:.6g} s. Fix: reduce dt_max, or set "
                             f"[air] hydrodynamics = \"rft\"") from None
        self.force_guess = F
        return x, w, F, DF, t, R

    def inner_unknowns(self, q, step):
        """A start for the drags as Newton's unknowns (flat, N): the last ones solved or given, else solved at q."""
        if self.force_guess is None:
            self.solve(q, step)
        return self.force_guess.ravel().copy()

    def set_inner_unknowns(self, values):
        """Evaluate with these drags (flat, N) instead of solving for them; None: solve again. The last given
        drags stay the start of the next solve."""
        self.inner = None if values is None else np.array(values, dtype=float).reshape(-1, 3)
        if values is not None:
            self.force_guess = self.inner

    def inner_residual(self, q, step):
        """F + R (w + D F) (flat, N) of the given drags at q: zero where they meet the mobility relation."""
        if self.inner_at is None or not np.array_equal(self.inner_at[0], q):
            self.evaluate(q, step, jacobian=False)
        return self.inner_at[1]

    def local_drag(self, x, x_old, dt, u, jacobian):
        """RFT and the body's Stokes drag per block at air velocity u (n, 3) per node: [(F, J or None)]."""
        from gossamer_plugins.rft import kernels as rk

        mob = self.mobility
        out = []
        for nodes, c, heads, tails, dl in self._compiled:
            Fb, Jb = rk.rft_forces(x, x_old, x, nodes, c, heads, tails, dl, float(dt),
                                   np.ascontiguousarray(u[nodes[:, c]]), mob.eta_perp,
                                   mob.eta_par - mob.eta_perp, True, jacobian)
            out.append((Fb, Jb if jacobian else None))
        spider_F, spider_J = out[-1]
        spider_F[0, :3] -= self.body_drag * ((x[0] - x_old[0]) / dt - u[0])
        if jacobian:
            spider_J[0, :3, :3] -= self.body_drag / dt * np.eye(3)
        return out

    def local_product(self, blocks, dq):
        """Per node (n, 3): the blocks' local Jacobians times dq (each node is loaded by one stencil)."""
        from gossamer_plugins.slender_body.kernels import stencil_rows_product

        out = np.zeros((self.scene.n_nodes, 3))
        dq = np.ascontiguousarray(dq, dtype=float)
        for (nodes, c, _, _, _), stencils, (_, J) in zip(self._compiled, self.drag_stencils, blocks):
            stencil_rows_product(J, c, nodes[:, c], stencils, dq, out)
        return out

    def evaluate(self, q, step, jacobian=True):
        """RFT's blocks (F and exact J at the background air velocity), then the rest of the drag per node."""
        x, w, F, DF, t, R = self.solve(q, step)
        x_old = np.ascontiguousarray(self.scene.positions(step.q_old))
        out = self.local_drag(x, x_old, step.dt, np.broadcast_to(self.u_air, x.shape), jacobian)
        if jacobian:
            # The last two states (the stability check alternates two dt at one state).
            self.cache = self.cache[-1:] + [{"q": q.copy(), "q_old": step.q_old.copy(), "dt": step.dt, "x": x,
                                             "t": t, "R": R, "F": F, "DF": DF, "blocks": out,
                                             "induced_blocks": None, "given": self.inner is not None}]
        out.append((F + apply_blocks(R, w), None))    # F - (-R w): the drag beyond RFT's
        return out

    def jacobian_action(self, q, step, dq, rtol=0.0):
        """d(F + R w)/dq dq per node (block 3), the part of the drag's Jacobian that is not RFT's (in COO).

        With J_u the local Jacobian at air velocity u: dF = J_induced dx + z (mobility.drag_action), so
        the action is z + (J_induced - J_background) dx.
        """
        c = self.linearisation(q, step)
        induced = self.local_product(c["induced_blocks"], dq)
        dx = self.scene.positions(dq)
        try:
            z = self.mobility.drag_action(c["x"], c["t"], c["R"], c["F"], induced, dx, max(rtol, FORCE_RTOL))
        except ArithmeticError as error:
            raise RunFailure(f"slender_body: {error} in a Jacobian action at t = {step.t_new:.6g} s") from None
        return [None] * len(self._compiled) + [z + induced - self.local_product(c["blocks"], dq)]

    def linearisation(self, q, step) -> dict:
        """The evaluation at (q, step) (cached) with the local drag at the induced air velocity u_air - D F."""
        c = next((c for c in self.cache if c["dt"] == step.dt and np.array_equal(c["q"], q)
                  and np.array_equal(c["q_old"], step.q_old) and c["given"] == (self.inner is not None)
                  and (self.inner is None or np.array_equal(c["F"], self.inner))), None)
        if c is None:
            self.evaluate(q, step, jacobian=True)
            c = self.cache[-1]
        if c["induced_blocks"] is None:
            x_old = np.ascontiguousarray(self.scene.positions(step.q_old))
            c["induced_blocks"] = self.local_drag(c["x"], x_old, step.dt, self.u_air - c["DF"], True)
        return c

    def action_system(self, q, step):
        """The action with z = dF - J_induced dx as unknowns: (I + R D) z = -R ((dD/dx dx) F + D J_induced dx)."""
        if not self.has_action:
            return None
        c = self.linearisation(q, step)
        last = self.last_system
        if last is not None and last.fresh:
            self.fresh_applications = last.applications
        # The kept near-field LU (the last drag solve's) while the last system's solve on it needed at most
        # STALE_SHARE times the iterations of the last one on a fresh LU (or LU_FRESH_ITERATIONS).
        stale = last is not None and not last.fresh and last.applications > max(
            LU_FRESH_ITERATIONS, STALE_SHARE * self.fresh_applications)
        try:
            lu, fresh = self.mobility.kept_lu(c["x"], c["t"], c["R"], fresh=stale)
        except ArithmeticError as error:
            raise RunFailure(f"slender_body: {error} at t = {step.t_new:.6g} s") from None
        self.last_system = SlenderBodySystem(self, c, lu, fresh)
        return self.last_system


class SlenderBodySystem(ActionSystem):
    """:meth:`SlenderBodyDrag.jacobian_action` with the drag's change beyond the local part, z (n, 3) in N, as
    unknowns: action = z + (J_induced - J_background) dx, constraint Mobility.action_residual, preconditioned
    by the near field's LU ``lu`` (Mobility.kept_lu)."""

    def __init__(self, term: SlenderBodyDrag, linearisation: dict, lu, fresh: bool):
        self.term, self.c, self.lu = term, linearisation, lu
        self.fresh = fresh        # lu is the near field's at this state
        self.applications = 0     # of the preconditioner: the GMRES iterations of a solve, and one
        self.size = 3 * term.scene.n_nodes
        self.scale = term.scene.reference_force
        self.last = (None, None)   # (dq, J_induced dq): a solver asks for action and constraint at one dq

    def induced(self, dq):
        if self.last[0] is not dq:
            self.last = (dq, self.term.local_product(self.c["induced_blocks"], dq))
        return self.last[1]

    def action(self, dq, z):
        term = self.term
        block = z.reshape(-1, 3)
        if dq.any():
            block = block + self.induced(dq) - term.local_product(self.c["blocks"], dq)
        return [None] * len(term._compiled) + [block]

    def constraint(self, dq, z):
        term, c = self.term, self.c
        return term.mobility.action_residual(c["x"], c["t"], c["R"], c["F"], self.induced(dq),
                                             term.scene.positions(dq), z.reshape(-1, 3), self.rtol).ravel()

    def precondition(self, r):
        self.applications += 1
        return self.lu.solve(r)

    def unknowns_change(self, dq, z):
        """dF = z + J_induced dx (flat, N): the drags' change along dq."""
        return (z.reshape(-1, 3) + self.induced(dq)).ravel()

    def predict(self, dq, z):
        """The drags at q + dq to first order, F + dF: the next evaluation's GMRES starts there."""
        self.term.force_guess = self.c["F"] + self.unknowns_change(dq, z).reshape(-1, 3)


@hookimpl
def gossamer_register_forces(registry):
    registry.add_force(SlenderBodyDrag)
