"""Slender-body drag (gossamer_plugins.slender_body; docs/hydrodynamics.md) against an independent model.

The reference is tests/reference/lighthill.py: Lighthill's integral equation for straight parallel threads by
a panel method on 1,000 equal panels with exact panel integrals, sharing no code with the production kernels.
Its own error: 1,000 against 2,000 panels move the total drag by 2.6e-5 (axial) and 2.3e-5 (normal), far
below the node model's.

Measured (the bounds below are about 1.3 times these):
- an isolated thread's total drag errs by -0.0182 / -0.0075 / -0.0016 % (axial) and -0.0159 / -0.0064 /
  -0.0013 % (normal) at N_t = 50 / 100 / 200, each doubling dividing the error by 2.4 to 4.9. With the end
  cells' mobility taken at their end point instead of as their mean it erred by 1.71 / 0.85 / 0.43 % (axial)
  and 1.42 / 0.70 / 0.34 % (normal), first order in 1/N_t;
- the panel model lies 0.12 % (axial) and 0.10 % (normal) from the cylinder asymptotics, whose own remainder
  is O(1/ln(2L/a)^2) = 0.44 %;
- two parallel threads 5 cm, 1 cm and 1 mm apart along, across and normal to their plane: the drag of a pair
  over an isolated thread's (the interaction, 0.68-0.89) to 9.3e-4 at N_t = 100 and 5.2e-4 at N_t = 200, the
  largest at 1 mm (at 5 cm, 2.6e-5 and 6.6e-6): there the near field's cells, 5 and 2.5 mm long, meet the
  other thread's;
- the blend distances (inner, outer) = (1, 1.5), (2, 3), (4, 6) edges change the total drag by at most
  7.4e-4 at N_t = 200 with threads 1 mm apart.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from gossamer import CaseError, RunFailure, build_scene, case_from_dict
from gossamer.testing import check_term, step_context
from gossamer_plugins.slender_body.mobility import Mobility
from gossamer_plugins.slender_body.term import SlenderBodyDrag
from reference.lighthill import drag_per_thread

L, A, MU = 0.5, 300e-9, 18.37e-6          # the paper's thread length (m), radius (m) and air viscosity (Pa s)
PANELS = 1000
AXES = {"axial": 2, "normal": 0, "binormal": 1}


def filaments(nodes: int, separation: float | None = None, inner: float = 2.0, outer: float = 3.0):
    """Free straight threads of N_t edges along e_z (one, or two side by side along e_x): (mobility, x, n)."""
    count = 1 if separation is None else 2
    n = nodes + 1
    s1 = np.linspace(0.0, L, n)
    dl = L / nodes
    s = np.tile(s1, count)
    local = np.arange(count * n) % n
    index = np.arange(count * n)
    prev = np.where(local == 0, -1, index - 1)
    nxt = np.where(local == n - 1, -1, index + 1)
    lo, hi = np.maximum(s - dl / 2, 0.0), np.minimum(s + dl / 2, L)
    mobility = Mobility(prev, nxt, s, lo, hi, np.zeros(count * n), np.full(count * n, L), MU, A, L, dl,
                        inner, outer)
    x = np.zeros((count * n, 3))
    x[:, 2] = s
    if separation is not None:
        x[n:, 0] = separation
    return mobility, x, n


def node_drag(direction: str, nodes: int, separation: float | None = None, **blend) -> float:
    """Total drag (N) on the first thread moving at 1 m/s along ``direction``, by the production model."""
    mobility, x, n = filaments(nodes, separation, **blend)
    w = np.zeros_like(x)
    w[:, AXES[direction]] = 1.0
    F = mobility.drag(x, w)[0]
    return float(-F[:n, AXES[direction]].sum())


def isolated_errors(direction: str, counts=(50, 100, 200)) -> list[float]:
    """The isolated thread's relative drag error against the panel model, per N_t."""
    reference = drag_per_thread(direction, L, A, MU, PANELS)
    return [node_drag(direction, N) / reference - 1.0 for N in counts]


def cylinder_asymptote(direction: str) -> float:
    """Slender-body asymptotics of a cylinder (Cox 1970; Batchelor 1970), drag (N) at 1 m/s.

    axial 2 pi mu L/(ln(2L/a) - 3/2), normal 4 pi mu L/(ln(2L/a) - 1/2), to relative O(1/ln(2L/a)^2).
    """
    log = math.log(2 * L / A)
    return 2 * math.pi * MU * L / (log - 1.5) if direction == "axial" else 4 * math.pi * MU * L / (log - 0.5)


def interaction_errors(direction: str, separation: float, counts=(100, 200)) -> tuple[float, list[float]]:
    """(the panel model's drag of a pair over an isolated thread's, the node model's error in it per N_t)."""
    ratio = drag_per_thread(direction, L, A, MU, PANELS, separation) / drag_per_thread(direction, L, A, MU, PANELS)
    errors = [node_drag(direction, N, separation) / node_drag(direction, N) / ratio - 1.0 for N in counts]
    return ratio, errors


@pytest.mark.parametrize("direction", ["axial", "normal"])
def test_an_isolated_thread_converges_to_the_integral_equation(direction):
    errors = isolated_errors(direction)
    assert abs(errors[0]) < 2.4e-4 and abs(errors[1]) < 1e-4 and abs(errors[2]) < 2.1e-5
    for coarse, fine in zip(errors, errors[1:]):
        assert coarse / fine > 2.3                       # at least first order in 1/N_t, on the way to second


