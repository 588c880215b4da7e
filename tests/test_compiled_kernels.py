"""The compiled kernels (gossamer_plugins.rod.kernels, gossamer_plugins.rft.kernels) against numpy oracles.

The plugins evaluate through the compiled kernels; the vectorised numpy forms
are the oracles in tests/reference/ (der, rod, rft). Both
compute the same closed forms in a different order of floating-point
operations, so they must agree to round-off: each block's forces and
Jacobians within 1e-12 of the block's largest entry (a few hundred eps of
margin over sums of ~10 terms; any wrong sign or missing term is O(1)).
States: straight, bent and twisted (gossamer.testing.random_state) of
scenes with one to eight threads, tip and uniform charge, with the frames
committed at a nearby old state (so the transport correction is active) and
at the state itself.
"""

from __future__ import annotations

import numpy as np
import pytest

from gossamer.testing import random_state, scene_for, step_context
from gossamer_plugins.rft import kernels as rk
from gossamer_plugins.rft.term import RFTDrag
from gossamer_plugins.rod import kernels as dc
from gossamer_plugins.rod.term import ElasticRod, initial_frames
from reference import der as dk
from reference import rft as rft_reference
from reference import rod as rod_reference
from reference.rod import initial_frames_reference

RTOL = 1e-12
STATES = ("straight", "bent", "twisted")


def case(threads, distribution):
    return {"threads": {"count": threads, "nodes": 9, "length": 0.05, "spacing": 1e-3 if threads < 10 else 1e-4 if threads < 100 else 1e-5},
            "air": {"velocity": [0.01, -0.02, 0.03]},
            "charge": {"total": 2e-9, "distribution": distribution},
            "field": {"model": "morley"}}


# 40 threads: 360 bend stencils, more than one task of the kernels (STENCILS_PER_TASK) but done serially;
# 240 threads: 2,160, enough for the kernels to share their tasks out (PARALLEL_FROM).
SCENES = {(n, d): case(n, d) for n in (1, 3, 8, 40) for d in ("tip", "uniform")} | {(240, "tip"): case(240, "tip")}


def assert_close(actual, expected, what, floor=np.finfo(float).tiny):
    """Agreement to RTOL of the largest entry, or of ``floor`` where that is smaller."""
    expected = np.asarray(expected)
    scale = max(float(np.max(np.abs(expected))), floor) if expected.size else 1.0
    assert actual.shape == expected.shape, what
    err = float(np.max(np.abs(actual - expected))) if expected.size else 0.0
    assert err <= RTOL * scale, f"{what}: max difference {err:.3e}, {err / scale:.2e} of the largest entry"


def assert_blocks_close(blocks, reference, what):
    assert len(blocks) == len(reference)
    for b, ((F, J), (Fr, Jr)) in enumerate(zip(blocks, reference)):
        assert_close(F, Fr, f"{what}, block {b}, F")
        if Jr is None:
            assert J is None, f"{what}, block {b}: a Jacobian where none was asked for"
        else:
            assert_close(J, Jr, f"{what}, block {b}, J")


@pytest.mark.parametrize("carried", [True, False], ids=["carried", "adapted"])
@pytest.mark.parametrize("state", STATES)
@pytest.mark.parametrize("key", sorted(SCENES), ids=lambda k: f"{k[0]}{k[1][0]}")
def test_elastic_rod_matches_numpy_reference(key, state, carried):
    scene = scene_for(SCENES[key])
    term = ElasticRod(scene, {})
    for seed in (0, 1):
        q = random_state(scene, state, seed=seed)
        step = step_context(scene, q, seed=seed + 5)
        term.accept_step(step.q_old if carried else q, step)
        for jacobian in (True, False):
            assert_blocks_close(term.evaluate(q, step, jacobian), rod_reference.evaluate_reference(term, q, step, jacobian),
                                f"{key} {state} seed {seed} jacobian={jacobian}")
        for got, want, name in zip(term.frames(q), rod_reference.frames_reference(term, q), ("t", "a1", "m1", "m2", "ref_twist")):
            assert_close(got, want, f"frames {name}", floor=1.0)   # unit vectors and angles (rad): of order 1


@pytest.mark.parametrize("config", [{"twist": False}, {"bending": False}, {"twist": False, "bending": False}])
def test_elastic_rod_options_match_numpy_reference(config):
    scene = scene_for(SCENES[(3, "uniform")])
    term = ElasticRod(scene, config)
    q = random_state(scene, "twisted", seed=4)
    step = step_context(scene, q)
    term.accept_step(step.q_old, step)
    assert_blocks_close(term.evaluate(q, step), rod_reference.evaluate_reference(term, q, step), str(config))


