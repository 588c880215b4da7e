"""Elastic rod physics against closed forms and an independent elastica model.

Static states are reached by backward Euler with steps far longer than any
elastic period (inertia m/dt^2 is ~1e-9 of the stiffness), so each converged
step is a static equilibrium to within the Newton tolerance.
"""

import copy

import numpy as np
import pytest
from scipy.integrate import solve_bvp

import loads
from gossamer import case_from_dict
from gossamer.core.registry import plugin_manager
from gossamer.drivers.simulation import Simulation

MANAGER = plugin_manager(extra_plugins=[loads])


def merge(base, extra):
    out = copy.deepcopy(base)
    for key, value in extra.items():
        if isinstance(value, dict):
            out[key] = merge(out.get(key, {}), value)
        else:
            out[key] = value
    return out


def static(raw, t_end=20.0, dt=1.0):
    raw = merge({"time": {"t_end": t_end, "dt_initial": dt, "dt_max": dt},
                 "solver": {"ftol": 1e-10}, "output": {"progress": 0.0}}, raw)
    sim = Simulation(case_from_dict(raw), out_dir=None, manager=MANAGER, echo=False)
    summary = sim.run()
    assert summary["status"] == "finished", summary["message"]
    return sim, summary


def elastic_force(sim, q):
    term = next(t for t in sim.terms if t.name == "elastic_rod")
    term.accept_step(q, None)
    total = np.zeros(sim.scene.ndof)
    for idx, (f, _) in zip(term.stencils(), term.evaluate(q, None, jacobian=False)):
        total += np.bincount(idx.ravel(), weights=f.ravel(), minlength=sim.scene.ndof)
    return total, term


def test_straight_unloaded_rod_feels_no_elastic_force():
    sim, _ = static({"threads": {"count": 3, "nodes": 10}, "gravity": {"g": 0.0}}, t_end=1.0)
    force, term = elastic_force(sim, sim.scene.q0)
    # EA is 5.7e-3 N; a straight unstrained rod must give forces at round-off level only.
    assert np.max(np.abs(force)) < 1e-12 * term.EA


def test_internal_forces_balance_and_are_translation_invariant():
    sim, _ = static({"threads": {"count": 2, "nodes": 8}, "gravity": {"g": 0.0}}, t_end=1.0)
    from gossamer.testing import perturbed_states

    q = perturbed_states(sim.scene, "twisted", seed=3)
    force, _ = elastic_force(sim, q)
    f = sim.scene.positions(force)
    # Internal forces: zero net force and zero net moment about the origin.
    scale = np.max(np.abs(f))
    assert np.linalg.norm(f.sum(axis=0)) < 1e-9 * scale
    x = sim.scene.positions(q)
    assert np.linalg.norm(np.cross(x, f).sum(axis=0)) < 1e-9 * scale * sim.scene.reference_length
    shifted = q.copy()
    sim.scene.positions(shifted)[:] += np.array([0.3, -1.2, 7.0])
    force2, _ = elastic_force(sim, shifted)
    np.testing.assert_allclose(force2, force, atol=1e-9 * scale)


ROD = {"threads": {"count": 1, "nodes": 40, "length": 0.1, "radius": 1e-4, "direction": [1.0, 0.0, 0.0]},
       "spider": {"charge": 0.0}}


def rod_constants(sim):
    """EI, load per length w, edge length, and the free length from the clamp to the tip.

    Nodes 0 and 1 are held, so edge 0 and its material frame are clamped. DER
    frames and twist live on edges, and the bending energy at node 1 spans the
    Voronoi length around it, so the beam is clamped at the mid-point of edge 0:
    the free length is l_t - dl/2 (taking node 1 as the clamp instead would be
    off by O(dl/L), 5 % here).
    """
    th = sim.scene.case["threads"]
    r, Y = th["radius"], th["youngs_modulus"]
    EI = Y * np.pi * r ** 4 / 4
    w = th["density"] * np.pi * r ** 2 * sim.scene.case["gravity"]["g"]
    dl = th["length"] / th["nodes"]
    return EI, w, dl, th["length"] - 0.5 * dl


def elastica_tip(EI, w, dl, L):
    """Inextensible elastica clamped at s=0, loaded like the discrete rod (along -y).

    The nodes at s = 1.5 dl, 2.5 dl, ..., L (from the clamp) carry w dl each,
    i.e. a uniform load w on [dl, L + dl/2] by the midpoint rule: the shear
    beyond s is V(s) = w (L + dl/2 - max(s, dl)).
    theta' = M/EI, M' = V cos(theta), theta(0) = 0, M(L) = 0; returns (x, y) of the tip.
    """
    def rhs(s, u):
        theta, m, x, y = u
        shear = w * (L + 0.5 * dl - np.maximum(s, dl))
        return np.vstack([m / EI, shear * np.cos(theta), np.cos(theta), np.sin(theta)])

    def bc(a, b):
        return np.array([a[0], b[1], a[2], a[3]])

    s = np.linspace(0, L, 400)
    guess = np.zeros((4, s.size))
    guess[2] = s
    sol = solve_bvp(rhs, bc, s, guess, tol=1e-10, max_nodes=100000)
    assert sol.success
    return sol.y[2, -1], sol.y[3, -1]


