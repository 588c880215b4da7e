"""Direct terminal-state solve: pseudo-transient continuation of backward Euler (docs/terminal.md).

In the far field (E = E0, the field model's ``far_field()``) every force term
is invariant under translation, and the terminal state is a rigid translation
q(t) = q* + V t of the whole network at the spider's velocity V. That motion
is a fixed point of the backward-Euler step (paper, Eq. 8) for *any* dt: with
v_old = V and q_new - q_old = V dt the inertia M/dt^2 (q_new - q_old - dt v_old)
vanishes and what remains is the steady balance

    F(q*, v = V) = 0            (N; drag with v = (q_new - q_old)/dt = V)

The solve marches backward-Euler steps from rest with the existing Newton
solver, dt growing geometrically by switched evolution relaxation,

    dt_{k+1} = dt_k * clip(max(r_{k-1}/r_k, g_k), 1/2, growth_max),  capped at dt_max (s)

with r_k the scaled steady residual |F(q_k, v = V_k)|_inf / F_ref, g_k = 2 if
Newton needed at most the newton rule's target of iterations (else 1), and dt/4
after a failed Newton solve. The first step is ``time.dt_initial``, as in a
march: the first milliseconds (tips 100 um apart repel violently) must be
followed closely, or the threads can fold into a hairpin, which is a steady
state too (the model has no contact). Transients decay by about 1/(1 + lambda dt) per
step, so once dt is far above the slowest relaxation time each step is
nearly a Newton solve of the steady equations. After every accepted step the
whole state is translated so that the spider is back at its start position
(positions stay O(l_t), round-off stays bounded). Converged when

    max_i |v_i - V - omega e_z x r_i| <= tol * s   and   |V_k - V_{k-1}| <= tol * s,
    s = max(|V|, 1e-6 F_ref / (mu n_t l_t))      (m/s)

with omega the best-fit spin about the vertical through the spider (a neutral
mode along which large steps drift by round-off; r_i = x_i - x_0).

(``terminal.tolerance``; the floor keeps a hovering spider, V ~ 0, reachable), or,
where dt cannot grow far enough for that (Newton's tolerance leaves a velocity
mismatch ~ 1/dt), when the steady residual is below 10 ``solver.ftol``, the
mismatch below sqrt(tol) and the spider's velocity change below tol or, since the
velocity of a state balanced only to a steady residual r (in F_ref) is known to
about r |V|, below 10 r. A free march (no escape under way) in which neither the
mismatch nor the steady residual halves over ``terminal.stall_steps`` accepted
steps has stalled and stops (:class:`Stall`).
"""

from __future__ import annotations

import math
import time as clock

import numpy as np

from gossamer.core.errors import CaseError, PluginError, RunFailure
from gossamer.core.force_term import StepContext
from gossamer.drivers.shift_invert import shift_invert
from gossamer.drivers.stall import Stall
from gossamer.drivers.terminal_record import TerminalResult, TerminalTable

ESCAPED = 1e-5  # velocity mismatch below which a state leaving a saddle has settled near the next one
# (or a tenth of the largest mismatch since it left: the unstable motion is over)
# Modes with |Re lambda| <= NEUTRAL_RATE sigma (e-folding over more than 1000 l_t/|V|, longer than the escape
# of terminal.max_steps steps of at most terminal.dt_max can follow), or at least RIGID_SHARE of their norm a
# rigid translation or the rotation about the vertical, are neutral: the stability check leaves them out.
NEUTRAL_RATE = 1e-3
RIGID_SHARE = 0.999
# The stability check's shift, in sigma = |V|/l_t: every unstable mode up to 2 PROBE sigma lies nearer it than
# any stable mode (slow_modes).
PROBE = 100.0
# A balanced state whose spider velocity changes by at most this many steady residuals per step has settled.
SETTLED_RESIDUALS = 10.0
# Shift-invert products the stability check may take before it stops undecided (each is one linear solve).
STABILITY_PRODUCTS = 3000
EASY_GROWTH = 2.0  # least growth of dt after a step Newton solved within the newton rule's target
MARCH = 'or run it in time with time.mode = "march"'