@pytest.mark.parametrize("direction", ["axial", "normal"])
def test_the_integral_equation_matches_the_cylinder_asymptotics(direction):
    epsilon = 1.0 / math.log(2 * L / A)
    assert abs(drag_per_thread(direction, L, A, MU, PANELS) / cylinder_asymptote(direction) - 1.0) < epsilon ** 2


@pytest.mark.parametrize("separation", [0.05, 0.01, 0.001])
@pytest.mark.parametrize("direction", ["axial", "normal", "binormal"])
def test_two_parallel_threads_interact_as_the_integral_equation_says(direction, separation):
    ratio, errors = interaction_errors(direction, separation)
    assert ratio < 0.9                                 # each thread shields the other
    assert abs(errors[0]) < 1.2e-3 and abs(errors[1]) < 6.7e-4


def test_the_blend_distances_change_the_drag_by_little():
    drags = [node_drag("axial", 200, 0.001, inner=i, outer=o) for i, o in ((1, 1.5), (2, 3), (4, 6))]
    assert max(drags) / min(drags) - 1.0 < 1e-3


# Newton's GMRES with the drag's inner solve nested in every action (the default iterates on the drags'
# unknowns beside the displacements: test_newtons_linear_solves_iterate_on_the_drags_unknowns_...).
NESTED = {"solver": {"petsc": {"ksp_type": "gmres"}}}


def term_case(**air):
    return {"threads": {"count": 3, "nodes": 12, "length": 0.5, "spacing": 5e-3},
            "air": {"hydrodynamics": "slender_body", **air}, "charge": {"total": 2.5e-9}}


@pytest.mark.parametrize("air", [{}, {"velocity": [0.1, 0.0, 0.3]}])
def test_the_slender_body_jacobian_is_exact(air):
    """COO blocks (RFT and Stokes) and the matrix-free nonlocal action against finite differences."""
    reports = check_term(SlenderBodyDrag, term_case(**air))
    nonlocal_block = [r for _, r in reports if r.block == 3]
    assert nonlocal_block and all(r.scale > 0 for r in nonlocal_block)   # the action is not trivially zero


def test_the_slender_body_action_system_gives_its_jacobian_action_and_a_wrong_one_is_caught():
    """The action with the mobility's unknowns (action_system: z from its constraint, by GMRES to 1e-12)
    against the nested jacobian_action on the checker's three states: measured 2.4e-14 to 4.8e-14 apart
    (both solve the same system to 1e-12). A system whose action leaves out the local part J_induced - J_background
    (a few per cent of the action here) fails check_term."""
    from gossamer.testing import action_system_error, perturbed_states
    from gossamer_plugins.slender_body.term import SlenderBodySystem

    scene = build_scene(case_from_dict(term_case()))
    for k, kind in enumerate(("straight", "bent", "twisted")):
        term = SlenderBodyDrag(scene)
        q = perturbed_states(scene, kind, seed=k)
        assert action_system_error(term, q, step_context(scene, q)) < 5e-13

    class WithoutLocal(SlenderBodySystem):
        def action(self, dq, z):
            return [None] * len(self.term._compiled) + [z.reshape(-1, 3)]

    class Wrong(SlenderBodyDrag):
        def action_system(self, q, step):
            system = super().action_system(q, step)
            system.__class__ = WithoutLocal
            return system

    with pytest.raises(AssertionError, match="action_system differs"):
        check_term(Wrong, term_case())


def test_the_near_pairs_derivative_is_the_derivative_of_their_closed_forms():
    """kernels.pair_derivatives (forward mode through the half edges' closed forms and the blend) against
    central differences of the same pairs' velocity (pair_matrices and apply_pairs, the evaluation's path),
    about a bent 3-thread state with a hub, where pairs lie within inner, in the blend and on both sides
    of a half edge's foot point. They agree to 8.8e-10 of the largest entry, the differences' rounding
    (1e-16 / 1e-7); leaving out the blend's derivative moves it to 6e-4."""
    from gossamer_plugins.slender_body.kernels import apply_pairs, pair_derivatives, pair_matrices

    term = SlenderBodyDrag(build_scene(case_from_dict(term_case())))
    mob = term.mobility
    rng = np.random.default_rng(3)
    edge = mob.outer / 3.0
    x = term.scene.positions(term.scene.q0) + 0.3 * edge * rng.standard_normal((mob.n, 3))
    near = mob.near_pairs(x)
    r = np.linalg.norm(x[near.target] - x[near.source], axis=1)
    assert near.target.size > 3 * mob.n and np.any((r > mob.inner) & (r < mob.outer)) and np.any(r < mob.inner)
    F, dx = rng.standard_normal((mob.n, 3)), rng.standard_normal((mob.n, 3))

    def near_velocity(y):
        W, distance = np.empty_like(near.W), np.empty(near.target.size)
        pair_matrices(np.ascontiguousarray(y), near.target, near.source, mob.neighbours, mob.share, mob.inner,
                      mob.outer, W, distance)
        out = np.zeros((mob.n, 3))
        apply_pairs(near.start, near.source, W, F, out)
        return out

    h = 1e-7 * edge
    numeric = (near_velocity(x + h * dx) - near_velocity(x - h * dx)) / (2.0 * h)
    analytic = np.zeros((mob.n, 3))
    pair_derivatives(x, dx, near.start, near.source, mob.neighbours, mob.share, mob.inner, mob.outer, F, analytic)
    assert np.abs(analytic - numeric).max() <= 1e-8 * np.abs(numeric).max()


