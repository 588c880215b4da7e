"""Elastic rod physics against closed forms and an independent elastica model.

Static states are reached by backward Euler with steps far longer than any
elastic period (inertia m/dt^2 is ~1e-9 of the stiffness), so each converged
step is a static equilibrium to within the Newton tolerance.
"""

import copy

import numpy as np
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


def straight_rod_force():
    """max |F| / EA of a straight unloaded rod (docs/validation.md, elastic table)."""
    sim, _ = static({"threads": {"count": 3, "nodes": 10}, "gravity": {"g": 0.0}}, t_end=1.0)
    force, term = elastic_force(sim, sim.scene.q0)
    return np.max(np.abs(force)) / term.EA


def test_straight_unloaded_rod_feels_no_elastic_force():
    # EA is 5.7e-3 N; a straight unstrained rod must give forces at round-off level only.
    assert straight_rod_force() < 1e-12


def internal_force_balance():
    """Net force, net moment and the change under a translation of the internal forces of a twisted,
    bent state, each relative to the largest nodal force (and the scene's length for the moment)."""
    sim, _ = static({"threads": {"count": 2, "nodes": 8}, "gravity": {"g": 0.0}}, t_end=1.0)
    from gossamer.testing import perturbed_states

    q = perturbed_states(sim.scene, "twisted", seed=3)
    force, _ = elastic_force(sim, q)
    f = sim.scene.positions(force)
    scale = np.max(np.abs(f))
    x = sim.scene.positions(q)
    shifted = q.copy()
    sim.scene.positions(shifted)[:] += np.array([0.3, -1.2, 7.0])
    force2, _ = elastic_force(sim, shifted)
    return (np.linalg.norm(f.sum(axis=0)) / scale,
            np.linalg.norm(np.cross(x, f).sum(axis=0)) / (scale * sim.scene.reference_length),
            np.max(np.abs(force2 - force)) / scale)


def test_internal_forces_balance_and_are_translation_invariant():
    # Internal forces: zero net force and zero net moment about the origin, and the same after a shift.
    net_force, net_moment, shift = internal_force_balance()
    assert net_force < 1e-9 and net_moment < 1e-9 and shift < 1e-9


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


def cantilever_small_load_error():
    """(tip deflection / Euler-Bernoulli - 1, Euler-Bernoulli deflection / L) of the cantilever under its weight."""
    sim, EI, w, dl, L, tip = cantilever(g=0.0981)
    # Euler-Bernoulli for the rod's own point loads w dl at distances a = 1.5 dl, ..., L
    # from the clamp (the paper's lumping: a full edge mass on every thread node).
    a = dl * (np.arange(1, 40) + 0.5)
    expected = np.sum(w * dl * a ** 2 * (3 * L - a) / (6 * EI))
    return -tip[2] / expected - 1, expected / L


def test_cantilever_small_load_matches_euler_bernoulli():
    error, deflection = cantilever_small_load_error()
    assert deflection < 1e-3  # small load: geometric nonlinearity ~ (delta/L)^2 < 1e-6
    # DER bending converges as dl^2 (39 free edges: ~1e-3); measured -5.1e-4, the bound 1.5 times that.
    assert abs(error) < 7.5e-4


def cantilever_large_deflection_error():
    """(tip error in y / L, in x / L, elastica deflection / L) of the cantilever under 12 g."""
    sim, EI, w, dl, L, tip = cantilever(g=9.81 * 12)
    x_ref, y_ref = elastica_tip(EI, w, dl, L)
    return (tip[2] - y_ref) / L, (tip[0] - x_ref) / L, -y_ref / L


def test_cantilever_large_deflection_matches_elastica():
    error_y, error_x, deflection = cantilever_large_deflection_error()
    assert deflection > 0.3  # genuinely large deflection
    # Same dl^2 discretisation error as above (measured 1.51e-4 L in y, 3.2e-5 L in x); bounds 1.5 times that.
    assert abs(error_y) < 2.3e-4 and abs(error_x) < 4.8e-5


def stretched_rod_strain_error():
    """max |strain / (P/EA) - 1| over the edges of a rod pulled by a tip load P (strain 0.18)."""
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
    return np.max(np.abs(strain / (P / EA) - 1))


def test_stretched_rod_follows_EA_strain():
    # Each edge carries the tension P exactly: strain = P/EA.
    assert stretched_rod_strain_error() < 1e-8


def twisted_rod():
    """(max |theta / (T L / GJ) - 1| over the twist angles' rate and the end angle, max |x_perp| (m))
    of a straight rod twisted by an end moment T."""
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
    expected = T * L / GJ
    error = max(abs(theta[9] / expected - 1), np.max(np.abs(np.diff(theta) / (expected / 9) - 1)))
    x = sim.scene.positions(sim.integrator.q)
    return error, np.max(np.abs(x[:, 1:]))


def test_twisted_rod_torque_is_GJ_theta_over_L():
    # End angle T L / GJ and a uniform twist rate; the rod stays straight under pure twist.
    error, off_axis = twisted_rod()
    assert error < 1e-8 and off_axis < 1e-12