def steady(mismatch: float, change: float, residual: float, tol: float, ftol: float) -> bool:
    """Whether a pseudo-time step ended on the terminal state (module docstring): the velocity mismatch,
    the spider's velocity change (both relative to s), the steady residual r (in F_ref), the terminal
    tolerance and Newton's ftol."""
    rigid = mismatch <= tol
    # Newton's tolerance leaves a shape error ~ ftol W / K_soft, i.e. a mismatch ~ 1/dt: where dt cannot
    # grow far enough, a state whose steady residual is at Newton's tolerance is steady.
    balanced = residual <= 10.0 * ftol and mismatch <= math.sqrt(tol)
    # Balanced only to Newton's tolerance (not rigid), V is known to about r |V|: a change within
    # SETTLED_RESIDUALS r is the noise of that tolerance, not a drift.
    settled = change <= tol or (balanced and not rigid and change <= SETTLED_RESIDUALS * residual)
    return (rigid or balanced) and settled


def check_case(case) -> None:
    """Refuse cases that have no terminal state (no lift, no drag) or cannot translate freely."""
    src = case.source
    if not case.has("field"):
        raise CaseError(src, "field", 'time.mode = "terminal" needs an electric field: without [field] there is '
                        "no lift and no terminal state", f"add a [field] section, {MARCH}")
    if not case.has("charge") or (case["charge"]["total"] == 0.0 and case["spider"]["charge"] == 0.0):
        raise CaseError(src, "charge", 'time.mode = "terminal" needs charge: without it the field lifts nothing '
                        "and there is no terminal state", f"add a [charge] section with total != 0, {MARCH}")
    if not case.has("air"):
        raise CaseError(src, "air", 'time.mode = "terminal" needs air: without drag the spider never reaches a '
                        "terminal velocity", f"add an [air] section, {MARCH}")
    if case["constraints"]["fixed_nodes"]:
        raise CaseError(src, "constraints.fixed_nodes", 'time.mode = "terminal" solves for a network that '
                        "translates freely; held nodes have no terminal velocity", f"remove fixed_nodes, {MARCH}")


def far_field_model(case, registry, model):
    """A uniform field of the case's far-field strength E0 (V/m), replacing its field model."""
    try:
        E0 = float(model.far_field())
    except NotImplementedError:
        raise CaseError(case.source, "field.model", f"field model '{case['field']['model']}' defines no far "
                        "field E0, which the terminal solve needs", f"implement far_field() in the model, {MARCH}") \
            from None
    if "uniform" not in registry.fields:
        raise CaseError(case.source, "field.model", "the terminal solve needs the 'uniform' field model, which is "
                        "not registered", "reinstall gossamer (the built-in plugins provide it)")
    return registry.fields["uniform"]({"E0": E0}, case.source)


def max_turning_angle(scene, q) -> float:
    """Largest angle (deg) between consecutive edges of a thread: near 180 is a hairpin fold."""
    x = scene.positions(q)
    e = x[scene.edge_nodes[:, 1]] - x[scene.edge_nodes[:, 0]]
    t = e / np.linalg.norm(e, axis=1, keepdims=True)
    pair = scene.bend_edges
    if not len(pair):
        return 0.0
    cos = np.einsum("ij,ij->i", t[pair[:, 0]], t[pair[:, 1]])
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))).max())


FOLD_ANGLE = 90.0  # deg: a turn this sharp between two edges is a fold, not a smooth bend


def check_terms(terms, case) -> None:
    """Every active term must be translation invariant (the state is re-centred after each step)."""
    for term in terms:
        if not term.translation_invariant:
            raise CaseError(case.source, f"plugins.{term.name}", f"force term '{term.name}' may depend on the "
                            "absolute position, so the terminal state in the spider's frame is not defined for it",
                            f"leave it out ([plugins] disable), set translation_invariant = True on its class if "
                            f"its force does not depend on position, {MARCH}")


class StabilityUndecided(Exception):
    """The stability check's eigensolver used its STABILITY_PRODUCTS products without converging."""