def test_the_tangents_derivative_is_the_derivative_of_the_tangents():
    """Mobility.tangents(x, dx) (kernels.node_tangents) against central differences of the tangents, about
    the bent 3-thread state with a hub of the test above: within 3e-9 of the largest entry (measured
    8.2e-10, the differences' rounding); the tangents are unit vectors to round-off."""
    term = SlenderBodyDrag(build_scene(case_from_dict(term_case())))
    mob = term.mobility
    rng = np.random.default_rng(5)
    x = term.scene.positions(term.scene.q0) + 0.3 * mob.outer / 3.0 * rng.standard_normal((mob.n, 3))
    dx = rng.standard_normal((mob.n, 3))
    t, dt = mob.tangents(x, dx)
    h = 1e-7 * mob.outer / 3.0
    numeric = (mob.tangents(x + h * dx) - mob.tangents(x - h * dx)) / (2.0 * h)
    assert np.abs(dt - numeric).max() <= 3e-9 * np.abs(numeric).max()
    assert np.abs(np.linalg.norm(t, axis=1) - 1.0).max() <= 4 * np.finfo(float).eps


def test_gmres_relaxes_the_drags_action_as_its_residual_falls_and_ends_where_exact_actions_do(monkeypatch):
    """Inexact Krylov (NewtonSolver.relaxed_action_rtol): within each GMRES solve the slender-body action is
    asked for ACTION_SHARE x ksp_rtol first and for up to RELAX_MAX times that as GMRES's residual falls.
    A march of 0.02 s ends where the same march with every action at the first tolerance does: both are
    converged Newton solves, 7.3e-12 m apart here; the bound is 2e-11 l_t (1e-11 m). The point Stokeslets
    stay in double precision here (test_single_precision_actions_end_where_double_precision_ones_do)."""
    import gossamer.solve.newton as newton
    import gossamer_plugins.slender_body.mobility as mob
    from gossamer.drivers.simulation import Simulation

    monkeypatch.setattr(mob, "SINGLE_RTOL", np.inf)

    asked = []
    action = SlenderBodyDrag.jacobian_action

    def recording(self, q, step, dq, rtol=0.0):
        asked.append(rtol)
        return action(self, q, step, dq, rtol)

    monkeypatch.setattr(SlenderBodyDrag, "jacobian_action", recording)
    raw = {**term_case(), "time": {"t_end": 0.02}, "output": {"vtk": False, "progress": 0.0}, **NESTED}
    relaxed = Simulation(case_from_dict(raw), None, echo=False)
    assert relaxed.run()["status"] == "finished"
    base = relaxed.solver.action_rtol
    assert min(asked) == base and 10.0 * base < max(asked) <= newton.RELAX_MAX * base
    monkeypatch.setattr(newton, "RELAX_MAX", 1.0)
    asked.clear()
    exact = Simulation(case_from_dict(raw), None, echo=False)
    assert exact.run()["status"] == "finished" and set(asked) == {base}
    gap = np.abs(relaxed.integrator.q - exact.integrator.q).max()
    assert gap <= 2e-11 * L


def test_without_the_nonlocal_part_it_is_rft_and_stokes_drag():
    case = term_case(velocity=[0.05, 0.0, 0.2])
    scene = build_scene(case_from_dict(case))
    rng = np.random.default_rng(3)
    q = scene.q0.copy()
    q[: 3 * scene.n_nodes] += 1e-3 * rng.normal(size=3 * scene.n_nodes)
    step = step_context(scene, q)
    from gossamer_plugins.rft.term import RFTDrag
    from gossamer_plugins.stokes_drag import StokesDrag

    local_case = case_from_dict({**case, "air": {"velocity": [0.05, 0.0, 0.2]}})
    local_scene = build_scene(local_case)
    expected = np.zeros(scene.ndof)
    for term in (RFTDrag(local_scene), StokesDrag(local_scene)):
        for idx, (F, _) in zip(term.stencils(), term.evaluate(q, step, jacobian=False)):
            np.add.at(expected, idx, F)
    term = SlenderBodyDrag(scene, {"nonlocal": False})
    got = np.zeros(scene.ndof)
    for idx, (F, _) in zip(term.stencils(), term.evaluate(q, step, jacobian=False)):
        np.add.at(got, idx, F)
    assert np.abs(got - expected).max() <= 1e-14 * np.abs(expected).max()
    assert not term.has_action


def test_the_local_terms_sit_out_under_slender_body():
    from gossamer.drivers.simulation import Simulation

    sim = Simulation(case_from_dict(term_case()), None, echo=False)
    names = [t.name for t in sim.terms]
    assert "slender_body" in names and "rft_drag" not in names and "stokes_drag" not in names


def test_an_unknown_hydrodynamics_is_refused_naming_the_choices():
    with pytest.raises(CaseError) as caught:
        case_from_dict({"air": {"hydrodynamics": "sbt"}})
    assert "air.hydrodynamics" in str(caught.value) and "slender_body" in str(caught.value)


@pytest.mark.parametrize("threads, key", [
    ({"spacing": 1e-6}, "threads.spacing"),              # 3.3 radii apart at the start
    ({"radius": 1e-3, "nodes": 100}, "threads.nodes"),    # 5 mm edges on a 1 mm thread: not slender per node
])
def test_scenes_it_cannot_represent_are_refused(threads, key):
    case = term_case()
    case["threads"].update(threads)
    with pytest.raises(CaseError) as caught:
        SlenderBodyDrag(build_scene(case_from_dict(case)))
    assert key in str(caught.value)


def test_a_node_on_another_threads_cell_stops_the_run_naming_the_nodes():
    scene = build_scene(case_from_dict(term_case()))
    term = SlenderBodyDrag(scene)
    q = scene.q0.copy()
    x = scene.positions(q)
    x[5] = 0.5 * (x[1 + 12 + 4] + x[1 + 12 + 5])    # thread 0's node 5 onto thread 1's cell
    with pytest.raises(RunFailure) as caught:
        term.evaluate(q, step_context(scene, q), jacobian=False)
    assert "node 5" in str(caught.value) and "t = " in str(caught.value)


