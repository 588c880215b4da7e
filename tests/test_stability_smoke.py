"""Stiff and extreme cases, made tiny: each finishes with finite results, a converged last step
and a physically sensible answer, or stops with a diagnostic that names the cause and the fix.

The full-size matrix (Y 5e9-5e11 Pa, mu 1e-7-1e-3 Pa s, Q_t 0-200 nC, n_t up to 32, N_t 10-400,
r_t 100 nm-10 um, dt 0.1 s from the start, threads 100/10/1 um apart) is
benchmarks/stability.py; its table is docs/stability.md.

The tiny scene: two 5 cm threads of 6 nodes, a 0.085 mg spider (relaxation time m/c ~ 0.06 s),
tip charge 0.15 nC (lift 1.8 x the weight) in a uniform field E0 = 1e4 V/m. In a uniform field
lift and weight are vertical and do not depend on the threads' shape, so the spider's
acceleration and speed have simple bounds.
"""

import math

import numpy as np
import pytest

from gossamer import case_from_dict
from gossamer.core.errors import CaseError
from gossamer.drivers.simulation import Simulation

MU, R_T, RHO, L_T, M_S, R_S, G, E0, Q = 18.37e-6, 300e-9, 1200.0, 0.05, 8.5e-8, 1e-3, 9.81, 1e4, 1.5e-10


def tiny(threads=None, charge=None, air=None, time=None, spider=None, plugins=None):
    return {"spider": {"mass": M_S, "charge": 0.0, **(spider or {})},
            "threads": {"count": 2, "nodes": 6, "length": L_T, **(threads or {})},
            "charge": {"total": Q, "distribution": "tip", **(charge or {})},
            "air": {"viscosity": MU, **(air or {})},
            "field": {"model": "uniform", "E0": E0},
            "time": {"t_end": 0.3, **(time or {})},
            "plugins": plugins or {},
            "output": {"vtk": False, "progress": 0.0}}


def run(raw):
    sim = Simulation(case_from_dict(raw, "smoke"), None, echo=False)
    return sim, sim.run()


def finished_and_finite(sim, summary):
    assert summary["status"] == "finished", summary["message"]
    assert summary["t_end"] == pytest.approx(summary["t_end_requested"])
    assert np.all(np.isfinite(sim.integrator.q)) and np.all(np.isfinite(sim.integrator.v))
    # The last step converged: its scaled residual is the Newton tolerance's (or round-off's) size.
    assert math.isfinite(summary["last_residual"]) and summary["last_residual"] < 1e-6, summary["last_residual"]
    assert math.isfinite(summary["force_imbalance"])


def masses(raw):
    th = raw["threads"]
    m_t = RHO * math.pi * th.get("radius", R_T) ** 2 * L_T
    return raw["spider"]["mass"] + th["count"] * m_t


def vertical_drag(raw):
    """Drag coefficient of the bundle moving along vertical threads: n_t eta_par l_t + 6 pi mu r_s."""
    mu, r_t = raw["air"]["viscosity"], raw["threads"].get("radius", R_T)
    eta_par = 2 * math.pi * mu / (math.log(L_T / r_t) - 0.5)
    return raw["threads"]["count"] * eta_par * L_T + 6 * math.pi * mu * R_S


@pytest.mark.parametrize("count", [1, 2])
def test_free_fall_without_charge_reaches_the_closed_form_terminal_velocity(count):
    """Q_t = 0: no lift, no Coulomb; m g = (6 pi mu r_s + n_t eta_par l_t) v (threads stay vertical)."""
    raw = tiny(threads={"count": count}, charge={"total": 0.0}, time={"t_end": 1.0, "dt_max": 0.05})
    sim, summary = run(raw)
    finished_and_finite(sim, summary)
    assert "electrostatic_lift" in summary["left_out"] and "coulomb" in summary["left_out"]
    v_t = -masses(raw) * G / vertical_drag(raw)
    assert summary["steady"]
    assert summary["terminal_velocity"] == pytest.approx(v_t, rel=1e-3)
    # Every tip ends straight above the spider (the two threads, 0.1 mm apart at the start, hang together):
    # measured 1.4e-9 L_T for two threads, 0 for one (symmetry); the bound is 7 times that.
    x = sim.scene.positions(sim.integrator.q)
    assert np.abs(x[sim.scene.tip_nodes, :2] - x[0, :2]).max() < 1e-8 * L_T
    assert summary["force_imbalance"] < 1e-3


