"""v_bar against the number of threads n_t up to 100, by the terminal-state solve (docs/results.md).

The paper's setting (cases/paper/multi_thread_*.toml: l_t = 0.5 m, Y = 20 GPa,
mu = 18.37e-6 Pa s, 1 mg spider, far field E0 = 7.41 kV/m of the Morley fit)
at the lifts F_l_bar = Q_t E0 / W_s of the paper's lift campaign, each case
solved with time.mode = "terminal". Rows already in the CSV are kept (the
script resumes); --plot redraws the figure from the CSV alone.

    .venv/bin/python docs/scripts/terminal_nt_curve.py                 # compute what is missing, draw
    .venv/bin/python docs/scripts/terminal_nt_curve.py --plot          # draw only

The curve uses N_t = nodes_for(n_t); rows at other N_t (``--nodes``) sit in the CSV beside it
and are drawn as crosses. ``--distribution`` takes the charge rules: tip, uniform (the line
density, converged in N_t) and equal (the paper's literal equal share per node).
"""

from __future__ import annotations

import argparse
import csv
import sys
import time
from pathlib import Path

from gossamer import load_case
from gossamer.drivers.simulation import Simulation

ROOT = Path(__file__).resolve().parents[2]
CSV = ROOT / "docs" / "results" / "terminal_nt.csv"
PNG = ROOT / "docs" / "images" / "terminal_vbar_nt.png"
COUNTS = [1, 2, 3, 4, 6, 8, 12, 16, 24, 32, 48, 64, 100]
LIFTS = [1.5, 2.5, 3.75]
E0, W_S = 7.41e3, 1e-6 * 9.81
COLUMNS = ["distribution", "F_l_bar", "n_t", "N_t", "Q_t", "status", "v_t", "v_bar", "tip_spread",
           "cone_half_angle", "F_v_bar", "YI_bar", "stable", "growth_rate", "escapes", "steps",
           "newton_iterations", "wall_time", "warnings", "message"]


def nodes_for(distribution: str, n_t: int) -> int:
    """N_t: 100 (the paper's) where affordable; uniform (and equal) charge puts a charge on every
    node, so its Coulomb pairs grow as (n_t N_t)^2 and N_t is lowered for many threads."""
    if distribution == "tip" or n_t <= 8:
        return 100
    return 50 if n_t <= 16 else 25


def solve(distribution: str, lift: float, n_t: int, nodes: int) -> dict:
    Q = lift * W_S / E0
    case = load_case(ROOT / "cases" / "paper" / "multi_thread_tip.toml",
                     [f"threads.count={n_t}", f"threads.nodes={nodes}", f"charge.total={Q!r}",
                      f'charge.distribution="{distribution}"',
                      'time.mode="terminal"', "output.vtk=false", "output.progress=0.0"])
    wall = time.perf_counter()
    s = Simulation(case, None, echo=False).run()
    return {"distribution": distribution, "F_l_bar": lift, "n_t": n_t, "N_t": nodes, "Q_t": Q,
            "status": s["status"], "v_t": s["terminal_velocity"], "v_bar": s["v_bar"],
            "tip_spread": s["tip_spread"], "cone_half_angle": s["cone_half_angle"], "F_v_bar": s["F_v_bar"],
            "YI_bar": s["YI_bar"], "stable": s["terminal"]["stable"], "growth_rate": s["terminal"]["growth_rate"],
            "escapes": s["terminal"]["escapes"], "steps": s["steps"] + s["rejected_steps"],
            "newton_iterations": s["newton_iterations"], "wall_time": time.perf_counter() - wall,
            "warnings": " | ".join(s["warnings"]), "message": s["message"]}


def read_rows() -> list[dict]:
    if not CSV.exists():
        return []
    with open(CSV, newline="") as handle:
        return list(csv.DictReader(handle))