def test_the_kernels_give_the_same_drag_on_any_number_of_threads():
    import numba

    mobility, x, n = filaments(100, 0.001)
    w = np.zeros_like(x)
    w[:, 2] = 1.0
    before = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one = mobility.drag(x, w)[0]
        numba.set_num_threads(min(2, numba.config.NUMBA_NUM_THREADS))
        mobility._near = None
        two = mobility.drag(x, w)[0]
    finally:
        numba.set_num_threads(before)
    assert np.array_equal(one, two)


@pytest.mark.parametrize("inverse", ["augmented", "nested"])
def test_the_stability_check_splits_the_slender_body_action_into_damping_and_stiffness(inverse, monkeypatch):
    """The slow modes about a slender-body terminal state against the generalised eigenvalues of the dense
    C and K built column by column from the assembled Jacobian plus the action at dt = 1 and 1/2 s. Taking
    the whole action as stiffness (as for Coulomb) moves them, so the comparison can fail. Both ways of
    solving with the shifted Jacobian: the mobility's unknowns beside the displacements (the default,
    gossamer.solve.augmented), and an inner solve in every product (a term without an action_system)."""
    import scipy.linalg as la
    from gossamer.drivers.simulation import Simulation
    from gossamer.drivers.terminal import PROBE, TerminalSolver
    from gossamer.core.force_term import StepContext

    raw = {"threads": {"count": 2, "nodes": 8, "length": 0.5}, "charge": {"total": 2.5e-9},
           "air": {"hydrodynamics": "slender_body"}, "field": {"model": "uniform", "E0": 7.41e3},
           "time": {"mode": "terminal"}, "output": {"vtk": False, "progress": 0.0}}
    sim = Simulation(case_from_dict(raw), None, echo=False)
    solver = TerminalSolver(sim)
    result = solver.solve()
    assert result.converged, result.message
    V = sim.integrator.v[:3].copy()
    if inverse == "nested":
        monkeypatch.setattr(SlenderBodyDrag, "action_system", lambda self, q, step: None)
    lam, _, pos, sigma = solver.slow_modes(V)
    asm, q = sim.assembler, sim.integrator.q
    v = solver.uniform_velocity(V)

    def dense(dt):
        """(assembled part, action part) of the scaled Jacobian at dt on the position rows and columns."""
        step = StepContext(sim.integrator.t, dt, q - dt * v, v)
        _, values = asm.residual_and_jacobian(q, step)
        J = asm.jacobian_matrix(values).toarray()
        action = np.stack([asm.jacobian_action(q, step, e) for e in np.eye(asm.n_free)], axis=1)
        return J[np.ix_(pos, pos)], action[np.ix_(pos, pos)]

    def moving(C, K):
        """The eigenvalues of the pencil that are not neutral (the rigid motions), nearest the probe first."""
        every = la.eigvals(-K, C)
        every = every[np.isfinite(every) & (np.abs(every) > 1e-3 * sigma)]
        return every[np.argsort(np.abs(PROBE * sigma - every))]

    mass = np.diag((asm.inertia_mass / asm.row_scale[asm.free])[pos])
    (J1, a1), (J2, a2) = dense(1.0), dense(0.5)
    C, K = (J2 - 4.0 * mass) - (J1 - mass), 2.0 * (J1 - mass) - (J2 - 4.0 * mass)
    found = np.sort_complex(lam[np.abs(lam) > 1e-3 * sigma])
    # The probe's 12 hold the neutral modes (a degenerate cluster, of which Arnoldi need not find every one)
    # and then the moving ones nearest it, none skipped.
    exact = np.sort_complex(moving(C + a2 - a1, K + 2.0 * a1 - a2)[:found.size])
    scale = np.abs(exact).max()
    assert found.size >= 6
    np.testing.assert_allclose(found, exact, rtol=0, atol=1e-6 * scale)
    stiffness_only = np.sort_complex(moving(C, K + a1)[:found.size])
    assert np.abs(stiffness_only - exact).max() > 1e-3 * scale


def test_a_uniformly_charged_thread_stays_straight_to_its_free_end():
    """One thread, the line density at the paper's lift (F_l_bar = 2.5), terminal state: straight and vertical,
    as with RFT. With its end cell's mobility taken at the end point the end cell's drag outgrew its lift, the
    end went slack and curled (tip spread 0.2 l_t, the last joint at 54 deg at N_t = 100)."""
    from pathlib import Path

    from gossamer.core.case import load_case
    from gossamer.drivers.simulation import Simulation
    from gossamer.drivers.terminal import max_turning_angle

    case = load_case(Path(__file__).parent.parent / "cases" / "paper" / "multi_thread_tip.toml",
                     ["threads.count=1", "threads.nodes=50", "charge.distribution='uniform'",
                      "charge.total=3.309716599190283e-09", "air.hydrodynamics='slender_body'",
                      "time.mode='terminal'", "output.vtk=false", "output.progress=0.0"])
    sim = Simulation(case, None, echo=False)
    summary = sim.run()
    assert summary["status"] == "finished" and summary["terminal"]["stable"], summary["message"]
    assert summary["tip_spread"] < 1e-9 and max_turning_angle(sim.scene, sim.integrator.q) < 1e-6


