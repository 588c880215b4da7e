"""Full versions of the validation tests; prints the numbers quoted in docs/validation.md.

    .venv/bin/python docs/scripts/validation.py
"""

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "tests"))
from test_validation import (G, L_T, M_S, MU, Q_S, R_S, R_T, RHO, eta_parallel, rigid_thread,  # noqa: E402
                             run, single)

from gossamer.core.registry import build_registry  # noqa: E402

REGISTRY = build_registry()
MORLEY = REGISTRY.fields["morley"]()
m_t = RHO * np.pi * R_T ** 2 * L_T
c = eta_parallel() * L_T + 6 * np.pi * MU * R_S


def terminal_velocity():
    print("## single vertical thread, uniform field E0 = 1e4 V/m, Q_t = 1.5 nC, N_t = 100")
    E0, Q = 1.0e4, 1.5e-9
    v_t = ((Q + Q_S) * E0 - (M_S + m_t) * G) / c
    for mode in ("tip", "uniform", "equal"):
        _, s = run(single({"model": "uniform", "E0": E0}, Q, mode, t_end=4.0))
        print(f"{mode:8s} v = {s['terminal_velocity']:.6f} m/s, closed form {v_t:.6f}, "
              f"rel. error {s['terminal_velocity'] / v_t - 1:+.2e}, steady after {s['steady_time']:.2f} s")


def morley():
    print("## Morley chamber against the rigid-thread ODE (t <= 0.15 s, fixed dt)")
    for Y in (20e9, 2e12):
        for mode in ("tip", "uniform"):
            for dt in (4e-3, 1e-3, 2.5e-4):
                raw = single({"model": "morley"}, 1.373e-9, mode, t_end=0.15, dt_initial=dt, dt_max=dt)
                raw["threads"]["youngs_modulus"] = Y
                sim, _ = run(raw)
                track = np.asarray(sim.spider_track)
                x0 = sim.scene.positions(sim.scene.q0)
                z, v = rigid_thread(sim.scene.charge, x0[:, 2] - x0[0, 2], MORLEY, 0.15, track[:, 0])
                print(f"Y={Y:.0e} {mode:8s} dt={dt:.2e}: max|dz|={np.abs(track[:, 1] - z).max():.2e} m, "
                      f"max|dv|={np.abs(track[:, 2] - v).max():.2e} m/s")
    print("## charges")
    E0 = MORLEY.far_field()
    hover = ((M_S + m_t) * G - Q_S * E0) / E0
    q85 = ((M_S + m_t) * G + c * 0.085 - Q_S * E0) / E0
    print(f"far-field hover threshold {hover * 1e9:.4f} nC; charge for 8.5 cm/s {q85 * 1e9:.4f} nC")
    for Q in (1.28e-9, 1.373e-9):
        raw = single({"model": "morley"}, Q, "tip", t_end=2.0)
        raw["time"]["dt_max"] = 1e-2
        sim, s = run(raw)
        track = np.asarray(sim.spider_track)
        print(f"Q={Q * 1e9:.3f} nC: z(2 s)={track[-1, 1]:.4f} m, v(2 s)={track[-1, 2]:.5f} m/s, "
              f"max v={track[:, 2].max():.5f} m/s at t={track[np.argmax(track[:, 2]), 0]:.3f} s, "
              f"steady={s['steady']}")


def gorham():
    print("## Gorham threshold: bisection on the charge for the sign of v_z at t = 1 s")
    for mass in (0.1e-6, 0.5e-6, 1e-6, 2e-6):
        low, high = 0.8 * mass * G / 120, 1.2 * mass * G / 120
        for _ in range(12):
            mid = 0.5 * (low + high)
            raw = single({"model": "gorham"}, -mid, t_end=1.0)
            raw["spider"] = {"mass": mass, "charge": 0.0}
            _, s = run(raw)
            low, high = (low, mid) if s["final_velocity"][2] > 0 else (mid, high)
        q = 0.5 * (low + high)
        print(f"m={mass * 1e6:.1f} mg: threshold {q * 1e9:.3f} nC = {q / mass * 1e3:.3f} nC/mg; "
              f"force balance m g/|E0| = {mass * G / 120 * 1e9:.3f} nC")


if __name__ == "__main__":
    terminal_velocity()
    morley()
    gorham()
