"""Checks of the external force plugins: RFT and Stokes drag, Coulomb repulsion, lift, fields.

Tolerances:
- check_term compares J d with central differences (h = 1e-6 relative to the edge
  length); truncation (h^2) and round-off (eps |F|/h ~ 1e-10 relative here) are far
  below its default fd_rtol = 1e-5, while a missing term (e.g. dt_k/dx in RFT, the
  3 r r^T/r^5 part in Coulomb) is an O(1e-2..1) error.
- Its Taylor steps are 0.1..0.0125 edge lengths, so threads are spaced 5 mm apart
  (not the default 100 um): Coulomb's 1/r^3 must vary little over a step.
- Closed forms are evaluated in double precision from the same few operations, so
  rtol = 1e-12 leaves ~1e3 eps of margin; sums over many terms (Newton's third law)
  are compared with 1e-12 times the largest single force.
- Terms linear in q (Stokes, lagged RFT) have Taylor remainders at round-off level,
  for which check_term's fitted rate is noise (see ``assert_affine``); for them the
  Taylor check is replaced by |F(q + s d) - F(q) - s J d| <= 1e-10 |s J d|.
"""

from __future__ import annotations

import numpy as np
import pytest

from gossamer import CaseError, RunFailure, StepContext, build_scene, case_from_dict
from gossamer.core.registry import build_registry
from gossamer.drivers.simulation import build_field
from gossamer.testing import check_term, direction, perturbed_states, step_context
from gossamer_plugins.coulomb.term import Coulomb
from gossamer_plugins.electrostatic_lift import ElectrostaticLift
from gossamer_plugins.fields import GorhamField, MorleyField, UniformField
from gossamer_plugins.rft.term import RFTDrag
from gossamer_plugins.stokes_drag import StokesDrag

K_E = 8.9875517923e9
MU = 18.37e-6
WIND = [0.1, -0.2, 0.3]
REGISTRY = build_registry()


def case(distribution="uniform", field="morley", spider_in_coulomb=False, **threads):
    th = {"count": 2, "nodes": 8, "length": 0.05, "spacing": 5e-3, **threads}
    return {"threads": th, "air": {"velocity": WIND}, "field": {"model": field},
            "charge": {"total": 2e-9, "distribution": distribution, "spider_in_coulomb": spider_in_coulomb}}


def scene_of(raw):
    c = case_from_dict(raw)
    return build_scene(c, build_field(c, REGISTRY))


def full_force(term, q, step):
    """Sum of a term's blocks as a full DOF vector."""
    total = np.zeros(term.scene.ndof)
    for idx, (F, _) in zip(term.stencils(), term.evaluate(q, step, jacobian=False)):
        total += np.bincount(idx.ravel(), weights=F.ravel(), minlength=term.scene.ndof)
    return total


def node_forces(term, q, step):
    """(n_nodes, 3) forces on the node positions."""
    return full_force(term, q, step)[: 3 * term.scene.n_nodes].reshape(-1, 3)


def assert_affine(cls, raw, config=None):
    """For a force linear in q the Taylor remainder must vanish up to round-off."""
    scene = scene_of(raw)
    term = cls(scene, config or {})
    for k, kind in enumerate(("straight", "bent")):
        q = perturbed_states(scene, kind, seed=k)
        step = step_context(scene, q)
        d = direction(scene, np.random.default_rng(k))
        base = term.evaluate(q, step)
        for s in (1e-1, 1e-2):
            shifted = term.evaluate(q + s * d, step, jacobian=False)
            for idx, (F, J), (Fs, _) in zip(term.stencils(), base, shifted):
                sJd = s * np.einsum("nij,nj->ni", J, d[idx])
                assert np.linalg.norm(sJd) > 0
                assert np.linalg.norm(Fs - F - sJd) <= 1e-10 * np.linalg.norm(sJd)


# ---------------------------------------------------------------- Jacobian checks

@pytest.mark.parametrize("distribution", ["tip", "uniform"])
@pytest.mark.parametrize("config", [{}, {"include_spider": False}])
def test_rft_jacobian_exact_tangent(distribution, config):
    check_term(RFTDrag, case(distribution), config=config)


@pytest.mark.parametrize("config", [{"lagged_tangent": True},
                                    {"lagged_tangent": True, "include_spider": False}])
def test_rft_jacobian_lagged_tangent(config):
    # Linear in q: check_term's Taylor remainder is round-off; assert_affine checks it is.
    check_term(RFTDrag, case(), config=config)
    assert_affine(RFTDrag, case(), config)


