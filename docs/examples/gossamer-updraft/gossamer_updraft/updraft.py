"""A thermal updraft u(z) = U0 exp(-z/H) along +z, felt through the drag of threads and spider.

Sun-heated ground or a warm prominence sends a plume of rising air whose speed
falls off with height; the paper (Habchi & Jawed 2022, Secs. III-IV) notes that
such thermals may be what lifts larger spiders, and that the cone of several
threads catches more of them. The core's drag terms see one uniform air
velocity, ``[air] velocity``. This term adds the height-dependent part.

RFT drag (``gossamer_plugins.rft.term``) and Stokes drag
(``gossamer_plugins.stokes_drag``) are linear in the air velocity, so the drag
of air moving at u_air + u(z) e_z is the built-in drag at u_air plus

    F_k = dl_k u(z_k) [eta_perp e_z + (eta_par - eta_perp) (t_k . e_z) t_k]    (N, thread nodes)
    F_0 = 6 pi mu r_s u(z_0) e_z                                               (N, spider body)

with dl_k the node's Voronoi length (m), t_k its tangent, eta_par and
eta_perp the RFT coefficients (Pa s), mu the viscosity (Pa s) and r_s the
body radius (m). That is this term's force; it reuses the blocks, Voronoi
lengths, coefficients and tangents of the built-in RFT drag (same options,
read from ``[plugins.rft_drag]``), so the sum is exactly the drag in the
moving air. Its exact Jacobian has two parts:

    dF_k/dz_k = dl_k u'(z_k) [eta_perp e_z + (eta_par - eta_perp) t_z t],   u' = -u/H
    dF_k/dX   = dl_k u(z_k) (eta_par - eta_perp) (t_z I + t e_z^T) dt/dX    (tangent; none if lagged)

The force does not depend on the velocity: the velocity part of the drag is
the built-in terms' job.
"""

import numpy as np

from gossamer import ForceTerm, Key, hookimpl, positive
from gossamer_plugins.rft.term import RFTDrag
from gossamer_plugins.stokes_drag import StokesDrag

E_Z = np.array([0.0, 0.0, 1.0])


class ThermalUpdraft(ForceTerm):
    """Drag of the updraft u(z) e_z; blocks: those of rft_drag, then the spider's z (Stokes part)."""

    name = "thermal_updraft"
    description = "thermal updraft u(z) = U0 exp(-z/H) e_z, felt through the RFT and Stokes drag"
    automatic = False          # only in cases that ask for it: [plugins] extra = ["thermal_updraft"]
    order = 32                 # listed after rft_drag (30) and stokes_drag (31)
    options = {
        "speed": Key("float", 1.0, "m/s", "updraft speed U0 at z = 0 (negative: a downdraft)"),
        "scale_height": Key("float", 2.0, "m", "height H over which the updraft falls by a factor e",
                            positive),
    }

    @classmethod
    def left_out(cls, scene):
        reason = RFTDrag.left_out(scene)
        if reason:
            return f"{reason}; the updraft acts through the drag"
        if "rft_drag" in scene.case["plugins"]["disable"]:
            return "rft_drag is disabled; the updraft acts through it"
        return None

    def __init__(self, scene, config=None):
        super().__init__(scene, config)          # checks [plugins.thermal_updraft]
        plugins = scene.case["plugins"]
        # The built-in drag, with the case's own rft_drag options: same blocks, lengths, tangents.
        self.rft = RFTDrag(scene, plugins.get("rft_drag", {}))
        body = "stokes_drag" not in plugins["disable"] and StokesDrag.left_out(scene) is None
        self.body = StokesDrag(scene).coefficient if body else None   # 6 pi mu r_s (N s/m)

    def profile(self, z):
        """u(z) (m/s) and du/dz (1/s), vectorised over the heights z (m)."""
        u = self.config["speed"] * np.exp(-z / self.config["scale_height"])
        return u, -u / self.config["scale_height"]

    def stencils(self):
        blocks = self.rft.stencils()
        if self.body is not None:
            blocks.append(self.scene.node_dofs([0])[:, 2:])          # the spider's z DOF, width 1
        return blocks

    def evaluate(self, q, step, jacobian=True):
        rft, scene = self.rft, self.scene
        x = scene.positions(q)
        lagged = rft.config["lagged_tangent"]
        x_tangent = scene.positions(step.q_old) if lagged else x
        d_eta = rft.eta_par - rft.eta_perp
        out = []
        for (nodes, c, edges), dl in zip(rft.blocks, rft.dl):
            n, m = nodes.shape
            t, dtdX = rft.tangent(x_tangent[nodes], edges, jacobian and not lagged)
            u, dudz = self.profile(x[nodes[:, c], 2])
            r = rft.eta_perp * E_Z + d_eta * t[:, 2:3] * t           # (eta_perp I + d_eta t t^T) e_z
            F = np.zeros((n, 3 * m))
            F[:, 3 * c:3 * c + 3] = (dl * u)[:, None] * r
            J = None
            if jacobian:
                dFdX = np.zeros((n, 3, m, 3))
                dFdX[:, :, c, 2] = (dl * dudz)[:, None] * r           # the updraft changes with height
                if dtdX is not None:                                  # and the tangent with the nodes
                    dFdt = (dl * u * d_eta)[:, None, None] * (t[:, 2, None, None] * np.eye(3)
                                                              + t[:, :, None] * E_Z)
                    dFdX += np.einsum("nab,nbsc->nasc", dFdt, dtdX)
                J = np.zeros((n, 3 * m, 3 * m))
                J[:, 3 * c:3 * c + 3, :] = dFdX.reshape(n, 3, 3 * m)
            out.append((F, J))
        if self.body is not None:
            u, dudz = self.profile(x[:1, 2])
            out.append(((self.body * u)[:, None], (self.body * dudz)[:, None, None] if jacobian else None))
        return out


@hookimpl
def gossamer_register_forces(registry):
    registry.add_force(ThermalUpdraft)
