"""Physical constants and the paper's characteristic and normalised quantities (Sec. III A).

With Q_t the charge of all threads, E0 the far field of the field model,
W_s = m_s g the spider's weight, mu the air viscosity and I = pi r_t^4 / 4:

    F_l_bar  = Q_t E0 / W_s                                    (normalised lift)
    F_v_bar  = mu n_t^2 sqrt(g) l_t^(7/2) / (k_e Q_t^2)         (normalised viscous force)
    YI_bar   = n_t^2 Y I / (k_e Q_t^2)                          (Eq. normBend)
    v_charac = (Q_t E0 - W_s) / (mu n_t l_t),  v_bar = v_t / v_charac   (Eq. normV)
    tau      = m_s / (mu n_t l_t)   the relaxation time of the spider's speed (s)
"""

from __future__ import annotations

import math

COULOMB_CONSTANT = 8.9875517923e9  # N m^2 / C^2 (CODATA; the paper rounds it to 9e9)

QUANTITIES = ("n_t", "l_t", "m_s", "g", "W_s", "I_t", "Y", "Q_t", "mu", "E0",
              "F_l_bar", "F_v_bar", "YI_bar", "v_charac", "tau")


def coulomb_constant(data) -> float:
    """The case's Coulomb constant: ``[plugins.coulomb] coulomb_constant``, else CODATA's (N m^2/C^2)."""
    plugins = data["plugins"] if "plugins" in data else {}
    value = (plugins.get("coulomb") or {}).get("coulomb_constant")
    return COULOMB_CONSTANT if value is None else float(value)


def normalised_quantities(data, E0: float | None) -> dict[str, float | None]:
    """Every quantity of ``QUANTITIES`` for a resolved case (a dict of sections or a ``Case``); None where undefined.

    ``E0`` is the far field (V/m) or None without a field; k_e is the case's (``coulomb_constant``).
    """
    k_e = coulomb_constant(data)
    spider, threads = data["spider"], data["threads"]
    g = data["gravity"]["g"]
    n, l_t = threads["count"], threads["length"]
    inertia = math.pi * threads["radius"] ** 4 / 4.0
    W_s = spider["mass"] * g
    Q = data["charge"]["total"] if "charge" in data else None
    mu = data["air"]["viscosity"] if "air" in data else None
    out: dict[str, float | None] = dict(
        n_t=n, l_t=l_t, m_s=spider["mass"], g=g, W_s=W_s, I_t=inertia, Y=threads["youngs_modulus"],
        Q_t=Q, mu=mu, E0=E0, F_l_bar=None, F_v_bar=None, YI_bar=None, v_charac=None, tau=None)
    if Q is not None and E0 is not None and W_s > 0:
        out["F_l_bar"] = Q * E0 / W_s
    if Q:
        out["YI_bar"] = n ** 2 * threads["youngs_modulus"] * inertia / (k_e * Q ** 2)
        if mu is not None:
            out["F_v_bar"] = mu * n ** 2 * math.sqrt(g) * l_t ** 3.5 / (k_e * Q ** 2)
    if mu:
        out["tau"] = spider["mass"] / (mu * n * l_t)
        if Q is not None and E0 is not None:
            out["v_charac"] = (Q * E0 - W_s) / (mu * l_t * n)
    return out