def test_stokes_jacobian():
    check_term(StokesDrag, case())
    assert_affine(StokesDrag, case())


@pytest.mark.parametrize("distribution", ["tip", "uniform"])
@pytest.mark.parametrize("spider", [False, True])
def test_coulomb_jacobian(distribution, spider):
    check_term(Coulomb, case(distribution, spider_in_coulomb=spider))


@pytest.mark.parametrize("distribution", ["tip", "uniform"])
@pytest.mark.parametrize("field, threads", [
    ("morley", {}),  # varies on mm scales: a 5 cm thread probes it
    ("uniform", {}),
    # E0 alpha z is nearly constant over 5 cm (relative change 1e-5, below FD round-off):
    # use a 500 m thread whose heights reach alpha z ~ 0.1.
    ("gorham", {"length": 500.0, "nodes": 6, "spacing": 1.0}),
])
def test_lift_jacobian(distribution, field, threads):
    check_term(ElectrostaticLift, case(distribution, field, **threads))


# ---------------------------------------------------------------- closed forms

def test_coulomb_two_charges():
    scene = scene_of(case("tip"))
    term = Coulomb(scene)
    assert term.stencils()[0].shape == (1, 6)
    q = perturbed_states(scene, "bent")
    step = step_context(scene, q)
    x = scene.positions(q)
    a, b = scene.tip_nodes
    r = x[a] - x[b]
    dist = np.linalg.norm(r)
    F = node_forces(term, q, step)
    qt = 1e-9  # 2 nC split over two tips
    np.testing.assert_allclose(np.linalg.norm(F[a]), K_E * qt ** 2 / dist ** 2, rtol=1e-12)
    np.testing.assert_allclose(F[a], K_E * qt ** 2 * r / dist ** 3, rtol=1e-12)  # away from b
    np.testing.assert_allclose(F[b], -F[a], rtol=1e-12)
    others = np.setdiff1d(np.arange(scene.n_nodes), [a, b])
    assert np.all(F[others] == 0.0)
    # coulomb_constant scales the force
    F9 = node_forces(Coulomb(scene, {"coulomb_constant": 9e9}), q, step)[a]
    np.testing.assert_allclose(F9, F[a] * 9e9 / K_E, rtol=1e-12)


@pytest.mark.parametrize("spider", [False, True])
def test_coulomb_newton_third_law_and_pair_sum(spider):
    scene = scene_of(case("uniform", spider_in_coulomb=spider, count=3))
    q = perturbed_states(scene, "twisted")
    step = step_context(scene, q)
    F = node_forces(Coulomb(scene), q, step)
    scale = np.abs(F).max()
    np.testing.assert_allclose(F.sum(axis=0), 0.0, atol=1e-12 * scale)
    # against the paper's sum written out pair by pair
    x, charge = scene.positions(q), scene.charge
    nodes = [k for k in range(scene.n_nodes) if charge[k] != 0 and (spider or k != 0)]
    expected = np.zeros_like(F)
    for i in nodes:
        for k in nodes:
            if i != k:
                r = x[i] - x[k]
                expected[i] += K_E * charge[i] * charge[k] * r / np.linalg.norm(r) ** 3
    np.testing.assert_allclose(F, expected, rtol=1e-10, atol=1e-12 * scale)
    assert spider == bool(np.any(F[0] != 0.0))


def test_coulomb_min_distance_and_coincident_nodes():
    scene = scene_of(case("tip"))
    q = scene.q0.copy()
    step = StepContext(t_old=0.25, dt=0.01, q_old=q.copy(), v_old=np.zeros_like(q))
    a, b = scene.tip_nodes
    # Tips start 5 mm apart: a 1 m exclusion distance refuses the case itself, before any step.
    with pytest.raises(CaseError, match=r"\[threads.spacing\] charged nodes start 0.005 m apart"):
        Coulomb(scene, {"min_distance": 1.0})
    term = Coulomb(scene, {"min_distance": 1e-3})
    term.evaluate(q, step)  # 5 mm apart: fine
    scene.positions(q)[b] = scene.positions(q)[a] + [0.0, 5e-4, 0.0]
    with pytest.raises(RunFailure, match=rf"nodes {a} .* {b} .*0.0005 m apart .*t = 0\.26"):
        term.evaluate(q, step)
    # Default: closer than two thread radii (the threads would touch) is refused.
    scene.positions(q)[b] = scene.positions(q)[a] + [0.0, 1.5 * 300e-9, 0.0]
    with pytest.raises(RunFailure, match=r"4.5e-07 m apart \(min_distance 6e-07 m\)"):
        Coulomb(scene).evaluate(q, step)
    scene.positions(q)[b] = scene.positions(q)[a] + [0.0, 2.5 * 300e-9, 0.0]
    Coulomb(scene).evaluate(q, step)


