"""Tests of the thermal updraft, written only against Gossamer's public API.

Run them with the plugin installed (``pip install -e .`` here, or on PYTHONPATH):
``python -m pytest``. Four kinds of test, the ones a new force term needs:

1. the Jacobian is exact (gossamer.testing.check_term), and the check sees a wrong one;
2. closed forms of the force itself at chosen states;
3. consistency with the core: in a uniform updraft (H -> infinity) rft_drag +
   stokes_drag + thermal_updraft is exactly the core's drag with air velocity U e_z;
4. closed forms of whole runs: the terminal velocity in a uniform updraft, and
   the height at which an uncharged spider hovers in an exponential one.
"""

from importlib.metadata import PackageNotFoundError, distribution

import numpy as np
import pytest

from gossamer import build_registry, case_from_dict, plugin_manager, run_case
from gossamer.testing import check_term, random_state, scene_for, step_context, term_force
from gossamer_updraft import updraft
from gossamer_updraft.updraft import ThermalUpdraft

MU = 18.37e-6          # Pa s, the default air viscosity
G = 9.81               # m/s^2
UNIFORM = 1e9          # m: a scale height so large that u(z) = U0 (1 - z/H) differs from U0 by < 1e-8
                       # over the tens of metres a run covers

SMALL = {"threads": {"count": 2, "nodes": 6, "length": 0.05, "spacing": 5e-3},
         "air": {"velocity": [0.01, -0.02, 0.03]}}


def rft_coefficients(length=0.5, radius=300e-9):
    """eta_par, eta_perp (Pa s) of the paper's Eqs. (eta_par, eta_perp), written out here on purpose."""
    log = np.log(length / radius)
    return 2 * np.pi * MU / (log - 0.5), 4 * np.pi * MU / (log + 0.5)


# ---------------------------------------------------------------- 1. exact Jacobian
# check_term: central differences (h = 1e-6 edge lengths; truncation ~h^2, round-off ~eps/h,
# both far below fd_rtol = 1e-5) and a Taylor slope >= 1.8 (2 when exact, 1 when not), on
# straight, bent and twisted states. H = 3 cm is shorter than the 5 cm threads, so du/dz
# (the term that is easy to forget) is as large as the tangent part.
@pytest.mark.parametrize("rft_options", [{}, {"lagged_tangent": True}, {"include_spider": False}])
@pytest.mark.parametrize("options", [{"speed": 0.7, "scale_height": 0.03},
                                     {"speed": -0.3, "scale_height": 0.5}])
def test_jacobian_is_exact(options, rft_options):
    reports = check_term(ThermalUpdraft, dict(SMALL, plugins={"rft_drag": rft_options}), config=options)
    assert len(reports) == 3 * (3 + (rft_options != {"include_spider": False}))   # 3 states x blocks
    assert all(r.scale > 0 for _, r in reports)            # every block has a non-zero derivative


def test_the_check_sees_a_missing_du_dz():
    class Forgetful(ThermalUpdraft):
        def profile(self, z):
            u, _ = super().profile(z)
            return u, np.zeros_like(u)

    # Even with H = 2 m, 40 times the threads, the missing part is a 5e-3 relative error.
    with pytest.raises(AssertionError, match="fails the Jacobian check"):
        check_term(Forgetful, SMALL, states=("straight",), config={"scale_height": 2.0})


# ---------------------------------------------------------------- 2. closed forms of the force
def vertical_case(nodes=8, **extra):
    return {"threads": {"count": 1, "nodes": nodes, "length": 0.5}, "air": {}, **extra}


def test_force_on_a_vertical_thread_is_the_parallel_drag_of_the_local_updraft():
    U0, H = 0.8, 0.2
    scene = scene_for(vertical_case())
    term = ThermalUpdraft(scene, {"speed": U0, "scale_height": H})
    q = scene.q0
    F = term_force(term, q, step_context(scene, q))
    x = scene.positions(q)
    eta_par, _ = rft_coefficients()
    expected = scene.voronoi_length * eta_par * U0 * np.exp(-x[:, 2] / H)     # t = e_z: parallel drag
    expected[0] += 6 * np.pi * MU * 1e-3 * U0 * np.exp(-x[0, 2] / H)          # Stokes on the body, r_s = 1 mm
    F = F[: 3 * scene.n_nodes].reshape(-1, 3)
    # Same few operations in double precision: 1e-12 relative leaves 1e3 eps of margin.
    np.testing.assert_allclose(F[:, 2], expected, rtol=1e-12)
    assert np.all(F[:, :2] == 0.0)