def test_a_slender_body_terminal_solve_starts_from_the_rft_terminal_state_and_ends_where_rest_does():
    """terminal.start: auto is local_drag under slender_body (rest under RFT, where local_drag has nothing
    to do); the local-drag start takes over the RFT terminal state and ends on the same slender-body
    state as the solve from rest, to the terminal tolerance."""
    from gossamer.drivers.simulation import Simulation
    from gossamer.drivers.terminal import terminal_start

    def raw(start, hydrodynamics="slender_body"):
        return {"threads": {"count": 2, "nodes": 8, "length": 0.5}, "charge": {"total": 2.5e-9},
                "air": {"hydrodynamics": hydrodynamics}, "field": {"model": "uniform", "E0": 7.41e3},
                "time": {"mode": "terminal"}, "terminal": {"start": start, "stability": False},
                "output": {"vtk": False, "progress": 0.0}}

    assert terminal_start(case_from_dict(raw("auto")))[0] == "local_drag"
    assert terminal_start(case_from_dict(raw("auto", "rft")))[0] == "rest"
    assert terminal_start(case_from_dict(raw("local_drag", "rft"))) == \
        ("rest", "terminal.start = local_drag, and the case's drag is local already")
    runs = {start: Simulation(case_from_dict(raw(start)), None, echo=False).run() for start in ("rest", "auto")}
    rest, warm = runs["rest"]["terminal"], runs["auto"]["terminal"]
    assert rest["converged"] and warm["converged"]
    assert rest["start"] == "rest" and "start_steps" not in rest
    assert warm["start"] == "local_drag" and warm["start_converged"] and warm["start_steps"] > 0
    rft = Simulation(case_from_dict(raw("rest", "rft")), None, echo=False).run()
    v_rest, v_warm = runs["rest"]["terminal_velocity"], runs["auto"]["terminal_velocity"]
    # Measured: 1.3e-9 and 6.5e-8 apart (terminal.tolerance 1e-9 on the velocities).
    assert v_warm == pytest.approx(v_rest, rel=5e-9)
    assert runs["auto"]["tip_spread"] == pytest.approx(runs["rest"]["tip_spread"], rel=1e-7)
    assert abs(v_warm - rft["terminal_velocity"]) > 1e-3 * abs(v_rest)   # the start is not the answer


def test_a_local_drag_start_that_does_not_converge_leaves_the_start_state_and_says_so():
    from gossamer.drivers.simulation import Simulation
    from gossamer.drivers.terminal import start_from_local_drag

    raw = {"threads": {"count": 2, "nodes": 8, "length": 0.5}, "charge": {"total": 2.5e-9},
           "air": {"hydrodynamics": "slender_body"}, "field": {"model": "uniform", "E0": 7.41e3},
           "time": {"mode": "terminal"}, "terminal": {"max_steps": 2, "stability": False},
           "output": {"vtk": False, "progress": 0.0}}
    said = []
    sim = Simulation(case_from_dict(raw), None, echo=False)
    sim.say = said.append
    q0 = sim.integrator.q.copy()
    started = start_from_local_drag(sim)
    assert started["start_converged"] is False and started["start_steps"] == 2
    assert "did not converge" in started["start_message"]
    assert np.array_equal(sim.integrator.q, q0)
    summary = sim.run()
    assert summary["status"] == "failed" and summary["terminal"]["start_converged"] is False
    assert any("the local-drag solve did not converge" in line for line in said)


def test_the_near_field_lu_is_factored_once_per_state(monkeypatch):
    """A solve that needs more than LU_FRESH_ITERATIONS on an LU factored at its own state keeps it (there
    is nothing fresher to factor); at a new state the stale LU is replaced. With every solve over the
    limit (limit 0), two solves at one state factor once, a solve at a moved state once more, and the
    drags equal those of a mobility that factors afresh for every solve."""
    import gossamer_plugins.slender_body.mobility as mob

    monkeypatch.setattr(mob, "LU_FRESH_ITERATIONS", 0)
    monkeypatch.setattr(mob, "STALE_SHARE", 0.0)
    mobility, x, n = filaments(100, 0.001)
    factored = []
    original = mob.Mobility.near_operator
    monkeypatch.setattr(mob.Mobility, "near_operator",
                        lambda self, *a: factored.append(1) or original(self, *a))
    w = np.zeros_like(x)
    w[:, 2] = 1.0
    first = mobility.drag(x, w)[0]
    again = mobility.drag(x, w + 0.1)[0]
    assert len(factored) == 1
    moved = x.copy()
    moved[n:, 0] += 1e-4
    shifted = mobility.drag(moved, w)[0]
    assert len(factored) == 2
    alone, _, _ = filaments(100, 0.001)
    np.testing.assert_allclose(first, alone.drag(x, w)[0], rtol=0, atol=1e-10 * np.abs(first).max())
    np.testing.assert_allclose(again, alone.drag(x, w + 0.1)[0], rtol=0, atol=1e-10 * np.abs(again).max())
    alone.preconditioner = None
    np.testing.assert_allclose(shifted, alone.drag(moved, w)[0], rtol=0, atol=1e-10 * np.abs(shifted).max())


