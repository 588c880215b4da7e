"""The numbers of docs/validation.md: each generated block of the page is one section here.

    .venv/bin/python docs/scripts/validation.py                  # print every section
    .venv/bin/python docs/scripts/validation.py --doc docs/validation.md      # write them into the page
    .venv/bin/python docs/scripts/validation.py --check docs/validation.md    # compare; exit 1 on a change
    .venv/bin/python docs/scripts/validation.py --only elastic,gorham         # some sections

A section is a function that runs its cases and returns markdown; the page holds it between
``<!-- BEGIN validation NAME -->`` and ``<!-- END validation NAME -->``. The measurements reuse the
tests' own set-ups (tests/test_elastic.py, tests/test_validation.py), so a page number and the bound
the suite asserts come from the same run. No timings are written: the blocks are reproducible.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "docs" / "scripts"))
import test_elastic as elastic  # noqa: E402
import test_slender_body as hydro  # noqa: E402
import blocks  # noqa: E402
from blocks import table  # noqa: E402
from test_validation import (G, L_T, M_S, MU, Q_S, R_S, R_T, RHO, eta_parallel, rigid_thread,  # noqa: E402
                             run, single, two_threads_opening)

from gossamer.core.registry import build_registry  # noqa: E402

MORLEY = build_registry().fields["morley"]()
M_T = RHO * np.pi * R_T ** 2 * L_T
DRAG = eta_parallel() * L_T + 6 * np.pi * MU * R_S   # eta_par l_t + 6 pi mu r_s (N s/m)
SECTIONS = {}


def section(function):
    SECTIONS[function.__name__] = function
    return function


def below(value: float) -> str:
    """A round-off-level measurement as the power of ten above it: 'below 1e-15', or 'exactly 0'."""
    return f"below 1e{math.ceil(math.log10(abs(value)))}" if value else "exactly 0"


@section
def elastic_rods() -> str:
    net_force, net_moment, shift = elastic.internal_force_balance()
    small, small_deflection = elastic.cantilever_small_load_error()
    error_y, error_x, large_deflection = elastic.cantilever_large_deflection_error()
    twist, off_axis = elastic.twisted_rod()
    rows = [
        ["straight unloaded rod", "zero force", f"max \\|F\\| {below(elastic.straight_rod_force())} EA"],
        ["internal forces (twisted, bent state)", "zero net force and moment; translation invariance",
         f"net force {below(net_force)}, net moment {below(net_moment)}, change under a shift "
         f"{below(shift)} of the largest nodal force"],
        ["stretched rod, tip load P", "strain P/EA on every edge",
         f"rel. error {below(elastic.stretched_rod_strain_error())}"],
        ["twisted rod, end moment T", "theta = T L / GJ, uniform twist rate",
         f"rel. error {below(twist)}; off the axis {below(off_axis)} m"],
        [f"cantilever under its weight, small load (delta/L = {small_deflection:.0e})",
         "Euler-Bernoulli for the rod's lumped point loads", f"rel. error {small:+.1e} (N_t = 40)"],
        [f"cantilever, large deflection (delta/L = {large_deflection:.2f})",
         "inextensible elastica (scipy `solve_bvp`, tol 1e-10) with the same loading",
         f"tip error {error_y:+.1e} L in y, {error_x:+.1e} L in x"],
    ]
    return table(["check", "reference", "measured"], rows)


@section
def terminal_velocity() -> str:
    E0, Q = 1.0e4, 1.5e-9
    v_t = ((Q + Q_S) * E0 - (M_S + M_T) * G) / DRAG
    rows = []
    for rule in ("tip", "uniform", "equal"):
        _, s = run(single({"model": "uniform", "E0": E0}, Q, rule, t_end=4.0))
        rows.append([rule, f"{s['terminal_velocity']:.6f}", f"{v_t:.6f}",
                     f"{s['terminal_velocity'] / v_t - 1:+.1e}", f"{s['steady_time']:.2f} s"])
    return table(["charge", "v at t = 4 s (m/s)", "closed form v_t (m/s)", "rel. error", "steady after"], rows)


@section
def morley_chamber() -> str:
    rows = []
    for Y, label, with_z in ((2e12, "Y = 2e12 Pa", True), (20e9, "Y = 20 GPa (silk)", False)):
        for rule in ("tip", "uniform"):
            cells = [label, rule]
            for dt in (4e-3, 1e-3, 2.5e-4):
                raw = single({"model": "morley"}, 1.373e-9, rule, t_end=0.15, dt_initial=dt, dt_max=dt)
                raw["threads"]["youngs_modulus"] = Y
                sim, _ = run(raw)
                track = np.asarray(sim.spider_track)
                x0 = sim.scene.positions(sim.scene.q0)
                z, v = rigid_thread(sim.scene.charge, x0[:, 2] - x0[0, 2], MORLEY, 0.15, track[:, 0])
                cell = f"{np.abs(track[:, 2] - v).max():.1e} m/s"
                cells.append(cell + (f", {np.abs(track[:, 1] - z).max():.1e} m" if with_z else ""))
            rows.append(cells)
    return table(["thread", "charge", "dt = 4 ms", "dt = 1 ms", "dt = 0.25 ms"], rows)


@section
def chamber_charges() -> str:
    E0 = MORLEY.far_field()
    hover = ((M_S + M_T) * G - Q_S * E0) / E0
    q85 = ((M_S + M_T) * G + DRAG * 0.085 - Q_S * E0) / E0
    rows = [["far-field hover threshold ((m_s + m_t) g - Q_s E0)/E0", f"{hover * 1e9:.3f} nC", "-"],
            ["charge for a steady 8.5 cm/s", f"{q85 * 1e9:.3f} nC", "-"]]
    for Q in (1.373e-9, 1.28e-9):
        raw = single({"model": "morley"}, Q, "tip", t_end=2.0)
        raw["time"]["dt_max"] = 1e-2
        sim, s = run(raw)
        track = np.asarray(sim.spider_track)
        peak = np.argmax(track[:, 2])
        rows.append([f"{Q * 1e9:.3f} nC, tip", f"z(2 s) = {track[-1, 1] * 1e3:.1f} mm, v(2 s) = "
                     f"{track[-1, 2]:.5f} m/s", f"v(0.1 s) = {np.interp(0.1, track[:, 0], track[:, 2]):.4f} m/s, "
                     f"peak {track[peak, 2]:.4f} m/s at t = {track[peak, 0]:.3f} s; "
                     f"steady: {'yes' if s['steady'] else 'no'}"])
    rows.append(["relaxation time (m_s + m_t)/(eta_par l_t + 6 pi mu r_s)", f"{(M_S + M_T) / DRAG:.3f} s", "-"])
    return table(["quantity", "value", "remark"], rows)


@section
def gorham_threshold() -> str:
    rows = []
    for mass in (0.1e-6, 0.5e-6, 1e-6, 2e-6):
        low, high = 0.8 * mass * G / 120, 1.2 * mass * G / 120
        for _ in range(12):
            mid = 0.5 * (low + high)
            raw = single({"model": "gorham"}, -mid, t_end=1.0)
            raw["spider"] = {"mass": mass, "charge": 0.0}
            _, s = run(raw)
            low, high = (low, mid) if s["final_velocity"][2] > 0 else (mid, high)
        q = 0.5 * (low + high)
        rows.append([f"{mass * 1e6:.1f} mg", f"{q * 1e9:.3f} nC ({q / mass * 1e3:.2f} nC/mg)",
                     f"{mass * G / 120 * 1e9:.3f} nC"])
    return table(["spider mass", "simulated threshold", "force balance m g/\\|E0\\|"], rows)


@section
def two_threads() -> str:
    rows, fine = [], []
    for nodes, dt_max in ((40, None), (80, None), (40, 5e-3), (40, 2.5e-3), (40, 1.25e-3)):
        s = two_threads_opening(nodes, dt_max)
        fine.append(s)
        rows.append([str(nodes), "adaptive (default)" if dt_max is None else f"{dt_max:g} s", str(s["steps"]),
                     f"{s['tip_spread']:.5f}", f"{s['cone_half_angle']:.4f}",
                     f"{s['min_thread_distance'] * 1e6:.2f} um at {s['min_thread_distance_time'] * 1e3:.0f} ms"])
    half, quarter = fine[-2], fine[-1]                  # first order in dt: Richardson's extrapolation
    rows.append(["40", "extrapolated to 0", "-", f"{2 * quarter['tip_spread'] - half['tip_spread']:.5f}",
                 f"{2 * quarter['cone_half_angle'] - half['cone_half_angle']:.4f}", "-"])
    return table(["N_t", "dt_max", "steps", "tip spread R/L", "cone half-angle (deg)", "closest approach"], rows)


@section
def thread_length() -> str:
    rows = []
    for length in (0.5, 1.0):
        log = np.log(length / R_T)
        one = 1 / (2 * np.pi / (log - 0.5) + 6 * np.pi * R_S / length)   # mu l_t / (eta_par l_t + 6 pi mu r_s)
        rows.append([f"{length} m", "one thread, closed form", f"{one:.3f}", "-", "-", "-"])
        for rule in ("tip", "uniform"):
            sim, s = run_case(f"multi_thread_{rule}.toml", [f"threads.length={length}", "time.t_end=3"])
            rows.append([f"{length} m", sim.case["charge"]["distribution"], f"{s['v_bar']:.3f}", f"{s['terminal_velocity']:.3f}",
                         f"{s['tip_spread']:.3f}", f"{s['cone_half_angle']:.1f} deg"])
    return table(["l_t", "charge", "v_bar", "v_t (m/s)", "tip_spread", "cone half-angle"], rows)


@section
def lagged_tangent() -> str:
    rows = []
    for lagged in (False, True):
        _, s = run_case("multi_thread_tip.toml", [f"plugins.rft_drag.lagged_tangent={str(lagged).lower()}"])
        rows.append(["lagged" if lagged else "exact", str(s["steps"]), str(s["newton_iterations"]),
                     f"{s['final_velocity'][2]:.5f}"])
    return table(["tangent", "steps", "Newton iterations", "v_z at 1 s (m/s)"], rows)


@section
def slender_body_thread() -> str:
    rows = []
    for direction in ("axial", "normal"):
        reference = hydro.drag_per_thread(direction, hydro.L, hydro.A, hydro.MU, hydro.PANELS)
        errors = hydro.isolated_errors(direction)
        rft = hydro.filaments(100)[0]
        rft_drag = (rft.eta_par if direction == "axial" else rft.eta_perp) * hydro.L
        rows.append([direction, f"{reference * 1e6:.5f}", f"{hydro.cylinder_asymptote(direction) * 1e6:.5f}",
                     f"{rft_drag * 1e6:.5f}", *(f"{100 * e:.4f} %" for e in errors)])
    return table(["motion", "panel model (uN at 1 m/s)", "cylinder asymptotics", "RFT (the paper's)",
                  "N_t = 50", "N_t = 100", "N_t = 200"], rows)


@section
def slender_body_pair() -> str:
    rows = []
    for separation in (0.05, 0.01, 0.001):
        for direction in ("axial", "normal", "binormal"):
            ratio, errors = hydro.interaction_errors(direction, separation)
            rows.append([f"{separation * 1e3:g} mm", direction, f"{ratio:.4f}", *(f"{e:.1e}" for e in errors)])
    return table(["distance", "motion", "drag of a pair / isolated (panel model)", "error at N_t = 100",
                  "N_t = 200"], rows)


def run_case(file: str, sets: list[str]):
    """A paper case with ``--set`` overrides, no output written: (Simulation, summary)."""
    from gossamer.core.case import load_case
    from gossamer.drivers.simulation import Simulation

    case = load_case(ROOT / "cases" / "paper" / file, [*sets, "output.vtk=false", "output.progress=0"])
    sim = Simulation(case, None, echo=False)
    summary = sim.run()
    assert summary["status"] == "finished", summary["message"]
    return sim, summary


if __name__ == "__main__":
    sys.exit(blocks.main(SECTIONS, "validation", __doc__.split("\n\n")[0]))