def test_force_on_a_horizontal_thread_is_the_perpendicular_drag():
    U0, H, z = 0.5, 1.0, 0.3
    scene = scene_for({"threads": {"count": 1, "nodes": 8, "length": 0.5, "direction": [1.0, 0.0, 0.0]},
                       "spider": {"position": [0.0, 0.0, z]}, "air": {}})
    term = ThermalUpdraft(scene, {"speed": U0, "scale_height": H})
    F = term_force(term, scene.q0, step_context(scene, scene.q0))[: 3 * scene.n_nodes].reshape(-1, 3)
    _, eta_perp = rft_coefficients()
    expected = scene.voronoi_length * eta_perp * U0 * np.exp(-z / H)          # every node at height z
    expected[0] += 6 * np.pi * MU * 1e-3 * U0 * np.exp(-z / H)
    np.testing.assert_allclose(F[:, 2], expected, rtol=1e-12)
    np.testing.assert_allclose(F[:, :2], 0.0, atol=1e-12 * expected.max())


# ---------------------------------------------------------------- 3. consistency with the core drag
@pytest.mark.parametrize("rft_options", [{}, {"lagged_tangent": True}])
@pytest.mark.parametrize("kind", ["bent", "twisted"])
def test_uniform_updraft_is_the_core_drag_in_moving_air(kind, rft_options):
    U = 0.4
    registry = build_registry()
    still = dict(SMALL, air={"velocity": [0.01, -0.02, 0.03]}, plugins={"rft_drag": rft_options})
    moving = dict(still, air={"velocity": [0.01, -0.02, 0.03 + U]})
    scene, scene_moving = scene_for(still), scene_for(moving)
    q = random_state(scene, kind, seed=3)
    step = step_context(scene, q)
    core = [registry.forces[n] for n in ("rft_drag", "stokes_drag")]
    with_updraft = sum(term_force(cls(scene, rft_options if cls.name == "rft_drag" else {}), q, step)
                       for cls in core)
    with_updraft += term_force(ThermalUpdraft(scene, {"speed": U, "scale_height": UNIFORM}), q, step)
    in_moving_air = sum(term_force(cls(scene_moving, rft_options if cls.name == "rft_drag" else {}), q, step)
                        for cls in core)
    # Equal up to round-off of sums of terms of size |F|, and u(z) = U (1 + O(z/H) = 1e-10).
    np.testing.assert_allclose(with_updraft, in_moving_air, rtol=0, atol=1e-9 * np.abs(in_moving_air).max())


def test_left_out_without_air_and_without_rft_drag():
    assert "no [air] section" in ThermalUpdraft.left_out(scene_for({}))
    disabled = scene_for({"air": {}, "plugins": {"disable": ["rft_drag"]}})
    assert "rft_drag is disabled" in ThermalUpdraft.left_out(disabled)
    assert ThermalUpdraft.left_out(scene_for({"air": {}})) is None


# ---------------------------------------------------------------- 4. closed forms of runs
def manager():
    """The installed plugins, and this one registered by hand when it is not installed (a checkout)."""
    plugins = plugin_manager()
    if not plugins.is_registered(updraft):
        plugins.register(updraft, name="thermal_updraft")
    return plugins


def run(raw):
    return run_case(case_from_dict(raw), out_dir=None, echo=False, manager=manager())


def test_installed_plugin_is_found_through_its_entry_point():
    try:
        points = distribution("gossamer-updraft").entry_points
    except PackageNotFoundError:
        pytest.skip("gossamer-updraft is not installed (pip install -e .): entry point not checked")
    assert [(p.group, p.name, p.value) for p in points] == [
        ("gossamer", "thermal_updraft", "gossamer_updraft.updraft")]
    assert build_registry().forces["thermal_updraft"] is ThermalUpdraft


