"""Long marches beside the terminal states of the steady lift campaign (docs/results.md).

Each point of the lift figure named here is marched from rest for ``--t-end`` seconds
(dt_max 0.5 s once the threads have spread), in the Morley field as the campaign's cases;
the table docs/results/steady/marches.csv holds the march's state at its end next to the
campaign's terminal state (docs/results/steady/lift.results.csv).

    .venv/bin/python docs/scripts/steady_marches.py            # march the points, write the CSV
    .venv/bin/python docs/scripts/steady_marches.py --terminal-only   # keep the marches, take the campaign's
                                                                      # terminal states afresh
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

from gossamer import load_case
from gossamer.drivers.simulation import Simulation
from gossamer.io.results import read_results

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "docs" / "results" / "steady"
POINTS = [("uniform", 2, 3.75), ("uniform", 4, 2.5), ("uniform", 8, 3.0), ("uniform", 16, 2.5),
          ("tip", 8, 2.5), ("tip", 16, 1.5)]
COLUMNS = ["distribution", "n_t", "F_l_bar", "march_t_end", "march_steady", "march_v_bar", "march_tip_spread",
           "march_cone_half_angle", "march_wall", "terminal_status", "terminal_stable", "terminal_v_bar",
           "terminal_tip_spread", "terminal_cone_half_angle", "terminal_wall"]


def march(distribution: str, n_t: int, lift: float, charge: float, t_end: float) -> dict:
    case = load_case(ROOT / "cases" / "paper" / "multi_thread_tip.toml",
                     [f'charge.distribution="{distribution}"', f"threads.count={n_t}", f"charge.total={charge!r}",
                      f"time.t_end={t_end!r}", "time.dt_max=0.5", "output.vtk=false", "output.progress=0.0"])
    return Simulation(case, None, echo=False).run()


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--t-end", type=float, default=120.0, help="march length (s)")
    p.add_argument("--terminal-only", action="store_true",
                   help="keep the marches of the CSV and take the terminal states from the campaign's table again")
    args = p.parse_args(argv)
    terminal = {(r["charge.distribution"], r["threads.count"], round(r["F_l_bar"], 6)): r
                for r in read_results(DATA / "lift.results.csv")}
    marched = {(r["distribution"], r["n_t"], round(r["F_l_bar"], 6)): r
               for r in read_results(DATA / "marches.csv")} if args.terminal_only else {}
    rows = []
    for distribution, n_t, lift in POINTS:
        t = terminal[(distribution, n_t, lift)]
        if args.terminal_only:
            march_cells = {k: v for k, v in marched[(distribution, n_t, lift)].items() if k.startswith("march_")}
        else:
            s = march(distribution, n_t, lift, t["charge.total"], args.t_end)
            march_cells = {"march_t_end": args.t_end, "march_steady": s["steady"], "march_v_bar": s["v_bar"],
                           "march_tip_spread": s["tip_spread"], "march_cone_half_angle": s["cone_half_angle"],
                           "march_wall": s["wall_time"]}
        rows.append({"distribution": distribution, "n_t": n_t, "F_l_bar": lift, **march_cells,
                     "terminal_status": t["status"], "terminal_stable": t["terminal_stable"],
                     "terminal_v_bar": t["v_bar"], "terminal_tip_spread": t["tip_spread"],
                     "terminal_cone_half_angle": t["cone_half_angle"], "terminal_wall": t["wall_time"]})
        print(rows[-1], flush=True)
    with open(DATA / "marches.csv", "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=COLUMNS)
        writer.writeheader()
        writer.writerows(rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