def write_rows(rows) -> None:
    CSV.parent.mkdir(parents=True, exist_ok=True)
    rows = sorted(rows, key=lambda r: (r["distribution"], float(r["F_l_bar"]), int(r["n_t"]), int(r["N_t"])))
    with open(CSV, "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=COLUMNS)
        writer.writeheader()
        writer.writerows(rows)


def plot(rows) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.2))
    styles = {"tip": "o-", "uniform": "s--", "equal": "d:"}
    colours = dict(zip(LIFTS, ["tab:blue", "tab:orange", "tab:green"]))
    for distribution in ("tip", "uniform", "equal"):
        for lift in LIFTS:
            # Solves that did not converge are drawn open too, at the state they reached.
            pts = sorted((int(r["n_t"]), float(r["v_bar"]), float(r["tip_spread"]),
                          str(r["stable"]) == "True" and r["status"] == "finished")
                         for r in rows if r["distribution"] == distribution and float(r["F_l_bar"]) == lift
                         and r["v_bar"] not in ("", None) and int(r["N_t"]) == nodes_for(distribution, int(r["n_t"])))
            if not pts:
                continue
            n, v, s, stable = zip(*pts)
            label = f"{distribution}, F_l_bar = {lift:g}"
            ax.plot(n, v, styles[distribution], color=colours[lift], label=label, ms=4)
            bx.plot(n, s, styles[distribution], color=colours[lift], label=label, ms=4)
            open_ = [i for i, ok in enumerate(stable) if not ok]  # not shown stable: open markers
            for a, y in ((ax, v), (bx, s)):
                a.plot([n[i] for i in open_], [y[i] for i in open_], styles[distribution][0], ms=7,
                       mfc="white", color=colours[lift])
    extra = [r for r in rows if r["status"] == "finished"
             and int(r["N_t"]) != nodes_for(r["distribution"], int(r["n_t"]))]
    for r in extra:  # the same case at another N_t: the discretisation's share of a step in the curve
        colour = colours.get(float(r["F_l_bar"]), "k")
        label = f"{r['distribution']}, N_t = {r['N_t']}"
        ax.plot(int(r["n_t"]), float(r["v_bar"]), "x", color=colour, ms=7, label=label)
        bx.plot(int(r["n_t"]), float(r["tip_spread"]), "x", color=colour, ms=7, label=label)
    for a in (ax, bx):
        a.set_xscale("log")
        a.set_xlabel("number of threads n_t")
        a.axvline(8, color="0.7", lw=0.8, zorder=0)
        a.grid(alpha=0.3)
    ax.set_ylabel("v_bar = mu v_t n_t l_t / (Q_t E0 - W_s)")
    ax.set_title("terminal velocity (the paper stopped at n_t = 8; open: not converged or not shown stable)",
                 fontsize=8)
    bx.set_ylabel("tip spread / l_t")
    bx.set_title("cone: largest horizontal tip distance")
    ax.legend(fontsize=6, loc="upper right", ncol=2)
    fig.tight_layout()
    PNG.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(PNG, dpi=120)
    print(f"wrote {PNG}")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--plot", action="store_true", help="only redraw the figure from the CSV")
    p.add_argument("--distribution", nargs="*", default=["tip", "uniform"])
    p.add_argument("--max-n", type=int, default=100, help="largest n_t to compute")
    p.add_argument("--lifts", type=float, nargs="*", default=LIFTS)
    p.add_argument("--counts", type=int, nargs="*", default=COUNTS, help="the n_t to compute")
    p.add_argument("--nodes", type=int, help="N_t for every case (default: 100, fewer for many uniform threads)")
    args = p.parse_args(argv)
    rows = read_rows()
    if not args.plot:
        done = {(r["distribution"], float(r["F_l_bar"]), int(r["n_t"]), int(r["N_t"])) for r in rows}
        for distribution in args.distribution:
            for lift in args.lifts:
                for n_t in args.counts:
                    nodes = args.nodes or nodes_for(distribution, n_t)
                    if n_t > args.max_n or (distribution, lift, n_t, nodes) in done:
                        continue
                    row = solve(distribution, lift, n_t, nodes)
                    rows.append(row)
                    write_rows(rows)
                    print(f"{distribution:7s} F_l_bar={lift:<5g} n_t={n_t:3d} N_t={row['N_t']:3d} "
                          f"{row['status']:8s} v_bar={row['v_bar']:.5f} spread={row['tip_spread']:.4f} "
                          f"stable={row['stable']} escapes={row['escapes']} steps={row['steps']} "
                          f"wall={row['wall_time']:.1f} s", flush=True)
    plot(rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
