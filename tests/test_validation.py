"""The paper's validations against closed forms and an independent 1-D model.

Every case here is one thread (or two) with N_t = 100 as in the paper.
"""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from gossamer import case_from_dict
from gossamer.core.registry import build_registry
from gossamer.drivers.simulation import Simulation

MU, R_T, RHO, L_T, M_S, R_S, Q_S, G = 18.37e-6, 300e-9, 1200.0, 0.5, 1e-6, 1e-3, 3e-12, 9.81


def eta_parallel(length=L_T):
    return 2 * np.pi * MU / (np.log(length / R_T) - 0.5)


def run(raw, out=None):
    sim = Simulation(case_from_dict(raw), out, echo=False)
    summary = sim.run()
    assert summary["status"] == "finished", summary["message"]
    return sim, summary


def single(field, charge, distribution="tip", t_end=3.0, **time):
    return {"threads": {"count": 1, "nodes": 100, "length": L_T},
            "charge": {"total": charge, "distribution": distribution},
            "air": {}, "field": field,
            "time": {"t_end": t_end, **time}, "output": {"vtk": False, "progress": 0.0}}


@pytest.mark.parametrize("distribution", ["tip", "uniform"])
def test_single_vertical_thread_reaches_the_closed_form_terminal_velocity(distribution):
    """Lift = weight + RFT parallel drag + Stokes drag (docs/validation.md):
    v_t = ((Q_t + Q_s) E0 - (m_s + m_t) g) / (eta_par l_t + 6 pi mu r_s)."""
    E0, Q = 1.0e4, 1.5e-9
    sim, summary = run(single({"model": "uniform", "E0": E0}, Q, distribution))
    m_t = RHO * np.pi * R_T ** 2 * L_T
    v_t = ((Q + Q_S) * E0 - (M_S + m_t) * G) / (eta_parallel() * L_T + 6 * np.pi * MU * R_S)
    assert summary["steady"]
    # The discrete model drags each Voronoi length (summing to l_t) along the vertical tangent,
    # so the balance is exact; what remains is the transient's exp(-t/tau) (tau ~ 0.2 s): measured
    # -1.27e-5 at t_end = 3 s for both rules (-3e-7 at 4 s, docs/validation.md); the bound is twice that.
    assert summary["terminal_velocity"] == pytest.approx(v_t, rel=2.5e-5)
    tips = sim.scene.positions(sim.integrator.q)[sim.scene.tip_nodes]
    assert np.max(np.hypot(tips[:, 0], tips[:, 1])) < 1e-9  # the thread stays vertical


def rigid_thread(charges, heights, field, t_end, t_eval):
    """1-D model: the thread as a rigid vertical line above the spider (independent of DER).

    (m_s + m_t) dv/dt = sum_k q_k E(z + h_k) - (m_s + m_t) g - c v, c = eta_par l_t + 6 pi mu r_s,
    over every node k, the spider's (h_0 = 0: Q_s and, with uniform charge, the threads' half edges) included.
    """
    mass = M_S + RHO * np.pi * R_T ** 2 * L_T
    c = eta_parallel() * L_T + 6 * np.pi * MU * R_S

    def rhs(t, y):
        z, v = y
        E_nodes, _ = field.value(z + heights)
        lift = charges @ E_nodes
        return [v, (lift - mass * G - c * v) / mass]

    sol = solve_ivp(rhs, (0, t_end), [0.0, 0.0], t_eval=t_eval, rtol=1e-10, atol=1e-14, method="LSODA")
    return sol.y


