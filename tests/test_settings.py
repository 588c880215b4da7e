"""The automatic settings: what a run chooses for the [time] and [solver] keys it was not given, and why.

The rule (gossamer.drivers.settings): small scenes keep the paper's step rule from 1e-4 s with ftol 1e-8 and
the full-LU fallback; a Newton-Krylov scene above FALLBACK_UP_TO charged nodes stays on the lean
preconditioner, with the campaign tolerance, a first step from the start's Coulomb time scale
t_c = sqrt(m / k), and, where t_c is below CROWDED_BELOW, the step rule of crowded starts.
"""

from __future__ import annotations

import math

import pytest

from gossamer import CaseError, case_from_dict
from gossamer.drivers import settings
from gossamer.drivers.simulation import Simulation

# Two threads of 10 nodes, 0.05 m, uniform charge 2e-9 C: node charges 1e-10 C (the line density 2e-8 C/m over
# 5 mm cells); the threads' first nodes start 1e-4 m apart (threads.spacing), the closest charged pair.
SMALL = {"threads": {"count": 2, "nodes": 10, "length": 0.05},
         "charge": {"total": 2e-9, "distribution": "uniform"}, "air": {}, "field": {"model": "uniform"},
         "plugins": {"coulomb": {"jacobian": "matrix_free"}}, "output": {"vtk": False}}
K_E, Q, D = 8.9875517923e9, 1e-10, 1e-4
MASS = 1200.0 * math.pi * (300e-9) ** 2 * 0.005          # rho pi r^2 dl of a thread node (kg)
T_C = math.sqrt(MASS / (2 * K_E * Q * Q / D ** 3))        # 9.7e-8 s (k = 180 N/m): a crowded start


def simulation(raw):
    return Simulation(case_from_dict(raw), None, echo=False)


def test_a_small_scene_keeps_the_plain_defaults_and_says_so():
    sim = simulation(SMALL)
    time, solver = sim.settings.time, sim.settings.solver
    assert (time["controller"], time["dt_initial"], solver["ftol"], solver["stol"], solver["fallback"]) == \
        ("paper", 1e-4, 1e-8, 1e-12, True)
    assert (solver["max_iterations"], solver["divergence_factor"], time["target_linear_iterations"]) == (25, 0.0, 0)
    description = sim.describe()
    assert "automatic solver.fallback = True: Newton-Krylov with 21 charged nodes: the full LU pays" in description
    assert "automatic time.controller = 'paper'" in description


def test_a_scene_too_large_for_the_full_lu_with_a_crowded_start_takes_the_crowded_rule(monkeypatch):
    monkeypatch.setattr(settings, "FALLBACK_UP_TO", 10)     # these 21 charged nodes count as many
    assert T_C < settings.CROWDED_BELOW
    sim = simulation(SMALL)
    time, solver = sim.settings.time, sim.settings.solver
    assert solver["fallback"] is False and solver["ftol"] == 1e-5 and solver["stol"] == pytest.approx(1e-9)
    assert time["dt_initial"] == pytest.approx(settings.FIRST_STEP_SHARE * T_C, rel=3e-2)   # rounded to 2 digits
    assert time["target_linear_until"] == pytest.approx(settings.CROWD_LASTS * T_C, rel=3e-2)
    assert (time["controller"], time["target_iterations"], time["target_linear_iterations"]) == ("newton", 6, 5)
    assert (solver["max_iterations"], solver["divergence_factor"]) == (12, 10.0)
    assert sim.settings.chosen["time.controller"][1].startswith("crowded start (Coulomb time scale 9.7e-08 s")