def test_a_stiff_thread_Y_5e11():
    raw = tiny(threads={"youngs_modulus": 5e11})
    sim, summary = run(raw)
    finished_and_finite(sim, summary)
    assert summary["final_velocity"][2] > 0 and summary["tip_spread"] > 0.01


@pytest.mark.parametrize("mu", [1e-7, 1e-3])
def test_thin_and_thick_air(mu):
    raw = tiny(air={"viscosity": mu}, time={"t_end": 0.3, "dt_max": 0.1})
    sim, summary = run(raw)
    finished_and_finite(sim, summary)
    net = Q * E0 - masses(raw) * G
    v = summary["final_velocity"][2]
    v_vertical = net / vertical_drag(raw)        # the speed of the bundle along vertical threads
    if mu == 1e-7:
        # Drag is small (tau = m/c = 11.6 s): v = (net/c)(1 - exp(-t/tau)), 1.6 % below free acceleration.
        # Measured -2.9e-3 against it (backward Euler's O(dt/tau) with 32 steps of up to 0.1 s); the unbalanced
        # force (net - c v)/(m g) to -5.3e-4. Bounds: twice those.
        m, c = masses(raw), vertical_drag(raw)
        v_exact = net / c * (1 - math.exp(-0.3 * c / m))
        assert v == pytest.approx(v_exact, rel=6e-3)
        assert summary["force_imbalance"] == pytest.approx((net - c * v) / (m * G), rel=1.1e-3)
    else:
        # m/c = 1 ms: the forces balance (lift = weight + drag; measured 1.2e-4 of the weight, bound twice
        # that) while the cone slowly opens; the spider then runs ahead of the bundle (its threads' height
        # l cos(theta) shrinks): measured 1.065 x the vertical-thread speed, bounds 1 and 1.1.
        assert summary["force_imbalance"] < 2.5e-4
        assert v_vertical < v < 1.1 * v_vertical
        # The speed is converged in dt: ten times smaller steps change it by 1.4e-3 (bound 3e-3).
        raw["time"]["dt_max"] = 0.01
        _, finer = run(raw)
        assert v == pytest.approx(finer["final_velocity"][2], rel=3e-3)


def test_threads_starting_10_um_apart_spread_without_touching():
    raw = tiny(threads={"spacing": 10e-6})
    sim, summary = run(raw)
    finished_and_finite(sim, summary)
    assert summary["tip_spread"] > 0.01
    assert summary["min_thread_distance"] > 2 * R_T


def test_a_thick_thread_of_radius_10_um():
    raw = tiny(threads={"radius": 10e-6})
    sim, summary = run(raw)
    finished_and_finite(sim, summary)
    # Threads weigh 45 % of the spider here: still lifted (Q E0 = 1.2 x the total weight). Against
    # straight rigid threads at the final cone half-angle theta moving with the spider, whose drag is
    # v (n_t l_t (eta_perp sin^2 theta + eta_par cos^2 theta) + 6 pi mu r_s): measured 3.1 % slower (the
    # bundle still accelerates: m/c = 0.1 s, and the cone still opens); bounds 0 and 4 %.
    mu, theta = raw["air"]["viscosity"], math.radians(summary["cone_half_angle"])
    log = math.log(L_T / 10e-6)
    eta_par, eta_perp = 2 * math.pi * mu / (log - 0.5), 4 * math.pi * mu / (log + 0.5)
    drag = 2 * L_T * (eta_perp * math.sin(theta) ** 2 + eta_par * math.cos(theta) ** 2) + 6 * math.pi * mu * R_S
    rigid_cone = (Q * E0 - masses(raw) * G) / drag
    assert 0.96 * rigid_cone < summary["final_velocity"][2] < rigid_cone


def coulomb_refusal(out=None, vtk=False):
    """Uniform charge on threads 10 um apart with a 20 um exclusion distance."""
    raw = tiny(threads={"spacing": 10e-6}, charge={"distribution": "uniform"},
               plugins={"coulomb": {"min_distance": 20e-6}}, time={"dt_min": 1e-8})
    raw["output"]["vtk"] = vtk
    return Simulation(case_from_dict(raw, "smoke"), out, echo=False)


def test_charged_nodes_starting_closer_than_allowed_are_refused_before_anything_is_written(tmp_path):
    """Threads 10 um apart with a 20 um exclusion distance: the case is refused at once, naming the
    key to change, and the run directory is never created."""
    with pytest.raises(CaseError) as info:
        coulomb_refusal(tmp_path / "run")
    message = str(info.value)
    assert "[threads.spacing] charged nodes start 1e-05 m apart, closer than min_distance 2e-05 m" in message
    assert "Fix:" in message and not (tmp_path / "run").exists()