@pytest.mark.slow
@pytest.mark.parametrize("distribution", ["tip", "uniform"])
def test_morley_chamber_matches_the_rigid_thread_model_and_converges_in_dt(distribution):
    """The chamber's z(t), v(t) against the rigid-thread ODE integrated to 1e-10.

    A silk thread (Y = 20 GPa) stretches by W_s/EA = 1.7e-3 under the spider's weight, so it
    starts with a sag the rigid model lacks (docs/validation.md); with Y = 2e12 Pa the sag is
    100 times smaller and what remains is backward Euler's O(dt) error, measured here."""
    registry = build_registry()
    field = registry.fields["morley"]()
    errors = []
    for dt in (1e-3, 2.5e-4):  # fixed steps, so that dt alone changes
        raw = single({"model": "morley"}, 1.373e-9, distribution, t_end=0.15, dt_initial=dt, dt_max=dt)
        raw["threads"]["youngs_modulus"] = 2e12
        sim, _ = run(raw)
        track = np.asarray(sim.spider_track)
        scene = sim.scene
        heights = scene.positions(scene.q0)[:, 2] - scene.positions(scene.q0)[0, 2]
        z_ref, v_ref = rigid_thread(scene.charge, heights, field, 0.15, track[:, 0])
        errors.append((np.max(np.abs(track[:, 1] - z_ref)), np.max(np.abs(track[:, 2] - v_ref))))
    (z_coarse, v_coarse), (z_fine, v_fine) = errors
    # First order: 4x smaller steps give 4x smaller errors (measured 3.9x; accept > 3.3x).
    assert z_coarse / z_fine > 3.3 and v_coarse / v_fine > 3.3
    # Measured at dt = 0.25 ms: 1.5e-4 m/s and 8.5e-6 m (tip), 5.7e-4 m/s and 4.8e-5 m (uniform: the lift of
    # the spider's share of the thread charge acts at once), i.e. 0.2-0.7 % of the 8.5 cm/s steady speed;
    # the bounds are 1.3 times those.
    v_bound, z_bound = {"tip": (2e-4, 1.1e-5), "uniform": (7.5e-4, 6.3e-5)}[distribution]
    assert v_fine < v_bound and z_fine < z_bound


def test_gorham_threshold_follows_the_force_balance():
    """Ballooning needs |Q E(z_tip)| > (m_s + m_t) g: with E = -120 exp(-alpha z) V/m, about 81.75 nC per mg.

    The tip charge sits at z = l_t, where the field is 1.5e-4 weaker; the thread's weight adds m_t g
    (8.5e-4 of a 0.2 mg spider). That balance gives the threshold to 2e-5 (docs/validation.md: 81.778
    nC/mg against 81.750 for the flat field and the spider alone), so charges 0.1 % above and below it
    must rise and fall (measured: v_z = +-4.3e-4 m/s for 0.2 mg, +-2.1e-3 m/s for 1 mg at 1 s)."""
    m_t = RHO * np.pi * R_T ** 2 * L_T
    for mass in (0.2e-6, 1.0e-6):
        threshold = (mass + m_t) * G / (120.0 * np.exp(-3e-4 * L_T))
        for factor, rises in ((1.001, True), (0.999, False)):
            raw = single({"model": "gorham"}, -factor * threshold, t_end=1.0)
            raw["spider"] = {"mass": mass, "charge": 0.0}
            _, summary = run(raw)
            assert (summary["final_velocity"][2] > 0) == rises, (mass, factor, summary["final_velocity"])


def two_threads_opening(nodes=40, dt_max=None, simulation=False):
    """Two threads, 2.5 nC on their tips, Morley field, 0.4 s from rest: the summary (and the Simulation)."""
    raw = {"threads": {"count": 2, "nodes": nodes, "length": L_T},
           "charge": {"total": 2.5e-9, "distribution": "tip"}, "air": {}, "field": {"model": "morley"},
           "time": {"t_end": 0.4}, "output": {"vtk": False, "progress": 0.0}}
    if dt_max is not None:
        raw["time"]["dt_max"] = dt_max
    sim, summary = run(raw)
    return (sim, summary) if simulation else summary


