"""The automatic settings: what a run chooses for the ``[time]`` and ``[solver]`` keys left at ``auto``.

Two facts of the scene decide (benchmarks/thresholds.md has the measurements):

- **whether the full LU pays.** A Newton-Krylov scene (Coulomb's far pairs
  applied matrix-free) with up to ``FALLBACK_UP_TO`` charged nodes solves its
  first step on the full LU and falls back to it where GMRES fails; above,
  the full LU costs more than about 100 lean ones, so every solve stays on
  the lean preconditioner, and the tolerance is the campaign tolerance of
  docs/accuracy.md (ftol 1e-5: the same errors to two digits).
- **whether the start is crowded.** Without the full LU the first step must
  suit the lean preconditioner, which misses the repulsion between close
  threads: its scale is t_c = sqrt(m / k) of a thread node (mass m) in the
  stiffness k = 2 k_e |q_i q_k| / d^3 of the closest charged pair at the
  start (distance d). The first step is ``FIRST_STEP_SHARE`` t_c (at most
  1e-4 s). Below ``CROWDED_BELOW`` the start is crowded: the step rule then
  counts GMRES iterations too while the crowd lasts (``CROWD_LASTS`` t_c),
  aims at longer steps, and rejects a diverging Newton solve early.

Everything else keeps the defaults that serve small scenes best: the paper's
step rule from dt = 1e-4 s, ftol 1e-8, the full-LU fallback. A key the case
gives is used as given; the run's description lists each automatic choice
with its reason.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from gossamer.core.constants import coulomb_constant
from gossamer.core.errors import CaseError

FALLBACK_UP_TO = 1_500   # charged nodes: above, the full LU's counted work exceeds ~100 lean ones
FIRST_STEP_SHARE = 0.2   # first step, as a share of the crowd's time scale t_c
CROWDED_BELOW = 1e-5     # s: a t_c below this is a crowded start (the lean LU then limits dt to ~t_c)
CROWD_LASTS = 1000.0     # t_c: GMRES iterations steer the step rule this long (the crowd's unfolding)
PLAIN = {"controller": "paper", "dt_initial": 1e-4, "target_iterations": 4, "target_linear_iterations": 0,
         "target_linear_until": 0.0, "ftol": 1e-8, "max_iterations": 25, "divergence_factor": 0.0}
INTERNAL = ("target_iterations", "target_linear_iterations", "target_linear_until")
CROWDED = {"controller": "newton", "target_iterations": 6, "target_linear_iterations": 5, "max_iterations": 12,
           "divergence_factor": 10.0}
# GMRES iterations per Newton iteration that a term's own unknowns add at any dt (the slender-body drags, 4-6
# for dt from 1e-6 to 7e-8 s at 16 threads' start bundle, benchmarks/thresholds.md): added to the crowded
# start's linear target, which would otherwise shrink dt without end.
SYSTEM_LINEAR = 5


@dataclass
class Settings:
    """The resolved ``[time]`` and ``[solver]`` tables of a run and, per automatic key, why."""

    time: dict
    solver: dict
    chosen: dict[str, tuple[object, str]] = field(default_factory=dict)  # "time.dt_initial" -> (value, why)

    def notes(self) -> list[str]:
        return [f"{key} = {value!r}: {why}" for key, (value, why) in self.chosen.items()]


def crowd_time(scene, case) -> float:
    """t_c = sqrt(m / k) of the closest charged pair at the start (s); inf with fewer than two charges."""
    nodes = scene.charged_nodes[scene.charged_nodes != 0]
    if nodes.size < 2:
        return math.inf
    from scipy.spatial import cKDTree

    x = scene.positions(scene.q0)[nodes]
    distance, _ = cKDTree(x).query(x, k=2)
    d = float(distance[:, 1].min())
    q = float(np.abs(scene.charge[nodes]).max())
    if d <= 0.0 or q == 0.0:
        return math.inf
    stiffness = 2.0 * coulomb_constant(case) * q * q / d ** 3
    mass = float(scene.mass[3 * nodes].min())  # the first position DOF of each node
    return math.sqrt(mass / stiffness)


def refuse_impossible(case, solver: dict, assembler) -> None:
    """Combinations of given keys that no scene of this kind can honour."""
    if solver["fallback"] is True and solver["preconditioner"] == "full":
        raise CaseError(case.source, "solver.fallback", "the full preconditioner has no fallback (it is the full LU)",
                        'remove solver.fallback, or use solver.preconditioner = "lean"')
    if solver["preconditioner"] == "ring" and not assembler.matrix_free:
        raise CaseError(case.source, "solver.preconditioner", "the ring preconditioner needs a Newton-Krylov solve, "
                        "and this scene's Jacobian is assembled whole (no all-pairs Coulomb term)",
                        'remove solver.preconditioner, or give the threads uniform charge on more nodes')


def automatic_settings(case, scene, assembler) -> Settings:
    """Resolve the ``auto`` keys of ``case``'s [time] and [solver] for its scene and assembly.

    Raises CaseError for given keys that cannot work together in this scene, before anything is written.
    """
    time, solver = dict(case["time"]), dict(case["solver"])
    for key in INTERNAL:  # the newton rule's targets: chosen here, not case keys
        time[key] = "auto"
    chosen: dict[str, tuple[object, str]] = {}
    refuse_impossible(case, solver, assembler)

    def choose(table, section, key, value, why):
        if table[key] == "auto":
            table[key] = value
            chosen[f"{section}.{key}"] = (value, why)

    charged = int(scene.charged_nodes.size)
    large = assembler.matrix_free and charged > FALLBACK_UP_TO
    if large:
        choose(solver, "solver", "fallback", False,
               f"{charged} charged nodes, above {FALLBACK_UP_TO}: the full LU costs more than rejecting a step")
        choose(solver, "solver", "ftol", 1e-5, "too large for the full LU: the campaign tolerance (docs/accuracy.md)")
    else:
        why = "Newton-Krylov" if assembler.matrix_free else "direct LU"
        choose(solver, "solver", "fallback", True, f"{why} with {charged} charged nodes: the full LU pays")
    t_c = crowd_time(scene, case) if not solver["fallback"] and assembler.matrix_free else math.inf
    crowded = t_c < CROWDED_BELOW
    if math.isfinite(t_c):
        first = min(PLAIN["dt_initial"], float(f"{FIRST_STEP_SHARE * t_c:.2g}"))
        choose(time, "time", "dt_initial", first,
               f"{FIRST_STEP_SHARE} x the start's Coulomb time scale {t_c:.2g} s (no full LU for the first step)")
    if crowded:
        why = f"crowded start (Coulomb time scale {t_c:.2g} s below {CROWDED_BELOW:g} s)"
        if any(term.has_action_system for term in assembler.action_terms):
            choose(time, "time", "target_linear_iterations", CROWDED["target_linear_iterations"] + SYSTEM_LINEAR,
                   f"{why}, and {SYSTEM_LINEAR} more for the GMRES iterations of a term's own unknowns")
        for key, value in CROWDED.items():
            table, section = (solver, "solver") if key in solver else (time, "time")
            choose(table, section, key, value, why)
        choose(time, "time", "target_linear_until", float(f"{CROWD_LASTS * t_c:.2g}"),
               f"{CROWD_LASTS:g} x the crowd's time scale")
    for key, value in PLAIN.items():
        table, section = (solver, "solver") if key in solver else (time, "time")
        choose(table, section, key, value, "the default of scenes without a crowded Newton-Krylov start")
    time["dt_initial"] = min(max(time["dt_initial"], time["dt_min"]), time["dt_max"])
    choose(solver, "solver", "stol", 1e-4 * solver["ftol"], "1e-4 ftol")
    return Settings(time, solver, chosen)