def eta():
    log = np.log(0.05 / 300e-9)
    return 2 * np.pi * MU / (log - 0.5), 4 * np.pi * MU / (log + 0.5)


@pytest.mark.parametrize("along", [True, False])
def test_rft_straight_thread_translation(along):
    axis = np.array([1.0, 2.0, 2.0]) / 3.0
    raw = case(count=1, direction=axis.tolist())
    scene = scene_of(raw)
    np.testing.assert_allclose(scene.voronoi_length.sum(), 0.05, rtol=1e-12)
    w = 0.02 * (axis if along else np.cross(axis, [0.0, 0.0, 1.0]) / np.linalg.norm(np.cross(axis, [0, 0, 1])))
    dt = 1e-3
    q = scene.q0.copy()
    q_old = q.copy()
    scene.positions(q_old)[:] -= dt * (w + np.array(WIND))  # relative velocity w everywhere
    step = StepContext(0.0, dt, q_old, np.zeros_like(q))
    term = RFTDrag(scene, {"include_spider": True})
    F = node_forces(term, q, step)
    coefficient = eta()[0] if along else eta()[1]
    scale = coefficient * 0.05 * np.linalg.norm(w)
    np.testing.assert_allclose(F.sum(axis=0), -coefficient * 0.05 * w, rtol=0, atol=1e-12 * scale)
    # without the spider node: the thread nodes' share, l_t - dl/2
    F_threads = node_forces(RFTDrag(scene, {"include_spider": False}), q, step)
    np.testing.assert_allclose(F_threads.sum(axis=0), -coefficient * (0.05 - 0.05 / 16) * w,
                               rtol=0, atol=1e-12 * scale)


def test_rft_node_tangent_is_normalised_edge_sum():
    # Thread of two nodes: edges spider->1 along z, 1->2 along x; node 1's tangent is (1,0,1)/sqrt2.
    scene = scene_of({"threads": {"count": 1, "nodes": 2, "length": 0.02}, "air": {}})
    q = scene.q0.copy()
    x = scene.positions(q)
    x[:] = [[0, 0, 0], [0, 0, 0.01], [0.01, 0, 0.01]]
    v = np.array([0.3, 0.1, 0.0])
    dt = 1e-2
    q_old = q.copy()
    scene.positions(q_old)[:] -= dt * v
    F = full_force(RFTDrag(scene, {"include_spider": False}), q, StepContext(0.0, dt, q_old, 0 * q))[:9].reshape(3, 3)
    log = np.log(0.02 / 300e-9)  # this thread is 2 cm long
    par, perp = 2 * np.pi * MU / (log - 0.5), 4 * np.pi * MU / (log + 0.5)
    t1 = np.array([1.0, 0.0, 1.0]) / np.sqrt(2)
    t2 = np.array([1.0, 0.0, 0.0])  # tip: its single edge
    dl = 0.01
    for k, t, length in ((1, t1, dl), (2, t2, dl / 2)):
        expected = -length * (perp * v + (par - perp) * t * (t @ v))
        np.testing.assert_allclose(F[k], expected, rtol=1e-12)
    assert np.all(F[0] == 0.0)


def test_rft_lagged_tangent_uses_old_geometry():
    scene = scene_of(case())
    q = perturbed_states(scene, "bent")
    step = step_context(scene, q)
    lagged, exact = RFTDrag(scene, {"lagged_tangent": True}), RFTDrag(scene)
    F_lagged, F_exact = full_force(lagged, q, step), full_force(exact, q, step)
    assert np.linalg.norm(F_lagged - F_exact) > 1e-4 * np.linalg.norm(F_exact)
    # a pure translation keeps the tangents: lagged and exact agree
    shifted = step.q_old.copy()
    scene.positions(shifted)[:] += [1e-4, -2e-4, 3e-4]
    F_lagged, F_exact = full_force(lagged, shifted, step), full_force(exact, shifted, step)
    assert np.linalg.norm(F_lagged - F_exact) <= 1e-12 * np.linalg.norm(F_exact)