def cantilever(g):
    raw = merge(ROD, {"gravity": {"g": g}, "constraints": {"fixed_nodes": [0, 1], "fixed_twist": [0]}})
    sim, summary = static(raw)
    EI, w, dl, L = rod_constants(sim)
    x = sim.scene.positions(sim.integrator.q)
    tip = x[sim.scene.tip_nodes[0]] - 0.5 * (x[0] + x[1])  # from the clamp at mid-edge 0
    return sim, EI, w, dl, L, tip


def test_cantilever_small_load_matches_euler_bernoulli():
    sim, EI, w, dl, L, tip = cantilever(g=0.0981)
    # Euler-Bernoulli for the rod's own point loads w dl at distances a = 1.5 dl, ..., L
    # from the clamp (the paper's lumping: a full edge mass on every thread node).
    a = dl * (np.arange(1, 40) + 0.5)
    expected = np.sum(w * dl * a ** 2 * (3 * L - a) / (6 * EI))
    assert expected / L < 1e-3  # small load: geometric nonlinearity ~ (delta/L)^2 < 1e-6
    # DER bending converges as dl^2 (39 free edges: ~1e-3); measured -5.1e-4, the bound 1.5 times that.
    assert -tip[2] == pytest.approx(expected, rel=7.5e-4)


def test_cantilever_large_deflection_matches_elastica():
    sim, EI, w, dl, L, tip = cantilever(g=9.81 * 12)
    x_ref, y_ref = elastica_tip(EI, w, dl, L)
    assert -y_ref / L > 0.3  # genuinely large deflection
    # Same dl^2 discretisation error as above (measured 1.51e-4 L in y, 3.2e-5 L in x); bounds 1.5 times that.
    assert tip[2] == pytest.approx(y_ref, abs=2.3e-4 * L)
    assert tip[0] == pytest.approx(x_ref, abs=4.8e-5 * L)


def test_stretched_rod_follows_EA_strain():
    P = 1e-3
    raw = {"threads": {"count": 1, "nodes": 10, "length": 0.1},
           "gravity": {"g": 0.0}, "spider": {"charge": 0.0},
           "constraints": {"fixed_nodes": [0], "fixed_twist": [0]},
           "plugins": {"extra": ["point_load"], "point_load": {"node": 10, "force": [0.0, 0.0, P]}}}
    sim, _ = static(raw, t_end=5.0)
    th = sim.scene.case["threads"]
    EA = th["youngs_modulus"] * np.pi * th["radius"] ** 2
    z = sim.scene.positions(sim.integrator.q)[:, 2]
    z0 = sim.scene.positions(sim.scene.q0)[:, 2]
    strain = np.diff(z[[0, *range(1, 11)]]) / np.diff(z0[[0, *range(1, 11)]]) - 1
    # Each edge carries the tension P exactly: strain = P/EA (0.18 here).
    np.testing.assert_allclose(strain, P / EA, rtol=1e-8)


def test_twisted_rod_torque_is_GJ_theta_over_L():
    T = 1e-15
    raw = {"threads": {"count": 1, "nodes": 10, "length": 0.1, "direction": [1.0, 0.0, 0.0]},
           "gravity": {"g": 0.0}, "spider": {"charge": 0.0},
           "constraints": {"fixed_nodes": [0, 1], "fixed_twist": [0]},
           "solver": {"reference_force": 1e-11},  # moments ~1e-15 N m: scale the residual to them
           "plugins": {"extra": ["point_load"], "point_load": {"edge": 9, "moment": T}}}
    sim, _ = static(raw, t_end=5.0)
    th = sim.scene.case["threads"]
    GJ = th["youngs_modulus"] / (2 * (1 + th["poisson_ratio"])) * np.pi * th["radius"] ** 4 / 2
    theta = sim.scene.thetas(sim.integrator.q)
    L = th["length"] - th["length"] / th["nodes"]  # between the mid-points of edge 0 and edge 9
    assert theta[9] == pytest.approx(T * L / GJ, rel=1e-8)
    np.testing.assert_allclose(np.diff(theta), T * L / GJ / 9, rtol=1e-8)  # uniform twist rate
    # The rod stays straight under pure twist.
    x = sim.scene.positions(sim.integrator.q)
    assert np.max(np.abs(x[:, 1:])) < 1e-12