class TerminalSolver:
    """Pseudo-transient continuation of a Simulation's integrator to its terminal state."""

    def __init__(self, simulation, table: TerminalTable | None = None):
        self.sim = simulation
        self.table = table or TerminalTable(None)
        self.scene, self.assembler, self.integ = simulation.scene, simulation.assembler, simulation.integrator
        self.config = simulation.case["terminal"]
        self.dt_min = simulation.settings.time["dt_min"]
        self.easy_iterations = simulation.settings.time["target_iterations"]
        self.ftol = simulation.settings.solver["ftol"]
        self.anchor = self.scene.q0[:3].copy()
        self.products = 0  # shift-invert products of the last stability check
        self.wall0 = 0.0   # perf_counter at the start of solve (the table's wall_s)
        case, th = simulation.case, simulation.case["threads"]
        self.v_floor = 1e-6 * self.scene.reference_force / (case["air"]["viscosity"] * th["count"] * th["length"])

    def recentre(self) -> None:
        """Translate every node so that the spider is back at its start position."""
        x = self.scene.positions(self.integ.q)  # a view: shifts q in place
        x -= x[0] - self.anchor

    def without_spin(self, dv: np.ndarray) -> np.ndarray:
        """Node velocities relative to the spider's (n_nodes, 3; m/s) less their best-fit rigid
        rotation omega e_z x r about the vertical through the spider: that rotation is a neutral
        mode of the steady equations (damped only by drag ~ C/dt), along which Newton's
        round-off lets a large-dt step drift without changing the state's physics."""
        r = self.scene.positions(self.integ.q) - self.scene.positions(self.integ.q)[0]
        rh2 = float(np.einsum("ij,ij->", r[:, :2], r[:, :2]))
        if rh2 == 0.0:
            return dv
        omega = float(np.sum(r[:, 0] * dv[:, 1] - r[:, 1] * dv[:, 0])) / rh2  # 1/s
        spin = np.zeros_like(dv)
        spin[:, 0], spin[:, 1] = -omega * r[:, 1], omega * r[:, 0]
        return dv - spin

    def take(self, dt: float):
        """One backward-Euler step of dt from the current state, taken if Newton converged (then the state
        is recentred); Newton's record either way."""
        integ = self.integ
        q_new, record, step = integ.attempt(dt)
        if record.accepted:
            for term in integ.terms:
                term.accept_step(q_new, step)
            integ.v = (q_new - integ.q) / dt
            integ.q = q_new
            integ.t += dt
            self.recentre()
        return record

    def velocity_scale(self, V: np.ndarray) -> float:
        """s = max(|V|, the hover floor) (m/s): what the velocity mismatch and change are measured in."""
        return max(float(np.linalg.norm(V)), self.v_floor)

    def velocity_mismatch(self, scale: float) -> float:
        """max_i |v_i - V - omega e_z x r_i| / scale: the nodes' velocities relative to the spider's, less
        their best-fit spin (:meth:`without_spin`)."""
        v = self.scene.positions(self.integ.v)
        dv = self.without_spin(v - v[0])
        return float(np.sqrt(np.einsum("ij,ij->i", dv, dv).max())) / scale

    def add_row(self, res: TerminalResult, row: list) -> None:
        row.append(clock.perf_counter() - self.wall0)
        res.rows.append(row)
        self.table.add(row)

    def rejection(self, record) -> str:
        """Why Newton gave up on a pseudo-time step: its reason, and the error it met if any."""
        error = self.integ.last_error
        return record.reason + (f": {error}" if error else "")

    def uniform_velocity(self, V: np.ndarray) -> np.ndarray:
        """DOF velocity vector with every node moving at V (m/s) and no twist rate."""
        v = np.zeros(self.scene.ndof)
        v[: 3 * self.scene.n_nodes] = np.tile(V, self.scene.n_nodes)
        return v

    def steady_residual(self, V: np.ndarray) -> float:
        """|F(q, v = V)|_inf / F_ref: the backward-Euler residual of a rigid translation at V (inertia 0)."""
        v = self.uniform_velocity(V)
        q = self.integ.q
        return float(np.abs(self.assembler.residual(q, StepContext(self.integ.t, 1.0, q - v, v))).max())

    def solve(self, observe=None) -> TerminalResult:
        """March pseudo-time steps until the network translates rigidly; ``observe(record)`` after each.

        A converged state is then checked for stability (:meth:`growth_rate`); an unstable one is
        left along its slowest unstable mode with dt held below half the mode's time until the motion has
        died down to a tenth of its peak (up to ``terminal.escapes`` times), since backward Euler
        with dt > 2/lambda converges onto a saddle as onto a minimum.
        """
        integ, cfg, res = self.integ, self.config, TerminalResult()
        self.wall0 = clock.perf_counter()
        tol = cfg["tolerance"]
        dt = self.sim.settings.time["dt_initial"]
        dt_cap, t_release, peak = math.inf, 0.0, 0.0
        r_prev = None
        V_prev = integ.v[:3].copy()
        stall = Stall(cfg["stall_steps"])
        for attempt in range(cfg["max_steps"]):
            record = self.take(dt)
            res.newton_iterations += record.iterations
            res.linear_iterations += record.linear_iterations
            res.preconditioner_fallbacks += record.fallback
            if not record.accepted:
                if isinstance(integ.last_error, PluginError):
                    raise integ.last_error  # a broken contract does not heal with a smaller dt
                res.rejected_steps += 1
                res.largest_rejected_dt = max(res.largest_rejected_dt, dt)
                self.add_row(res, [res.steps, integ.t, dt, *integ.v[:3], res.velocity_mismatch,
                                   res.velocity_change, res.steady_residual, record.iterations,
                                   record.linear_iterations, record.residual, 1, self.rejection(record)])
                dt /= 4.0
                if dt < self.dt_min:
                    cause = f" ({integ.last_error})" if integ.last_error else ""
                    res.message = (f"terminal solve failed: Newton did not converge even with pseudo-time step "
                                   f"dt={dt * 4:.3g} s ({record.reason}, scaled residual {record.residual:.3g})"
                                   f"{cause}; reached velocity mismatch {res.velocity_mismatch:.3g} and steady "
                                   f"residual {res.steady_residual:.3g}. Fix: lower time.dt_initial or "
                                   f"terminal.growth_max, or raise solver.max_iterations")
                    return res
                continue
            res.steps += 1
            res.pseudo_time = integ.t
            res.dt_min_used, res.dt_max_used = min(res.dt_min_used, dt), max(res.dt_max_used, dt)
            res.last_residual = record.residual

            V = integ.v[:3].copy()
            scale = self.velocity_scale(V)
            res.velocity_mismatch = self.velocity_mismatch(scale)
            res.velocity_change = float(np.linalg.norm(V - V_prev)) / scale
            res.steady_residual = self.steady_residual(V)
            res.velocity_scale = scale
            V_prev = V
            self.add_row(res, [res.steps, integ.t, dt, *V, res.velocity_mismatch, res.velocity_change,
                               res.steady_residual, record.iterations, record.linear_iterations, record.residual,
                               0, ""])
            if observe is not None:
                observe(record)
            peak = max(peak, res.velocity_mismatch)
            if integ.t >= t_release and res.velocity_mismatch <= max(ESCAPED, 0.1 * peak):
                if dt_cap < math.inf:
                    stall = Stall(cfg["stall_steps"])  # a new free march, from the escape's end
                dt_cap = math.inf  # past the unstable motion, settling near the next state: converge onto it
            if steady(res.velocity_mismatch, res.velocity_change, res.steady_residual, tol, self.ftol) \
                    and dt_cap == math.inf:
                res.converged = True
                res.message = (f"terminal state after {res.steps} pseudo-time steps: velocity mismatch "
                               f"{res.velocity_mismatch:.2e}, change {res.velocity_change:.2e} "
                               f"(tolerance {tol:g}), steady residual {res.steady_residual:.2e}")
                if not cfg["stability"]:
                    return res
                try:
                    growth, mode, marginal = self.growth_rate(V)
                except StabilityUndecided:
                    res.stability_products += self.products
                    res.growth_rate = res.stable = None   # not the state escaped before, if any
                    res.message += (f"; stability not determined: the check's eigensolver did not converge in "
                                    f"{self.products} shift-invert products (terminal.stability = false skips "
                                    f"the check; a march from this state shows whether it holds)")
                    return res
                res.stability_products += self.products
                res.growth_rate, res.stable = growth, growth <= 0.0
                if res.stable:
                    res.message += (f"; stable (slowest modes checked, largest growth rate {growth:.2e} 1/s"
                                    + (f"; {marginal} marginal mode(s), |growth rate| <= {NEUTRAL_RATE:g} |V|/l_t"
                                       if marginal else "") + ")")
                    return res
                if res.escapes >= cfg["escapes"]:
                    res.message += (f"; UNSTABLE (growth rate {growth:.3g} 1/s) after {res.escapes} escapes "
                                    f"(terminal.escapes)")
                    return res
                # Leave the saddle along its unstable mode, following it in (pseudo-)time.
                res.escapes += 1
                res.converged = False
                rate = mode[0]
                self.perturb(mode)
                dt, dt_cap, t_release, peak = 0.1 / rate, 0.5 / rate, integ.t + 5.0 / rate, 0.0
                r_prev = None
                continue
            if dt_cap == math.inf and stall.stalled(integ.t, dt, V[2], res.velocity_mismatch,
                                                     res.steady_residual, self.scene.reference_length / scale):
                res.stalled, res.stall_window = True, stall.ranges()
                res.message = stall.message()
                return res
            r = max(res.steady_residual, np.finfo(float).tiny)
            ser = cfg["growth_max"] if r_prev is None else r_prev / r
            easy = EASY_GROWTH if record.iterations <= self.easy_iterations else 1.0
            ratio = float(np.clip(max(ser, easy), 0.5, cfg["growth_max"]))
            r_prev = r
            dt = min(dt * ratio, cfg["dt_max"], dt_cap)
        res.message = (f"terminal solve did not converge in terminal.max_steps={cfg['max_steps']} pseudo-time "
                       f"steps: velocity mismatch {res.velocity_mismatch:.3g}, change {res.velocity_change:.3g} "
                       f"(tolerance {tol:g}), steady residual {res.steady_residual:.3g}, last dt {dt:.3g} s. "
                       f"Fix: raise terminal.max_steps or terminal.growth_max, or loosen terminal.tolerance")
        return res

    def growth_rate(self, V: np.ndarray, k: int = 12) -> tuple[float, tuple | None, int]:
        """Largest growth rate (1/s) among the modes of :meth:`slow_modes`, the mode to escape along, and how
        many modes other than the rigid motions are marginal (|Re lambda| <= NEUTRAL_RATE sigma).

        The escape follows the slowest unstable mode: steps of half its time let it grow, while backward
        Euler damps the faster ones (lambda dt > 2), and the cone's opening runs at its pace (:meth:`solve`).
        Neutral modes are left out: the rigid translations and the rotation about the vertical
        (lambda = 0), recognised by their shape (:meth:`rigid_share`), since the state is balanced only
        to its steady residual, which moves the rotation's computed lambda off zero (measured: 1.2e-6
        sigma at a residual of 5e-9 F_ref), and marginal modes, by their size: soft rearrangements of the
        tips whose computed lambda changes sign from state to state at 1e-4 sigma, whose growth no
        escape could follow. Returns (0, None, marginal) when all are stable; the mode is (rate, position
        rows, shape).
        """
        lam, X, pos, sigma = self.slow_modes(V, k)
        rigid = self.rigid_share(X, pos) >= RIGID_SHARE
        small = np.abs(lam.real) <= NEUTRAL_RATE * sigma
        marginal = int(np.count_nonzero(small & ~rigid))
        unstable = ~small & ~rigid & (lam.real > 0.0)
        if not unstable.any():
            return 0.0, None, marginal
        rates = np.where(unstable, lam.real, np.inf)
        slowest = int(np.argmin(rates))
        return float(lam[unstable].real.max()), (float(rates[slowest]), pos, np.real(X[:, slowest])), marginal

    def rigid_share(self, X: np.ndarray, pos: np.ndarray) -> np.ndarray:
        """Share of each mode (column of X, on the free position DOFs ``pos``) that is a rigid motion.

        |P x| / |x| with P the orthogonal projector on the rigid translations and the rotation
        e_z x (x_i - x_0) about the vertical through the spider: 1 for a neutral mode.
        """
        free = self.assembler.free
        r = self.scene.positions(self.integ.q) - self.scene.positions(self.integ.q)[0]
        motions = []
        for direction in [*np.eye(3), None]:
            d = np.zeros(self.scene.ndof)
            self.scene.positions(d)[:] = np.cross([0.0, 0.0, 1.0], r) if direction is None else direction
            motions.append(d[free][pos])
        basis, _ = np.linalg.qr(np.stack(motions, axis=1))
        norms = np.linalg.norm(X, axis=0)
        return np.linalg.norm(basis.conj().T @ X, axis=0) / np.where(norms > 0.0, norms, 1.0)

    def slow_modes(self, V: np.ndarray, k: int = 12, shift: float = PROBE):
        """The k eigenvalues lambda (1/s) of C d(delta)/dt = -K delta nearest s = ``shift`` sigma, sigma = |V|/l_t.

        K = -dF/dq and C = -dF/dv (positions only, scaled rows) come from the assembled
        backward-Euler Jacobian J(dt) = M/dt^2 + C/dt + K at dt = 1 and 1/2 s with v = V,
        plus the matrix-free terms' actions (:mod:`gossamer.drivers.shift_invert`). Shift-invert:
        (K + s C)^-1 C x = x / (s - lambda). A stable mode (Re lambda < 0) lies
        further than s from s, so the unstable modes up to 2 s come first, then the neutral ones.
        Returns (lambda, eigenvectors, position rows, sigma).
        """
        import scipy.sparse as sp
        from scipy.sparse.linalg import LinearOperator, eigs

        asm, q, integ = self.assembler, self.integ.q, self.integ
        v = self.uniform_velocity(V)
        pos = np.flatnonzero(self.scene.position_dof[asm.free])
        n = pos.size
        sigma = self.velocity_scale(V) / self.scene.reference_length
        if n < 4:
            return np.zeros(0), np.zeros((n, 0)), pos, sigma
        s = shift * sigma

        def context(dt):
            return StepContext(integ.t, dt, q - dt * v, v)

        def jacobian(dt):
            _, values = asm.residual_and_jacobian(q, context(dt))
            return asm.jacobian_matrix(values)[pos][:, pos]

        mass = sp.diags((asm.inertia_mass / asm.row_scale[asm.free])[pos])
        A1, A2 = jacobian(1.0) - mass, jacobian(0.5) - 4.0 * mass
        C, K = (A2 - A1).tocsc(), (2.0 * A1 - A2).tocsc()
        inverse, size = shift_invert(asm, q, context, s, C, K, pos)
        self.products = 0
        every, began = self.sim.case["output"]["progress"], clock.perf_counter()
        said = [began]

        def product(x):
            if self.products >= STABILITY_PRODUCTS:
                raise StabilityUndecided
            self.products += 1
            now = clock.perf_counter()
            if every and now - said[0] >= every:
                said[0] = now
                self.sim.say(f"stability check: {self.products} shift-invert products in {now - began:.0f} s "
                             f"(at most {STABILITY_PRODUCTS})")
            return inverse.matvec(x)

        op = LinearOperator((size, size), matvec=product, dtype=float)
        # A fixed start vector: ARPACK's own random one follows the process's earlier calls, so that which of
        # two degenerate unstable modes is left (and the state the solve ends on) depended on the cases before.
        start = np.concatenate([np.random.default_rng(0).standard_normal(n), np.zeros(size - n)])
        theta, X = eigs(op, k=min(k, n - 2), which="LM", tol=1e-8 if asm.matrix_free else 1e-10, maxiter=20 * n,
                        v0=start)
        X = X[:n]
        return s - 1.0 / theta, X, pos, sigma

    def perturb(self, mode) -> None:
        """Displace the nodes along an unstable mode (rate, rows, shape), the largest node moving 1e-3 l_t."""
        _, pos, x = mode
        d = np.zeros(self.scene.ndof)
        d[self.assembler.free[pos]] = x
        nodes = self.scene.positions(d)
        nodes -= nodes[0]
        peak = np.sqrt(np.einsum("ij,ij->i", nodes, nodes).max())
        self.scene.positions(self.integ.q)[:] += 1e-3 * self.scene.reference_length * nodes / peak


