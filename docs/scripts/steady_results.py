"""The tables of docs/results.md's steady-state sections and of docs/beyond-the-paper.md, from the
campaigns' results.csv.

    .venv/bin/python docs/scripts/steady_results.py                         # print every table
    .venv/bin/python docs/scripts/steady_results.py --doc docs/results.md   # write a page's tables into it
    .venv/bin/python docs/scripts/steady_results.py --check docs/results.md # compare; exit 1 on a change

The campaigns are the sweep files of cases/steady/, run with
``mpirun -n 2 gossamer sweep cases/steady/NAME.sweep.toml --out runs/steady/NAME``; their
tables are kept as docs/results/steady/NAME.results.csv, which this script reads. Each
table is a block ``<!-- BEGIN steady NAME -->`` ... ``<!-- END steady NAME -->`` of the page.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "docs" / "scripts"))
import blocks  # noqa: E402
from blocks import table  # noqa: E402

from gossamer.io.results import read_results  # noqa: E402

DATA = ROOT / "docs" / "results" / "steady"
SECTIONS = {}


def section(function):
    SECTIONS[function.__name__] = function
    return function


def rows_of(campaign: str) -> list[dict]:
    return read_results(DATA / f"{campaign}.results.csv")


def answered(row: dict) -> bool:
    """A converged terminal state shown stable (or not checked)."""
    return row["status"] == "finished" and row.get("terminal_stable") is not False


def cell(row: dict | None, key: str = "v_bar", digits: int = 3) -> str:
    """A value, in brackets where the state is not an answer (not converged, or unstable)."""
    if row is None:
        return "-"
    value = row.get(key)
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "failed" if row["status"] != "finished" else "-"
    text = f"{value:.{digits}f}"
    return text if answered(row) else f"({text})"


def key(value):
    """A parameter value as a key: floats to 6 significant digits (1.5 is the sweep's 1.4999999999999998)."""
    return float(f"{value:.6g}") if isinstance(value, float) else value


def by(rows, *keys):
    """Rows keyed by the values of ``keys``."""
    return {tuple(key(r[k]) for k in keys): r for r in rows}


def slope(rows, low: float = 1.5) -> float:
    """Least-squares slope of v_bar against F_l_bar over the answered lifts F_l_bar >= low."""
    pts = [(r["F_l_bar"], r["v_bar"]) for r in rows if r["F_l_bar"] >= low and answered(r)]
    if len(pts) < 3:
        return math.nan
    x, y = np.array(pts).T
    return float(np.polyfit(x, y, 1)[0])


@section
def lift() -> str:
    rows = rows_of("lift")
    lifts = sorted({key(r["F_l_bar"]) for r in rows})
    counts = sorted({r["threads.count"] for r in rows})
    index = by(rows, "charge.distribution", "threads.count", "F_l_bar")
    out = []
    for rule in ("tip", "uniform"):
        for n in counts:
            members = [index[(rule, n, f)] for f in lifts if (rule, n, f) in index]
            out.append([rule, str(n)] + [cell(index.get((rule, n, f))) for f in lifts]
                       + [f"{slope(members):+.3f}"])
    header = ["charge", "n_t"] + [f"{f:g}" for f in lifts] + ["slope, F_l_bar >= 1.5"]
    return table(header, out)


@section
def lift_shape() -> str:
    rows = rows_of("lift")
    index = by(rows, "charge.distribution", "threads.count", "F_l_bar")
    counts = sorted({r["threads.count"] for r in rows})
    out = []
    for rule in ("tip", "uniform"):
        for n in counts:
            line = [rule, str(n)]
            for f in (1.5, 2.5, 3.75):
                r = index.get((rule, n, f))
                line.append("-" if r is None else f"{cell(r, 'tip_spread')}, {cell(r, 'cone_half_angle', 1)} deg")
            members = [r for (d, k, _), r in index.items() if d == rule and k == n]
            walls = [r["wall_time"] for r in members]
            line.append(f"{sum(1 for r in members if not answered(r))} of {len(members)}")
            line.append(f"{max(r['terminal_escapes'] or 0 for r in members)}")
            line.append(f"{np.median(walls):.2g} / {max(walls):.2g}")
            out.append(line)
    header = ["charge", "n_t", "F_l_bar = 1.5: spread, cone", "2.5", "3.75", "not answered", "most escapes",
              "wall s (median / max)"]
    return table(header, out)


def plateau(campaign: str, parameter: str, label: str) -> str:
    rows = rows_of(campaign)
    index = by(rows, "charge.distribution", "threads.count", parameter)
    values = sorted({key(r[parameter]) for r in rows})
    counts = sorted({r["threads.count"] for r in rows})
    out = []
    for rule in ("tip", "uniform"):
        for n in counts:
            members = [index[(rule, n, v)] for v in values if (rule, n, v) in index]
            good = [r["v_bar"] for r in members if answered(r)]
            x_name = {"air.viscosity": "F_v_bar", "threads.youngs_modulus": "YI_bar"}[parameter]
            out.append([rule, str(n), f"{members[0][x_name]:.2g} ... {members[-1][x_name]:.2g}",
                        f"{min(good):.4f} ... {max(good):.4f}" if good else "-",
                        f"{(max(good) - min(good)) / np.mean(good):.1e}" if good else "-",
                        f"{sum(1 for r in members if not answered(r))} of {len(members)}"])
    return table(["charge", "n_t", label, "v_bar (answered states)", "spread of v_bar / mean", "not answered"], out)


@section
def viscous() -> str:
    return plateau("viscous", "air.viscosity", "F_v_bar")


@section
def stiffness() -> str:
    return plateau("stiffness", "threads.youngs_modulus", "YI_bar")


@section
def resolution() -> str:
    rows = rows_of("resolution")
    index = by(rows, "charge.distribution", "threads.count", "F_l_bar", "threads.nodes")
    out = []
    for rule in ("tip", "uniform"):
        for n in sorted({r["threads.count"] for r in rows}):
            for f in sorted({key(r["F_l_bar"]) for r in rows}):
                line = [rule, str(n), f"{f:g}"]
                got = [index.get((rule, n, f, k)) for k in (50, 100, 200)]
                line += [cell(r, "v_bar", 5) for r in got]
                line += [cell(r, "tip_spread", 4) for r in got]
                if all(r is not None and answered(r) for r in got):
                    line.append(f"{got[0]['v_bar'] / got[2]['v_bar'] - 1:+.1e}, "
                                f"{got[0]['tip_spread'] / got[2]['tip_spread'] - 1:+.1e}")
                else:
                    line.append("-")
                out.append(line)
    header = ["charge", "n_t", "F_l_bar", "v_bar, N_t = 50", "100", "200", "tip spread, 50", "100", "200",
              "50 against 200: v_bar, spread"]
    return table(header, out)


@section
def marches() -> str:
    rows = read_results(DATA / "marches.csv")
    out = []
    for r in rows:
        terminal = "" if r["terminal_status"] == "finished" and r["terminal_stable"] is not False else \
            (" (not converged)" if r["terminal_status"] != "finished" else " (unstable)")
        out.append([r["distribution"], str(r["n_t"]), f"{r['F_l_bar']:g}",
                    f"{r['march_v_bar']:.4f}{'' if r['march_steady'] else ' (not steady)'}",
                    f"{r['terminal_v_bar']:.4f}{terminal}", f"{r['march_v_bar'] / r['terminal_v_bar'] - 1:+.1e}",
                    f"{r['march_tip_spread']:.3f}", f"{r['terminal_tip_spread']:.3f}",
                    f"{r['march_cone_half_angle']:.1f}", f"{r['terminal_cone_half_angle']:.1f}",
                    f"{r['march_wall']:.0f}", f"{r['terminal_wall']:.1f}"])
    header = ["charge", "n_t", "F_l_bar", f"v_bar, march to {rows[0]['march_t_end']:g} s", "v_bar, terminal",
              "march / terminal - 1", "spread, march", "spread, terminal", "cone (deg), march", "terminal",
              "wall s, march", "terminal"]
    return table(header, out)


@section
def large_spiders() -> str:
    rows = sorted(rows_of("large_spiders"), key=lambda r: (r["field.E0"], r["charge.distribution"], r["F_l_bar"]))
    out = []
    for r in rows:
        per_thread = r["charge.total"] / r["n_t"]
        out.append([f"{r['field.E0']:g}", r["charge.distribution"], f"{r['F_l_bar']:g}",
                    f"{per_thread * 1e9:.3g}", cell(r, "terminal_velocity", 4), cell(r, "v_bar", 3),
                    cell(r, "tip_spread", 3), cell(r, "cone_half_angle", 1),
                    str(r.get("terminal_escapes")), f"{r['wall_time']:.0f}"])
    header = ["E0 (V/m)", "charge", "F_l_bar", "nC per thread", "v_t (m/s)", "v_bar", "tip spread / l_t",
              "cone half-angle (deg)", "escapes", "wall s"]
    return table(header, out)


MODELS = (("rft", "RFT"), ("slender_body", "SBT"))


@section
def hydrodynamics_threads() -> str:
    """RFT and slender-body drag against n_t at F_l_bar = 2.5: v_bar, tip spread, cone, wall time."""
    rows = rows_of("hydrodynamics_threads")
    counts = sorted({r["threads.count"] for r in rows})
    index = by(rows, "air.hydrodynamics", "charge.distribution", "threads.count")
    out = []
    for rule in ("tip", "uniform"):
        for quantity, label, digits in (("v_bar", "v_bar", 3), ("tip_spread", "tip spread / l_t", 3),
                                        ("cone_half_angle", "cone half-angle (deg)", 1),
                                        ("wall_time", "wall s", 1)):
            for model, name in MODELS:
                out.append([rule, f"{label}, {name}"] + [cell(index.get((model, rule, n)), quantity, digits)
                                                         for n in counts])
        out.append([rule, "v_bar SBT / RFT"] + [ratio(index, rule, n) for n in counts])
    return table(["charge", "quantity"] + [f"n_t = {n}" for n in counts], out)


def ratio(index, rule, n, *extra) -> str:
    """SBT's v_bar over RFT's for one case, bracketed where either is not an answer."""
    a, b = index.get(("slender_body", rule, n, *extra)), index.get(("rft", rule, n, *extra))
    if a is None or b is None or a.get("v_bar") is None or b.get("v_bar") is None:
        return "-"
    text = f"{a['v_bar'] / b['v_bar']:.3f}"
    return text if answered(a) and answered(b) else f"({text})"


@section
def hydrodynamics_lift() -> str:
    """v_bar against F_l_bar with RFT and slender-body drag, n_t = 1, 2, 4, 8."""
    rows = rows_of("hydrodynamics_lift")
    lifts = sorted({key(r["F_l_bar"]) for r in rows})
    counts = sorted({r["threads.count"] for r in rows})
    index = by(rows, "air.hydrodynamics", "charge.distribution", "threads.count", "F_l_bar")
    out = []
    for rule in ("tip", "uniform"):
        for n in counts:
            for model, name in MODELS:
                members = [index[(model, rule, n, f)] for f in lifts if (model, rule, n, f) in index]
                out.append([rule, str(n), name] + [cell(index.get((model, rule, n, f))) for f in lifts]
                           + [f"{slope(members):+.3f}"])
            out.append([rule, str(n), "SBT / RFT"] + [ratio(index, rule, n, f) for f in lifts] + [""])
    header = ["charge", "n_t", "drag"] + [f"{f:g}" for f in lifts] + ["slope, F_l_bar >= 1.5"]
    return table(header, out)


@section
def threads() -> str:
    """v_bar and the tip spread against n_t (docs/scripts/terminal_nt_curve.py's CSV): each rule at the
    N_t of its curve (in a row of its own), the other resolutions in rows marked with their N_t."""
    rows = read_results(ROOT / "docs" / "results" / "terminal_nt.csv")
    counts = sorted({r["n_t"] for r in rows})
    index = {(r["distribution"], key(r["F_l_bar"]), r["n_t"], r["N_t"]): r for r in rows}

    def answer(r):
        return r["status"] == "finished" and r["stable"] is not False

    def line(label, rule, lift, key, digits, nodes=None):
        cells = []
        for n in counts:
            k = nodes if nodes is not None else (100 if rule == "tip" or n <= 8 else (50 if n <= 16 else 25))
            r = index.get((rule, lift, n, k))
            if r is None or r.get(key) is None:
                cells.append("")
            elif key == "N_t":
                cells.append(str(r["N_t"]))
            else:
                text = f"{r[key]:.{digits}f}"
                cells.append(text if answer(r) else f"({text})")
        return [label] + cells

    out = [line("v_bar, tip", "tip", 2.5, "v_bar", 4), line("tip spread / l_t, tip", "tip", 2.5, "tip_spread", 3),
           line("wall s, tip", "tip", 2.5, "wall_time", 1),
           line("v_bar, uniform", "uniform", 2.5, "v_bar", 4), line("N_t, uniform", "uniform", 2.5, "N_t", 0),
           line("tip spread / l_t, uniform", "uniform", 2.5, "tip_spread", 3),
           line("wall s, uniform", "uniform", 2.5, "wall_time", 1),
           line("v_bar, uniform at N_t = 25", "uniform", 2.5, "v_bar", 4, nodes=25)[:1 + counts.index(16) + 1],
           line("v_bar, equal share (the paper's rule)", "equal", 2.5, "v_bar", 4),
           line("v_bar, tip, F_l_bar = 1.5", "tip", 1.5, "v_bar", 4),
           line("v_bar, tip, F_l_bar = 3.75", "tip", 3.75, "v_bar", 4)]
    out = [r + [""] * (len(counts) + 1 - len(r)) for r in out if any(c for c in r[1:])]
    return table(["n_t"] + [str(n) for n in counts], out)


# Which page holds which table: the paper's figures, and what goes beyond them.
PAGES = {"results.md": ["lift", "lift_shape", "viscous", "stiffness", "resolution", "marches", "large_spiders"],
         "beyond-the-paper.md": ["hydrodynamics_threads", "hydrodynamics_lift", "threads"]}

if __name__ == "__main__":
    sys.exit(blocks.main(SECTIONS, "steady", __doc__.split("\n\n")[0], pages=PAGES))