def test_stokes_value():
    scene = scene_of(case())
    dt, v = 1e-3, np.array([0.5, -0.25, 1.0])
    q = scene.q0.copy()
    q_old = q.copy()
    q_old[:3] -= dt * v
    F, J = StokesDrag(scene).evaluate(q, StepContext(0.0, dt, q_old, 0 * q))[0]
    c = 6 * np.pi * MU * 1e-3
    np.testing.assert_allclose(F[0], -c * (v - np.array(WIND)), rtol=1e-10)
    np.testing.assert_allclose(J[0], -c / dt * np.eye(3), rtol=1e-14)


def field_formula(name, z):
    return {"uniform": np.full_like(z, -120.0),
            "gorham": -120.0 * np.exp(-3e-4 * z),
            "morley": 2.52e5 * np.exp(-z / 1.51e-3) + 5.07e4 * np.exp(-z / 7.93e-3) + 7.41e3}[name]


@pytest.mark.parametrize("name", ["uniform", "gorham", "morley"])
def test_lift_value(name):
    scene = scene_of(case("uniform", name))
    q = perturbed_states(scene, "bent")
    z = scene.positions(q)[:, 2]
    F = node_forces(ElectrostaticLift(scene), q, step_context(scene, q))
    np.testing.assert_allclose(F[:, 2], scene.charge * field_formula(name, z), rtol=1e-12)
    assert np.all(F[:, :2] == 0.0)
    # The spider node is lifted too: Q_s and the half edges of both threads next to it (2e-9 C on 16 edges).
    np.testing.assert_allclose(F[0, 2], (3e-12 + 2 * 0.5 * 2e-9 / 16) * field_formula(name, z[:1])[0], rtol=1e-12)


@pytest.mark.parametrize("cls, far", [(UniformField, -120.0), (GorhamField, -120.0), (MorleyField, 7.41e3)])
def test_fields_derivative_and_far_field(cls, far):
    field = REGISTRY.fields[cls.name]({"model": cls.name})
    assert isinstance(field, cls) and field.far_field() == far
    z = np.linspace(0.0, 0.05, 11)
    E, dEdz = field.value(z)
    np.testing.assert_allclose(E, field_formula(cls.name, z), rtol=1e-14)
    # central difference: truncation h^2 E'''/6 ~ 1e-14/z1^2 relative, far below 1e-7
    h = 1e-8
    fd = (field.value(z + h)[0] - field.value(z - h)[0]) / (2 * h)
    np.testing.assert_allclose(dEdz, fd, rtol=1e-6, atol=1e-7 * np.abs(E).max())
    custom = cls({"E0": 5.0}).far_field()
    assert custom == 5.0


def test_morley_field_far_below_the_ground_is_infinite_without_a_warning():
    """An iterate 2 m below the ground overflows exp(-z/z1) to inf (the assembler then refuses the
    state and the step is retried smaller); no RuntimeWarning is printed on the way."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        # -z1 ln(1e306/E1): E1 exp(-z/z1) = 1e306 is finite, its derivative 1e306/z1 is not
        just_finite = -1.51e-3 * np.log(1e306 / 2.52e5)
        E, dEdz = MorleyField({}).value(np.array([-2.0, 0.0, just_finite]))
    assert np.isinf(E[0]) and np.isinf(dEdz[0])
    assert E[1] == pytest.approx(7.41e3 + 2.52e5 + 5.07e4, rel=1e-12)
    assert np.isfinite(E[2]) and np.isinf(dEdz[2])


# ---------------------------------------------------------------- left out

def test_left_out_reasons():
    bare = scene_of({"threads": {"count": 2, "nodes": 8, "length": 0.05}})
    assert RFTDrag.left_out(bare) == "no [air] section"
    assert StokesDrag.left_out(bare) == "no [air] section"
    assert Coulomb.left_out(bare) == "fewer than two charged nodes"
    assert ElectrostaticLift.left_out(bare) == "no [field] section"
    field_only = scene_of({"threads": {"count": 2, "nodes": 8, "length": 0.05}, "field": {"model": "gorham"}})
    assert ElectrostaticLift.left_out(field_only) == "no charged node"
    one_thread = scene_of({"threads": {"count": 1, "nodes": 8, "length": 0.05}, "charge": {"distribution": "tip"}})
    assert Coulomb.left_out(one_thread) == "fewer than two charged nodes"
    with_spider = scene_of({"threads": {"count": 1, "nodes": 8, "length": 0.05},
                            "charge": {"distribution": "tip", "spider_in_coulomb": True}})
    assert Coulomb.left_out(with_spider) is None
    full = scene_of(case())
    for cls in (RFTDrag, StokesDrag, Coulomb, ElectrostaticLift):
        assert cls.left_out(full) is None