def terminal_start(case) -> tuple[str, str]:
    """(where the pseudo-time march starts, why): ``terminal.start`` resolved; "rest", "local_drag" or "march"."""
    given = case["terminal"]["start"]
    local = case["air"]["hydrodynamics"] == "rft"
    if given == "auto":
        if local:
            return "rest", "auto: the case's start state"
        return "local_drag", ("auto: a non-local drag starts from the terminal state with RFT drag, an open cone, "
                              "not from the start bundle, where every node has every thread within its near-pair "
                              "distance")
    if given == "local_drag" and local:
        return "rest", "terminal.start = local_drag, and the case's drag is local already"
    if given == "march":
        return given, (f"terminal.start = march: the state of a march of {case['terminal']['march_time']:g} s "
                       f"from the case's start state, in the far field")
    return given, f"terminal.start = {given}"


def start_state(sim, start: str) -> dict:
    """Bring ``sim`` to where its terminal solve starts (:func:`terminal_start`); the start's statistics."""
    if start == "local_drag":
        return start_from_local_drag(sim)
    if start == "march":
        return start_from_march(sim)
    return {}


def start_from_march(sim) -> dict:
    """March ``sim`` from its state for ``terminal.march_time`` seconds in its (far) field, then translate
    it so that the spider is back at its start position and set the clock back to zero.

    Returns the start's statistics (``start_*``). A step that fails ends the march where it is
    (``start_converged`` false, the message says why): the solve starts from the last state reached.
    """
    from gossamer.solve.stepping import StepFailure

    integ, march_time = sim.integrator, sim.case["terminal"]["march_time"]
    wall0, steps, newton, message = clock.perf_counter(), 0, 0, ""
    try:
        while integ.t < march_time * (1.0 - 1e-12):
            record, _ = integ.advance(march_time - integ.t)
            steps, newton = steps + 1, newton + record.iterations
    except (StepFailure, RunFailure, PluginError) as error:
        message = str(error)
    reached = integ.t
    x = sim.scene.positions(integ.q)   # a view: shifts q in place
    x -= x[0] - sim.scene.positions(sim.scene.q0)[0]
    integ.t = 0.0
    return {"start_converged": not message, "start_steps": steps, "start_newton_iterations": newton,
            "start_wall_time": clock.perf_counter() - wall0, "start_time": reached,
            "start_message": message or f"marched {reached:g} s"}