def test_reference_twist_unwrapping_matches():
    # Previous reference twists on other 2 pi branches: the new one must follow them in both.
    scene = scene_for(SCENES[(3, "tip")])
    term = ElasticRod(scene, {})
    q = random_state(scene, "twisted", seed=2)
    step = step_context(scene, q)
    term.accept_step(step.q_old, step)
    rng = np.random.default_rng(7)
    n = term.ref_twist.size
    term.ref_twist = term.ref_twist + 2 * np.pi * rng.integers(-3, 4, n) + rng.uniform(-3, 3, n)
    got, want = term.frames(q)[4], rod_reference.frames_reference(term, q)[4]
    assert_close(got, want, "reference twist")
    assert np.all(np.abs(got - term.ref_twist) <= np.pi + 1e-12)
    assert_blocks_close(term.evaluate(q, step), rod_reference.evaluate_reference(term, q, step), "branches")


def test_steps_accepted_in_sequence_keep_the_same_state():
    scene = scene_for(SCENES[(3, "uniform")])
    compiled, reference = ElasticRod(scene, {}), ElasticRod(scene, {})
    for k in range(4):
        q = random_state(scene, "twisted", seed=10 + k)
        compiled.accept_step(q, None)
        t, a1, _, _, ref = rod_reference.frames_reference(reference, q)
        reference.tangent, reference.a1, reference.ref_twist = t, a1, ref
        for name in ("tangent", "a1", "ref_twist"):
            assert_close(getattr(compiled, name), getattr(reference, name), f"step {k} {name}")


def test_initial_frames_match_numpy_reference():
    scene = scene_for(SCENES[(8, "tip")])
    rng = np.random.default_rng(3)
    tangent = rng.normal(size=(scene.n_edges, 3))
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    assert_close(initial_frames(scene, tangent), initial_frames_reference(scene, tangent), "initial directors")


def test_transport_matches_numpy_including_antiparallel_tangents():
    rng = np.random.default_rng(11)
    n = 40
    u = rng.normal(size=(n, 3))
    t1 = rng.normal(size=(n, 3))
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    t2 = rng.normal(size=(n, 3))
    t2 /= np.linalg.norm(t2, axis=1, keepdims=True)
    t2[:5] = t1[:5]                         # identity
    t2[5:10] = -t1[5:10]                    # antiparallel: the rotation by pi of the fallback
    t1[10:13] = t2[10:13] = np.eye(3)       # axis tangents: ties in the least aligned axis
    t2[13:16] = -np.eye(3)
    t1[13:16] = np.eye(3)
    assert_close(dc.transport(u, t1, t2), dk.parallel_transport(u, t1, t2), "transport")


@pytest.mark.parametrize("config", [{}, {"lagged_tangent": True}, {"include_spider": False}],
                         ids=["exact", "lagged", "no_spider"])
@pytest.mark.parametrize("state", STATES)
@pytest.mark.parametrize("key", sorted(SCENES), ids=lambda k: f"{k[0]}{k[1][0]}")
def test_rft_matches_numpy_reference(key, state, config):
    scene = scene_for(SCENES[key])
    term = RFTDrag(scene, config)
    for seed in (0, 1):
        q = random_state(scene, state, seed=seed)
        step = step_context(scene, q, seed=seed + 5)
        for jacobian in (True, False):
            assert_blocks_close(term.evaluate(q, step, jacobian), rft_reference.evaluate_reference(term, q, step, jacobian),
                                f"{key} {state} {config} seed {seed} jacobian={jacobian}")


def test_kernels_are_cached_on_disk():
    for kernel in (dc.rod_frames, dc.stretch_forces, dc.bend_twist_forces, rk.rft_forces,
                   dc.initial_directors, dc.transport):
        assert type(kernel._cache).__name__ != "NullCache", kernel


def test_coincident_nodes_give_non_finite_values_where_the_reference_does():
    # Division by a zero edge length follows numpy (inf/NaN, no exception), so the assembler
    # names the term and stencil as it does for the reference.
    scene = scene_for(SCENES[(1, "tip")])
    term = ElasticRod(scene, {})
    q = random_state(scene, "bent", seed=0)
    step = step_context(scene, q)
    term.accept_step(step.q_old, step)
    x = scene.positions(q)
    x[4] = x[3]
    with np.errstate(all="ignore"):
        reference = rod_reference.evaluate_reference(term, q, step)
    for (F, J), (Fr, Jr) in zip(term.evaluate(q, step), reference):
        np.testing.assert_array_equal(np.isfinite(F).all(axis=1), np.isfinite(Fr).all(axis=1))
        np.testing.assert_array_equal(np.isfinite(J).all(axis=(1, 2)), np.isfinite(Jr).all(axis=(1, 2)))