def test_a_crowded_start_with_slender_body_drag_allows_its_drags_gmres_iterations(monkeypatch):
    """The drags as Newton's unknowns add about SYSTEM_LINEAR GMRES iterations per Newton iteration at any dt:
    without them in the linear target, 16 uniformly charged threads with slender-body drag (1,601 charged
    nodes, F_l_bar = 2.5) shrank dt from 1.3e-6 to 7e-8 s in their first 7e-5 s; with them, dt grew to
    1.8e-3 s by t = 0.02 s."""
    monkeypatch.setattr(settings, "FALLBACK_UP_TO", 10)
    sim = simulation({**SMALL, "air": {"hydrodynamics": "slender_body"}})
    assert sim.settings.time["target_linear_iterations"] == 5 + settings.SYSTEM_LINEAR
    assert sim.settings.chosen["time.target_linear_iterations"][1].endswith(
        "and 5 more for the GMRES iterations of a term's own unknowns")
    assert sim.settings.time["controller"] == "newton"


def test_a_gentle_start_keeps_the_papers_rule_with_a_first_step_from_its_time_scale(monkeypatch):
    monkeypatch.setattr(settings, "FALLBACK_UP_TO", 10)
    gentle = {**SMALL, "threads": {**SMALL["threads"], "spacing": 3e-3}}   # t_c x 30^1.5 = 1.6e-5 s
    assert T_C * 30 ** 1.5 > settings.CROWDED_BELOW
    sim = simulation(gentle)
    assert sim.settings.time["controller"] == "paper" and sim.settings.solver["max_iterations"] == 25
    assert sim.settings.time["dt_initial"] == pytest.approx(settings.FIRST_STEP_SHARE * T_C * 30 ** 1.5, rel=3e-2)
    assert sim.settings.solver["fallback"] is False


def test_keys_the_case_gives_win_and_are_not_listed_as_automatic(monkeypatch):
    monkeypatch.setattr(settings, "FALLBACK_UP_TO", 10)
    given = {**SMALL, "time": {"controller": "paper", "dt_initial": 1e-6},
             "solver": {"ftol": 1e-9, "fallback": True}}
    sim = simulation(given)
    time, solver = sim.settings.time, sim.settings.solver
    assert (time["controller"], time["dt_initial"], solver["ftol"], solver["fallback"]) == ("paper", 1e-6, 1e-9, True)
    assert solver["stol"] == pytest.approx(1e-13)                      # 1e-4 of the given ftol
    assert not {"time.controller", "time.dt_initial", "solver.ftol", "solver.fallback"} & set(sim.settings.chosen)
    summary = sim.run()
    assert "time.controller" not in summary["automatic"] and summary["automatic"]["solver.stol"] == solver["stol"]


def test_an_automatic_key_takes_auto_or_a_value_of_its_type():
    with pytest.raises(CaseError) as error:
        case_from_dict({"solver": {"ftol": "fast"}})
    assert str(error.value) == ("<dict>: [solver.ftol] expected a number, got 'fast'. Fix: set it to a number, "
                                'or "auto" to let the run choose')
    with pytest.raises(CaseError, match=r"\[time\] dt_min <= dt_max does not hold. Fix: choose dt_min below"):
        case_from_dict({"time": {"dt_min": 1.0, "dt_max": 0.1}})
    with pytest.raises(CaseError, match=r"\[time.controller\] 'fastest' is not one of auto, paper, newton"):
        case_from_dict({"time": {"controller": "fastest"}})
    assert case_from_dict({"solver": {"fallback": "auto"}})["solver"]["fallback"] == "auto"


def test_keys_that_cannot_work_together_are_refused_before_anything_is_written(tmp_path):
    full = {**SMALL, "solver": {"preconditioner": "full", "fallback": True}}
    with pytest.raises(CaseError) as error:
        Simulation(case_from_dict(full), tmp_path / "run", echo=False)
    assert str(error.value) == ("<dict>: [solver.fallback] the full preconditioner has no fallback (it is the full "
                                "LU). Fix: remove solver.fallback, or use solver.preconditioner = \"lean\"")
    tip = {**SMALL, "charge": {"total": 2e-9, "distribution": "tip"}, "plugins": {},
           "solver": {"preconditioner": "ring"}}
    with pytest.raises(CaseError, match=r"\[solver.preconditioner\] the ring preconditioner needs a Newton-Krylov"):
        Simulation(case_from_dict(tip), tmp_path / "run", echo=False)
    assert not (tmp_path / "run").exists()
