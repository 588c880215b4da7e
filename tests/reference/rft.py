"""The RFT drag in vectorised numpy: the oracle the compiled kernel is tested against.

``evaluate_reference(term, q, step)`` returns what ``RFTDrag.evaluate`` does
(paper, Eq. RFT; Gray & Hancock 1955), from the term's blocks and its numpy
node tangent ``RFTDrag.tangent``.
"""

import numpy as np


def evaluate_reference(term, q, step, jacobian=True):
    """``evaluate`` in vectorised numpy: the reference of the tests."""
    x, x_old = term.scene.positions(q), term.scene.positions(step.q_old)
    lagged = term.config["lagged_tangent"]
    d_eta = term.eta_par - term.eta_perp
    eye = np.eye(3)
    out = []
    for (nodes, c, edges), dl in zip(term.blocks, term.dl):
        n, m = nodes.shape
        t, dtdX = term.tangent((x_old if lagged else x)[nodes], edges, jacobian and not lagged)
        v = (x[nodes[:, c]] - x_old[nodes[:, c]]) / step.dt - term.u_air
        tv = np.sum(t * v, axis=1)
        Fk = -dl[:, None] * (term.eta_perp * v + d_eta * tv[:, None] * t)
        F = np.zeros((n, 3 * m))
        F[:, 3 * c:3 * c + 3] = Fk
        J = None
        if jacobian:
            dFdX = np.zeros((n, 3, m, 3))
            dFdX[:, :, c, :] = -(dl / step.dt)[:, None, None] * (
                term.eta_perp * eye + d_eta * t[:, :, None] * t[:, None, :])
            if dtdX is not None:
                dFdt = -(dl * d_eta)[:, None, None] * (tv[:, None, None] * eye + t[:, :, None] * v[:, None, :])
                dFdX += np.einsum("nab,nbsc->nasc", dFdt, dtdX)
            J = np.zeros((n, 3 * m, 3 * m))
            J[:, 3 * c:3 * c + 3, :] = dFdX.reshape(n, 3, 3 * m)
        out.append((F, J))
    return out