def test_two_threads_spread_symmetrically_and_never_cross():
    """docs/validation.md, "Two threads": the opening cone at 0.4 s converges in N_t and, to first order, in dt."""
    sim, summary = two_threads_opening(simulation=True)
    x = sim.scene.positions(sim.integrator.q)
    a, b = sim.scene.tip_nodes
    spider = x[0]
    # Mirror symmetry about the vertical through the spider: the tips' horizontal offsets cancel.
    offset_a, offset_b = x[a, :2] - spider[:2], x[b, :2] - spider[:2]
    assert np.linalg.norm(offset_a + offset_b) < 1e-6 * np.linalg.norm(offset_a)
    assert x[a, 2] == pytest.approx(x[b, 2], rel=1e-9)
    assert np.linalg.norm(x[a] - x[b]) > 0.2 * L_T     # they start 100 um apart
    # In N_t: N_t = 80 moves the cone half-angle by 1.9e-5 relative (docs/validation.md); bound 3x that.
    finer = two_threads_opening(nodes=80)
    assert summary["cone_half_angle"] == pytest.approx(finer["cone_half_angle"], rel=6e-5)
    # In dt: backward Euler's first order, the change halving with dt (measured ratio 2.0; accept 1.8-2.2),
    # and the extrapolated cone 7.609 deg; the default adaptive steps sit 2.3 % below it (bound 3 %).
    angles = [two_threads_opening(dt_max=dt)["cone_half_angle"] for dt in (5e-3, 2.5e-3, 1.25e-3)]
    ratio = (angles[1] - angles[0]) / (angles[2] - angles[1])
    assert 1.8 < ratio < 2.2
    converged = 2 * angles[2] - angles[1]
    assert 0 < 1 - summary["cone_half_angle"] / converged < 0.03
    # The tips fly apart while the lower parts are drawn together (the paper: "in close contact in the
    # bottom region"): the closest approach is between the first nodes of the two threads, at ~8 ms, an
    # angle of 9e-4 rad between them times dl, so it halves from N_t = 40 to 80 (measured 11.2 and 5.6 um,
    # ratio 2.006; accept 1.9-2.1), and never reaches two radii (0.6 um): they never touch nor cross.
    assert 1.9 < summary["min_thread_distance"] / finer["min_thread_distance"] < 2.1
    assert finer["min_thread_distance"] > 2 * R_T
    assert 5e-3 < summary["min_thread_distance_time"] < 1.2e-2


def test_threads_that_touch_are_reported_as_a_warning():
    """Two uncharged threads hanging below a falling spider draw together (nothing keeps them apart:
    the model has no contact); the summary must say so rather than stay silent."""
    raw = {"threads": {"count": 2, "nodes": 10, "length": 0.05}, "air": {},
           "time": {"t_end": 1.5}, "output": {"vtk": False, "progress": 0.0}}
    _, summary = run(raw)
    assert summary["min_thread_distance"] < 2 * R_T
    assert len(summary["warnings"]) == 1 and "the threads touched" in summary["warnings"][0]
    # A case whose threads stay apart carries no warning.
    raw["charge"] = {"total": 2e-9, "distribution": "uniform"}
    raw["field"] = {"model": "morley"}
    _, apart = run(raw)
    assert apart["min_thread_distance"] > 2 * R_T and apart["warnings"] == []


def two_threads_terminal(nodes, distribution):
    raw = {"threads": {"count": 2, "nodes": nodes, "length": L_T},
           "charge": {"total": 5e-9, "distribution": distribution}, "air": {}, "field": {"model": "morley"},
           "time": {"mode": "terminal"}, "output": {"vtk": False, "progress": 0.0}}
    return run(raw)[1]


def test_uniform_charge_converges_in_the_nodes_and_the_papers_equal_share_does_not():
    # Two threads, 5 nC, Morley far field, terminal state (docs/theory.md, "Uniform charge"): the line
    # density gives v_bar 1.59094 / 1.59068 at N_t = 50 / 200 (1.6e-4 apart, converging to the 1.5904-1.5905
    # of a steady string model); the bound is twice that. The equal share moves v_bar by 6.9 % between the
    # same resolutions (1.848 -> 1.728) and the tip spread by 28 %.
    coarse, fine = (two_threads_terminal(n, "uniform") for n in (50, 200))
    assert abs(coarse["v_bar"] / fine["v_bar"] - 1) < 3e-4
    assert abs(fine["v_bar"] - 1.5905) < 5e-4
    assert abs(coarse["tip_spread"] / fine["tip_spread"] - 1) < 8e-3          # measured 4.3e-3
    equal = [two_threads_terminal(n, "equal") for n in (50, 200)]
    assert equal[0]["v_bar"] / equal[1]["v_bar"] - 1 > 0.05
