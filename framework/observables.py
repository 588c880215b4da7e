"""Observables of a run: terminal velocity, the paper's normalised quantities, thread shape.

Normalised quantities (paper, Sec. III A), with Q_t the charge of all threads,
E0 the far field of the field model, W_s = m_s g, mu the air viscosity:
    v_bar  = mu v_t n_t l_t / (Q_t E0 - W_s)                       (Eq. normV)
    F_l_bar = Q_t E0 / W_s
    F_v_bar = mu n_t^2 sqrt(g) l_t^(7/2) / (k_e Q_t^2)
    YI_bar  = n_t^2 Y I / (k_e Q_t^2),  I = pi r_t^4 / 4          (Eq. normBend)
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree

COULOMB_CONSTANT = 8.9875517923e9  # N m^2 / C^2


def normalised_quantities(case, E0: float | None) -> dict:
    """F_l_bar, F_v_bar, YI_bar and the denominator of v_bar; None where undefined."""
    th, g = case["threads"], case["gravity"]["g"]
    W_s = case["spider"]["mass"] * g
    out = {"E0": E0, "W_s": W_s, "F_l_bar": None, "F_v_bar": None, "YI_bar": None, "v_char": None}
    if not case.has("charge") or case["charge"]["total"] == 0.0:
        return out
    Q, n_t, l_t = case["charge"]["total"], th["count"], th["length"]
    I = math.pi * th["radius"] ** 4 / 4
    out["YI_bar"] = n_t ** 2 * th["youngs_modulus"] * I / (COULOMB_CONSTANT * Q ** 2)
    if case.has("air"):
        mu = case["air"]["viscosity"]
        out["F_v_bar"] = mu * n_t ** 2 * math.sqrt(g) * l_t ** 3.5 / (COULOMB_CONSTANT * Q ** 2)
        if E0 is not None:
            out["v_char"] = (Q * E0 - W_s) / (mu * n_t * l_t)
    if E0 is not None and W_s > 0:
        out["F_l_bar"] = Q * E0 / W_s
    return out


def steady_state(t: np.ndarray, vz: np.ndarray, window: float, rtol: float, v_floor: float) -> dict:
    """Terminal velocity: v_z is steady once its spread over the last ``window`` seconds
    stays below rtol * max(|v_z|, v_floor); steady_time is when v_z last left that band."""
    result = {"steady": False, "terminal_velocity": float(vz[-1]) if len(vz) else None, "steady_time": None}
    if len(t) < 3 or t[-1] - t[0] < window:
        return result
    final = vz[-1]
    band = rtol * max(abs(final), v_floor)
    in_window = t >= t[-1] - window
    if np.ptp(vz[in_window]) > band:
        return result
    outside = np.flatnonzero(np.abs(vz - final) > band)
    result["steady"] = True
    result["steady_time"] = float(t[outside[-1] + 1]) if outside.size else float(t[0])
    return result


class ShapeTracker:
    """Closest approach of two threads over the run, and the final cone's shape."""

    def __init__(self, scene):
        self.scene = scene
        nodes = np.arange(1, scene.n_nodes)
        self.thread_of = scene.node_thread[nodes]
        self.nodes = nodes
        self.min_distance = math.inf
        self.min_distance_time = None
        # 2k nearest neighbours cover k same-thread neighbours on either side, so the
        # closest node of another thread is found whenever it is closer than k edges.
        self.k = min(9, nodes.size)

    def update(self, t: float, q: np.ndarray) -> None:
        if self.scene.n_threads < 2:
            return
        x = self.scene.positions(q)[self.nodes]
        distance, index = cKDTree(x).query(x, k=self.k)
        other = self.thread_of[index] != self.thread_of[:, None]
        if not other.any():
            return
        d = float(distance[other].min())
        if d < self.min_distance:
            self.min_distance, self.min_distance_time = d, t

    def cone(self, q: np.ndarray) -> dict:
        """tip_spread: largest horizontal tip distance from the spider over l_t;
        cone_half_angle: mean angle (deg) between the vertical and spider-to-tip lines."""
        x = self.scene.positions(q)
        rel = x[self.scene.tip_nodes] - x[0]
        horizontal = np.hypot(rel[:, 0], rel[:, 1])
        return {
            "tip_spread": float(horizontal.max() / self.scene.reference_length),
            "cone_half_angle": float(np.degrees(np.arctan2(horizontal, rel[:, 2])).mean()),
            "min_thread_distance": None if math.isinf(self.min_distance) else self.min_distance,
            "min_thread_distance_time": self.min_distance_time,
        }
