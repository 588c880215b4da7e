"""Observables of a run: the terminal velocity (steady state) and the thread shape.

The normalised quantities are in ``gossamer.core.constants``.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from scipy.spatial import cKDTree

QUERY_THREADS_FROM = 1_000  # nodes from which the closest-approach query runs on every thread (benchmarks/thresholds.md)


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
        workers = numba.get_num_threads() if len(x) >= QUERY_THREADS_FROM else 1
        distance, index = cKDTree(x).query(x, k=self.k, workers=workers)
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
