"""The elastic rod in vectorised numpy: the oracle the compiled kernels are tested against.

``frames_reference(term, q)``, ``evaluate_reference(term, q, step)`` and
``initial_frames_reference(scene, tangent)`` return what ``ElasticRod.frames``,
``ElasticRod.evaluate`` and ``initial_frames`` do, from the kernels of
``der`` (Bergou et al. 2008/2010).
"""

import numpy as np

from reference import der


def frames_reference(term, q):
    """Reference frames transported in time to q, material frames and reference twist (numpy)."""
    t = term.tangents(q)
    a1 = der.parallel_transport(term.a1, term.tangent, t)
    a1 -= np.sum(a1 * t, axis=1, keepdims=True) * t
    a1 /= np.linalg.norm(a1, axis=1, keepdims=True)
    a2 = der.cross(t, a1)
    m1, m2 = der.material_frame(a1, a2, term.scene.thetas(q))
    ref_twist = der.reference_twist(a1[term.e_idx], a1[term.f_idx], t[term.e_idx], t[term.f_idx],
                                    term.ref_twist)
    return t, a1, m1, m2, ref_twist


def evaluate_reference(term, q, step, jacobian=True):
    """``evaluate`` by the vectorised numpy kernels (der_kernels): the reference of the tests."""
    x = term.scene.positions(q)
    edges = term.scene.edge_nodes
    _, grad_s, hess_s = der.stretch(x[edges[:, 0]], x[edges[:, 1]], term.rest, term.EA)
    t, a1, m1, m2, ref_twist = frames_reference(term, q)
    n = term.bend_nodes
    x0, x1, x2 = x[n[:, 0]], x[n[:, 1]], x[n[:, 2]]
    grad_b = np.zeros((len(n), 11))
    hess_b = np.zeros((len(n), 11, 11))
    if term.config["bending"]:
        e, f = term.e_idx, term.f_idx
        _, g, h = der.bend(x0, x1, x2, m1[e], m2[e], m1[f], m2[f], term.kappa_bar, term.l_k, term.EI)
        grad_b += g
        hess_b += h
    if term.config["twist"]:
        theta = term.scene.thetas(q)
        _, g, h = der.twist(x0, x1, x2, theta[term.e_idx], theta[term.f_idx], ref_twist,
                            term.twist_bar, term.l_k, term.GJ)
        grad_b += g
        hess_b += h
    grad_b = der.transport_correction(grad_b, x0, x1, x2, term.tangent[term.e_idx], term.tangent[term.f_idx])
    return [(-grad_s, -hess_s if jacobian else None), (-grad_b, -hess_b if jacobian else None)]


def initial_frames_reference(scene, tangent):
    """``initial_frames`` by numpy, one vectorised transport per position along the threads."""
    a1 = np.empty_like(tangent)
    n_per = scene.nodes_per_thread
    first = np.arange(scene.n_threads) * n_per
    a1[first], _ = der.frames_from_tangents(tangent[first])
    # Transport edge by edge along all threads at once (a loop over the N_t edges of a thread).
    for k in range(1, n_per):
        a1[first + k] = der.parallel_transport(a1[first + k - 1], tangent[first + k - 1], tangent[first + k])
    return a1