def test_a_reused_lu_is_stale_when_it_needs_more_iterations_per_decade_than_the_fresh_one(monkeypatch):
    """Where even the LU factored at its own state needs more than LU_FRESH_ITERATIONS, a reused one is kept
    while it needs at most STALE_SHARE times the fresh one's iterations per decade of rtol: two threads 1 mm
    apart, the limit lowered to 1 iteration, a slightly moved state keeps the LU (no factorisation) and a
    state moved by 5 cm needs more and factors afresh."""
    import gossamer_plugins.slender_body.mobility as mob

    monkeypatch.setattr(mob, "LU_FRESH_ITERATIONS", 1)
    mobility, x, n = filaments(100, 0.001)
    factored = []
    original = mob.Mobility.near_operator
    monkeypatch.setattr(mob.Mobility, "near_operator",
                        lambda self, *a, **k: factored.append(1) or original(self, *a, **k))
    w = np.zeros_like(x)
    w[:, 2] = 1.0
    mobility.drag(x, w, rtol=1e-12)
    assert len(factored) == 1 and mobility.fresh_per_decade * 12 > 1
    nudged = x.copy()
    nudged[n:, 0] += 1e-7
    mobility.drag(nudged, w, rtol=1e-12)
    assert len(factored) == 1
    moved = x.copy()
    moved[n:, 0] += 0.05
    mobility.drag(moved, w, rtol=1e-12)
    assert len(factored) == 2