def start_from_local_drag(sim) -> dict:
    """Solve ``sim``'s case with RFT drag for its terminal state and start ``sim`` from it.

    The state (positions, twist angles, velocity V of every node) and the terms' internal state (the
    rods' reference frames) are taken over. Returns the start's statistics (``start_*``); where the local
    solve does not converge, ``sim`` keeps its start state (``start_converged`` false).
    """
    import copy

    from gossamer.core.case import Case
    from gossamer.drivers.simulation import Simulation

    data = copy.deepcopy(sim.case.data)
    data["air"]["hydrodynamics"] = "rft"
    local = Simulation(Case(data, sim.case.source, sim.case.base_dir), None, manager=sim.manager, echo=False)
    wall0 = clock.perf_counter()
    try:
        result = TerminalSolver(local).solve()
    except (RunFailure, PluginError) as error:
        result = TerminalResult(message=str(error))
    started = {"start_converged": result.converged, "start_steps": result.steps,
               "start_newton_iterations": result.newton_iterations,
               "start_wall_time": clock.perf_counter() - wall0, "start_message": result.message}
    if result.converged:
        sim.integrator.q[:] = local.integrator.q
        sim.integrator.v[:] = local.integrator.v
        states = {term.name: term.state() for term in local.terms}
        for term in sim.terms:
            if term.name in states and states[term.name]:
                term.restore({k: np.array(v, copy=True) for k, v in states[term.name].items()})
    local.solver.destroy()
    return started