def test_terminal_velocity_in_a_uniform_updraft_is_shifted_by_its_speed():
    """One straight vertical tip-charged thread in a uniform field E0 and updraft U:

    every node moves at the same v, the thread's RFT drag is eta_par l_t (v - U) (tangent e_z,
    Voronoi lengths summing to l_t), the body's 6 pi mu r_s (v - U), so
        v = U + [(Q_t + Q_s) E0 - (m_s + rho pi r_t^2 l_t) g] / (eta_par l_t + 6 pi mu r_s).
    """
    U, E0, Q_t, Q_s, m_s = 0.3, 1.0e4, 1.2e-9, 3e-12, 1e-6
    raw = {"threads": {"count": 1, "nodes": 8, "length": 0.5}, "air": {},
           "charge": {"total": Q_t, "distribution": "tip"}, "spider": {"charge": Q_s, "mass": m_s},
           "field": {"model": "uniform", "E0": E0}, "time": {"t_end": 8.0},
           "plugins": {"extra": ["thermal_updraft"],
                       "thermal_updraft": {"speed": U, "scale_height": UNIFORM}}}
    summary = run(raw)
    assert summary["status"] == "finished", summary["message"]
    assert "thermal_updraft" in summary["plugins"]
    eta_par, _ = rft_coefficients()
    weight = (m_s + 1200.0 * np.pi * (300e-9) ** 2 * 0.5) * G
    v_t = ((Q_t + Q_s) * E0 - weight) / (eta_par * 0.5 + 6 * np.pi * MU * 1e-3)
    # Transient: the relaxation time M/C = 0.22 s decays over ~60 steps of dt = 0.1 s by
    # (1 + dt C/M)^-60 ~ 1e-10. Newton stops at 1e-8 W per DOF row, so over the 9 nodes v is off by
    # at most 9e-8 W/C = 2e-7 m/s, 2.5e-7 of v (measured: 5e-9). Leaving U out would miss by 40 %.
    assert summary["final_velocity"][2] == pytest.approx(v_t + U, rel=1e-6)
    assert v_t + U > v_t > 0    # the shift is visible: 0.3 m/s on 0.5 m/s


def test_uncharged_spider_hovers_where_the_updraft_drag_balances_its_weight():
    """An uncharged spider under one straight thread in u(z) = U0 exp(-z/H) comes to rest at z*:

        sum_k dl_k eta_par U0 exp(-(z* + s_k)/H) + 6 pi mu r_s U0 exp(-z*/H) = (m_s + m_t) g,

    s_k the height of node k above the spider (k l_t/N_t for a thread that does not stretch), so
        z* = H ln(U0 [6 pi mu r_s + eta_par sum_k dl_k exp(-s_k/H)] / ((m_s + m_t) g)).
    """
    U0, H, m_s, N = 6.0, 0.5, 1e-6, 8
    raw = {"threads": {"count": 1, "nodes": N, "length": 0.5, "youngs_modulus": 2e13}, "air": {},
           "spider": {"mass": m_s, "charge": 0.0}, "time": {"t_end": 6.0},
           "plugins": {"extra": ["thermal_updraft"], "thermal_updraft": {"speed": U0, "scale_height": H}}}
    scene = scene_for(raw)
    s = scene.positions(scene.q0)[:, 2]                                  # straight start: s_k = k l_t / N
    eta_par, _ = rft_coefficients()
    weight = (m_s + 1200.0 * np.pi * (300e-9) ** 2 * 0.5) * G
    drag = 6 * np.pi * MU * 1e-3 + eta_par * np.sum(scene.voronoi_length * np.exp(-s / H))
    z_star = H * np.log(U0 * drag / weight)
    assert 0.1 < z_star < 0.5                                           # it has to rise to get there
    summary = run(raw)
    assert summary["status"] == "finished", summary["message"]
    # Errors: (a) stretching: with Y = 2e13 Pa (EA = 5.7 N) the strain is W/EA = 2e-6, moving s_k
    # by < 1e-6 m (with the default 20 GPa it would be 1.7e-4 m); (b) the approach to z* decays
    # like (1 + dt U(z*)/H)^-steps ~ 1e-13; (c) Newton stops at 1e-8 W per row: v_z off by
    # ~9e-8 W/C = 3e-7 m/s, z* by ~(that)/(U(z*)/H) = 5e-8 m. Measured: 2.4e-7 m, 2e-7 m/s.
    # A wrong profile or a missing body drag (12 % of the drag) would move z* by >= 6 cm.
    assert summary["final_position"][2] == pytest.approx(z_star, abs=1e-5)
    assert abs(summary["final_velocity"][2]) < 1e-5