def test_a_near_field_lu_that_fills_in_gives_way_to_the_threads_own(monkeypatch):
    """FILL_LIMIT: where the near field's LU holds more than FILL_LIMIT times its matrix's entries, the LU of
    the pairs along each thread (and with the hub) serves for RETRY_AFTER factorisations, then the whole
    near field's is tried again. The drags are the same to the solve's tolerance; with the limit at 0 every
    near-field LU fills in."""
    import gossamer_plugins.slender_body.mobility as mob

    mobility, x, n = filaments(100, 0.001)
    w = np.zeros_like(x)
    w[:, 2] = 1.0
    whole = mobility.drag(x, w, rtol=1e-12)[0]
    P_whole = mobility.preconditioner[0]
    monkeypatch.setattr(mob, "FILL_LIMIT", 0.0)
    monkeypatch.setattr(mob, "RETRY_AFTER", 2)
    kinds = []
    original = mob.Mobility.near_operator
    monkeypatch.setattr(mob.Mobility, "near_operator", lambda self, x, t, R, between_threads=True:
                        kinds.append(between_threads) or original(self, x, t, R, between_threads))
    own = mob.Mobility.drag(filaments(100, 0.001)[0], x, w, rtol=1e-12)[0]
    np.testing.assert_allclose(own, whole, rtol=0, atol=1e-10 * np.abs(whole).max())
    fresh = filaments(100, 0.001)[0]
    for step in range(4):
        moved = x.copy()
        moved[n:, 0] += 1e-5 * (step + 1)
        fresh.near_lu(moved, fresh.tangents(moved), fresh.resistance(fresh.tangents(moved)))
    assert kinds[:2] == [True, False]
    # Each state: the whole near field's (fills in), its own; its own twice; the whole again, its own.
    assert kinds[2:] == [True, False, False, False, True, False]
    # Along the threads only: no entry couples the two threads.
    P_own = fresh.preconditioner[0].tocoo()
    assert P_own.nnz < P_whole.nnz
    assert np.all(fresh.chain[P_own.row // 3] == fresh.chain[P_own.col // 3])


def bundle(threads: int = 8, nodes: int = 100, spread: float = 1e-4, origin=(100.0, 50.0, 3000.0)):
    """Positions (n, 3) of straight threads `spread` m from their axis, far from the origin, and forces (N)."""
    s = np.linspace(L / nodes, L, nodes)
    angles = 2.0 * np.pi * np.arange(threads) / threads
    x = np.concatenate([np.stack([spread * np.cos(a) + 0.0 * s, spread * np.sin(a) + 0.0 * s, s], axis=1)
                        for a in angles]) + np.asarray(origin)
    return x, np.random.default_rng(1).standard_normal(x.shape) * 1e-9


def test_the_single_precision_stokeslet_sum_errs_by_round_off_of_the_pairs_not_of_the_positions():
    """Threads 100 um apart 3 km from the origin: the float32 sum on high and low parts about the centre
    against the double one, within 1e-6 of the largest (measured 1.5e-7); on plain float32 positions the
    same sum errs by far more, so the parts are what keeps it accurate. The same on one and two threads."""
    import numba
    from gossamer_plugins.coulomb.direct import high_low
    from gossamer_plugins.slender_body.kernels import stokeslet_sum, stokeslet_sum_single

    x, F = bundle()
    n = x.shape[0]
    exact = np.empty((3, n))
    stokeslet_sum(*np.ascontiguousarray(x.T), *np.ascontiguousarray(F.T), exact)
    f_max = np.abs(F).max()
    forces = np.ascontiguousarray((F / f_max).T, dtype=np.float32)

    def single(high, low, span, threads):
        out = np.empty((3, n))
        before = numba.get_num_threads()
        try:
            numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
            stokeslet_sum_single(*high, *low, *forces, out)
        finally:
            numba.set_num_threads(before)
        return out * f_max / span

    high, low, span = high_low(x, np.float32)
    one = single(high, low, span, 1)
    error = np.abs(one - exact).max() / np.abs(exact).max()
    assert error < 1e-6
    assert np.array_equal(one, single(high, low, span, 2))
    plain = np.ascontiguousarray(x.T, dtype=np.float32)
    assert np.abs(single(plain, np.zeros_like(plain), 1.0, 1) - exact).max() / np.abs(exact).max() > 100 * error


def test_the_action_sum_is_the_stokeslet_sum_of_one_force_plus_the_derivative_at_another():
    """kernels.stokeslet_action_sum (one pass) against stokeslet_sum of G plus central differences of
    stokeslet_sum of F along u, on the bundle of test_the_single_precision_... at the origin: within 5e-8
    of the largest (measured 1.3e-8, the differences' rounding). Its single-precision twin, 3 km out,
    within SINGLE_RTOL = 1e-6 of the largest of each sum, the error a solve using it accepts (measured
    1.5e-7 and 3.8e-7); the same on one and two threads."""
    import numba
    from gossamer_plugins.coulomb.direct import high_low
    from gossamer_plugins.slender_body.kernels import (stokeslet_action_sum, stokeslet_action_sum_single,
                                                       stokeslet_sum)

    x, G = bundle(origin=(0.0, 0.0, 0.0))   # differences of positions 3 km out would round at 5e-13 m
    n = x.shape[0]
    rng = np.random.default_rng(4)
    F, u = rng.standard_normal(x.shape) * 1e-9, rng.standard_normal(x.shape) * 1e-3

    def point_sum(y, forces):
        out = np.empty((3, n))
        stokeslet_sum(*np.ascontiguousarray(y.T), *np.ascontiguousarray(forces.T), out)
        return out

    h = 1e-6   # along u (|u| < 5e-3): 5 nm against the closest pairs' 77 um
    derivative = (point_sum(x + h * u, F) - point_sum(x - h * u, F)) / (2.0 * h)
    fused = np.empty((3, n))
    stokeslet_action_sum(*np.ascontiguousarray(x.T), *np.ascontiguousarray(G.T), *np.ascontiguousarray(F.T),
                         *np.ascontiguousarray(u.T), fused)
    assert np.abs(fused - point_sum(x, G) - derivative).max() <= 5e-8 * np.abs(derivative).max()

    high, low, span = high_low(x + np.array([100.0, 50.0, 3000.0]), np.float32)   # the sums do not move
    scaled = [np.ascontiguousarray((a / np.abs(a).max()).T, dtype=np.float32) for a in (G, F, u)]

    def single(threads):
        out = np.empty((6, n))
        before = numba.get_num_threads()
        try:
            numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
            stokeslet_action_sum_single(*high, *low, *scaled[0], *scaled[1], *scaled[2], out)
        finally:
            numba.set_num_threads(before)
        return out

    one = single(1)
    g_part = one[:3] * np.abs(G).max() / span
    d_part = one[3:] * np.abs(F).max() * np.abs(u).max() / span ** 2
    exact_g = point_sum(x, G)
    assert np.abs(g_part - exact_g).max() <= 1e-6 * np.abs(exact_g).max()
    assert np.abs(d_part - (fused - exact_g)).max() <= 1e-6 * np.abs(fused - exact_g).max()
    assert np.array_equal(one, single(2))


def test_a_solve_that_accepts_1e_6_or_more_runs_in_single_precision_and_meets_its_tolerance(monkeypatch):
    """Mobility.solve at rtol 1e-6 sums the point Stokeslets in single precision (and only then), and its
    drags meet that tolerance in the double-precision system: |(I + R D) z - b| <= 2e-6 |b| (GMRES's 1e-6
    plus single precision's 2e-7; measured 1.2e-6 of the largest drag against the solve to 1e-13)."""
    import gossamer_plugins.slender_body.mobility as mob

    mobility, x, n = filaments(100, 0.001)
    w = np.zeros_like(x)
    w[:, 0] = 1.0
    t = mobility.tangents(x)
    R = mobility.resistance(t)
    b = -mob.apply_blocks(R, w)
    precise = mobility.solve(x, t, R, b, rtol=1e-13)
    kinds = []
    original = mob.NearPairs.induced
    monkeypatch.setattr(mob.NearPairs, "induced", lambda self, x, F, single=False: kinds.append(single) or
                        original(self, x, F, single))
    loose = mobility.solve(x, t, R, b, rtol=mob.SINGLE_RTOL)
    assert kinds and all(kinds)
    kinds.clear()
    mobility.solve(x, t, R, b, rtol=0.5 * mob.SINGLE_RTOL)
    assert kinds and not any(kinds)
    residual = loose + mob.apply_blocks(R, mobility.nonlocal_velocity(x, t, loose)) - b
    assert np.linalg.norm(residual) <= 2.0 * mob.SINGLE_RTOL * np.linalg.norm(b)
    assert np.abs(loose - precise).max() <= 2.0 * mob.SINGLE_RTOL * np.abs(precise).max()


@pytest.mark.parametrize("path", ["augmented", "nested"])
def test_single_precision_actions_end_where_double_precision_ones_do(monkeypatch, path):
    """The march of test_gmres_relaxes_... with the actions' point Stokeslets in single precision (Newton's
    GMRES asks for 1e-5 and more: the nested solves' tolerance, the augmented systems' ``rtol``) against
    double precision: the same Newton iterations, and both converged Newton solves 1.8e-12 m (augmented)
    and 3.5e-12 m (nested) apart here; the bound is 2e-11 l_t (1e-11 m)."""
    import gossamer_plugins.slender_body.mobility as mob
    from gossamer.drivers.simulation import Simulation

    raw = {**term_case(), "time": {"t_end": 0.02}, "output": {"vtk": False, "progress": 0.0},
           **(NESTED if path == "nested" else {})}
    asked = []   # whether each product summed in single precision
    action_velocity = Mobility.action_velocity
    monkeypatch.setattr(Mobility, "action_velocity",
                        lambda self, *a: asked.append(a[-1]) or action_velocity(self, *a))
    single = Simulation(case_from_dict(raw), None, echo=False)
    assert single.solver.action_rtol >= mob.SINGLE_RTOL
    first = single.run()
    assert asked and all(asked)
    monkeypatch.setattr(mob, "SINGLE_RTOL", np.inf)
    asked.clear()
    double = Simulation(case_from_dict(raw), None, echo=False)
    second = double.run()
    assert asked and not any(asked)
    assert first["status"] == second["status"] == "finished"
    assert first["newton_iterations"] == second["newton_iterations"]
    assert np.abs(single.integrator.q - double.integrator.q).max() <= 2e-11 * L


def test_newtons_linear_solves_iterate_on_the_drags_unknowns_and_end_where_nested_solves_do(monkeypatch):
    """By default Newton's KSP is gossamer.solve.augmented.AugmentedKSP: GMRES on the displacements and the
    drags' unknowns together, so no inner drag solve runs in a Jacobian action. A march of 0.02 s ends where
    the nested solves (NESTED) end: both converged Newton solves, 3.9e-11 m apart here; the bound is 1e-10
    l_t (5e-11 m)."""
    from gossamer.drivers.simulation import Simulation
    from gossamer.solve.augmented import AugmentedKSP

    inner = []
    drag_action = Mobility.drag_action
    monkeypatch.setattr(Mobility, "drag_action", lambda self, *a, **k: inner.append(1) or drag_action(self, *a, **k))
    base = {**term_case(), "time": {"t_end": 0.02}, "output": {"vtk": False, "progress": 0.0}}
    augmented = Simulation(case_from_dict(base), None, echo=False)
    assert isinstance(augmented.solver.snes.getKSP().getPythonContext(), AugmentedKSP)
    assert augmented.run()["status"] == "finished" and not inner
    nested = Simulation(case_from_dict({**base, **NESTED}), None, echo=False)
    assert nested.solver.snes.getKSP().getType() == "gmres"
    assert nested.run()["status"] == "finished" and inner
    assert np.abs(augmented.integrator.q - nested.integrator.q).max() <= 1e-10 * L


def test_the_system_predicts_the_drags_after_a_displacement_to_second_order():
    """SlenderBodySystem.predict: F + J_induced dx + z, for the z that solves the constraint at dq
    (Mobility.drag_action), is the drag at q + dq to first order: its error falls fourfold when dq halves
    (measured ratios 4.42, 4.24, 4.13 as dq halves from 1e-3 l_t per DOF)."""
    from gossamer.testing import perturbed_states

    scene = build_scene(case_from_dict(term_case(velocity=[0.05, 0.0, 0.2])))
    term = SlenderBodyDrag(scene)
    q = perturbed_states(scene, "bent", seed=1)
    step = step_context(scene, q)
    rng = np.random.default_rng(5)
    dq = np.zeros(scene.ndof)
    dq[: 3 * scene.n_nodes] = 1e-3 * L * rng.normal(size=3 * scene.n_nodes)
    term.evaluate(q, step)
    system = term.action_system(q, step)
    c = system.c
    errors = []
    for h in (1.0, 0.5, 0.25, 0.125):
        induced = term.local_product(c["induced_blocks"], h * dq)
        z = term.mobility.drag_action(c["x"], c["t"], c["R"], c["F"], induced, scene.positions(h * dq), 1e-13)
        system.predict(h * dq, z.ravel())
        predicted = term.force_guess.copy()
        errors.append(np.abs(predicted - term.solve(q + h * dq, step)[2]).max())
    ratios = np.array(errors[:-1]) / np.array(errors[1:])
    assert np.all((ratios > 3.6) & (ratios < 4.6)) and ratios[-1] == pytest.approx(4.0, rel=0.05)


def test_a_drag_solve_to_an_absolute_tolerance_stops_there():
    """Mobility.solve with atol (N, 2-norm): the residual is below atol, GMRES takes fewer iterations than to
    rtol alone, and the drags differ from the precise ones by about atol."""
    from gossamer_plugins.slender_body.mobility import apply_blocks

    mobility, x, n = filaments(100, 0.002)
    w = np.zeros_like(x)
    w[:, 2] = 1.0
    precise = mobility.drag(x, w, rtol=1e-13)[0]
    t = mobility.tangents(x)
    R = mobility.resistance(t)
    b = -apply_blocks(R, w)
    atol = 1e-6 * np.linalg.norm(b)
    loose = mobility.solve(x, t, R, b, rtol=1e-13, atol=atol)
    residual = loose + apply_blocks(R, mobility.nonlocal_velocity(x, t, loose)) - b
    assert np.linalg.norm(residual) <= atol
    assert 1e-3 * atol < np.linalg.norm(loose - precise) <= 10.0 * atol


def test_newtons_systems_keep_the_near_field_lu_until_a_solve_on_it_needs_more_iterations():
    """action_system preconditions with the LU the drag solves keep (Mobility.kept_lu); once a solve on a
    kept LU of another state has needed more than LU_FRESH_ITERATIONS preconditioner applications (or
    STALE_SHARE times those of the last solve on a fresh one), the next system factors its state's own."""
    from gossamer.testing import perturbed_states
    from gossamer_plugins.slender_body.mobility import LU_FRESH_ITERATIONS

    scene = build_scene(case_from_dict(term_case()))
    term = SlenderBodyDrag(scene)
    q0 = perturbed_states(scene, "bent", seed=2)
    step = step_context(scene, q0)
    first = term.action_system(q0, step)
    assert first.fresh
    first.applications = 5
    q1 = q0.copy()
    q1[: 3 * scene.n_nodes] += 1e-6 * L
    kept = term.action_system(q1, step)
    assert not kept.fresh and kept.lu is first.lu and term.fresh_applications == 5
    kept.applications = LU_FRESH_ITERATIONS          # within the rule: kept again
    again = term.action_system(q1, step)
    assert not again.fresh and again.lu is first.lu
    again.applications = LU_FRESH_ITERATIONS + 1     # beyond: this state's own
    fresh = term.action_system(q1, step)
    assert fresh.fresh and fresh.lu is not first.lu