def run_terminal(sim) -> dict:
    """Solve ``sim``'s case for its terminal state; write case.toml, terminal.csv, summary.json and a frame."""
    from gossamer.io.files import write_atomic, write_json
    from gossamer.io.vtk import SeriesWriter
    from gossamer.core.observables import ShapeTracker

    case, scene, integ, out = sim.case, sim.scene, sim.integrator, sim.out_dir
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        write_atomic(out / "case.toml", case.to_toml())
    sim.say(sim.describe() + f"\nterminal solve in the far field E0 = {scene.field_model.far_field():g} V/m "
            f"(uniform), tolerance {case['terminal']['tolerance']:g}")
    wall0, cpu0 = clock.perf_counter(), clock.process_time()
    start, why = terminal_start(case)
    sim.say(f"terminal start: {start} ({why})")
    started = start_state(sim, start)
    if started:
        start_message = started.pop("start_message")
        if start == "march":
            sim.say(f"terminal start: the state of the march after {started['start_steps']} steps to "
                    f"t = {started['start_time']:.6g} s, {started['start_wall_time']:.3g} s"
                    + ("" if started["start_converged"] else f"; the march stopped there: {start_message}"))
        else:
            sim.say(f"terminal start: the local-drag state after {started['start_steps']} pseudo-time steps, "
                    f"{started['start_wall_time']:.3g} s" if started["start_converged"] else
                    f"terminal start: the local-drag solve did not converge ({start_message}); the solve starts "
                    f"from the case's start state")
    table = TerminalTable(None if out is None else out / "terminal.csv")
    solver = TerminalSolver(sim, table)
    progress_every, last, count = case["output"]["progress"], [wall0], [0]

    def observe(record):
        sim.step_done(record)
        count[0] += 1
        now = clock.perf_counter()
        if progress_every and now - last[0] >= progress_every:
            last[0] = now
            sim.say(f"pseudo-step {count[0]}  dt={record.dt:.3g} s  newton={record.iterations}  "
                    f"vz={integ.v[2]:.6g} m/s")

    try:
        result = solver.solve(observe)
    except (RunFailure, PluginError) as error:
        result = TerminalResult(message=f"terminal solve failed: {error}")
    finally:
        table.close()
    status = "finished" if result.converged else "failed"
    sim.say(result.message if result.converged else f"run failed: {result.message}")

    shape = ShapeTracker(scene)
    shape.update(0.0, integ.q)
    shape.min_distance_time = None  # the terminal shape, not a time
    dt_ref = 1.0  # s: the velocity (q - q_old)/dt of the output context is V whatever dt
    steady = {"steady": result.converged, "terminal_velocity": float(integ.v[2]), "steady_time": None}
    if out is not None and case["output"]["vtk"]:
        SeriesWriter(out).write(scene, integ.q, integ.v, integ.t, sim.frame_data(dt_ref))
    stats = {"steps": result.steps, "rejected_steps": result.rejected_steps,
             "newton_iterations": result.newton_iterations, "linear_iterations": result.linear_iterations,
             "preconditioner_fallbacks": result.preconditioner_fallbacks,
             "dt_min_used": None if math.isinf(result.dt_min_used) else result.dt_min_used,
             "dt_max_used": result.dt_max_used, "largest_rejected_dt": result.largest_rejected_dt,
             "last_residual": result.last_residual}
    summary = {
        **sim.summary_head(status, result.message, "terminal"),
        "t_end": integ.t,
        "t_end_requested": None,
        **stats,
        "wall_time": clock.perf_counter() - wall0,
        "cpu_time": clock.process_time() - cpu0,
        "resumed": False,
        "final_position": integ.q[:3].tolist(),
        "final_velocity": integ.v[:3].tolist(),
        "reference_force": scene.reference_force,
        "terminal": {**result.summary(case["terminal"]["tolerance"]), "start": start, **started},
        **sim.observables(None, None, dt_ref, shape, steady=steady),
    }
    turning = max_turning_angle(scene, integ.q)
    summary["terminal"]["max_turning_angle"] = turning
    if turning > FOLD_ANGLE:
        summary["warnings"].append(
            f"the terminal shape has a fold: two edges of a thread meet at {turning:.0f} deg; with no contact "
            f"model a folded thread is a steady state too, but not the one a march from rest reaches. Fix: lower "
            f"time.dt_initial or terminal.growth_max, or check against a march")
    if result.converged and result.stable is None and case["terminal"]["stability"]:
        summary["warnings"].append("the terminal state's stability was not determined (the message says why)")
    for warning in summary["warnings"]:
        sim.say(f"warning: {warning}")
    sim.spider_track = [(0.0, float(integ.q[2]), 0.0), (integ.t, float(integ.q[2]), float(integ.v[2]))]
    if out is not None:
        write_json(out / "summary.json", summary)
    sim.solver.destroy()
    return summary
