"""``gossamer plot``: the paper's figures from a campaign's results.csv or a run directory.

Figures (each a PNG with the plotted data as CSV beside it):

- ``lift``: normalised terminal velocity v_bar against normalised lift F_l_bar,
  one line per number of threads and charge distribution (paper, Fig. plotVbarQbar),
  with the dimensional v_t in a second panel;
- ``viscous``: v_bar against F_v_bar; ``stiffness``: v_bar against YI_bar;
- ``gorham``: contour of the spider's vertical velocity over spider mass and
  thread charge, with Gorham's 100 nC/mg line and the threshold of the data
  (paper, Fig. validationGorham);
- ``trajectory``: z(t) and v_z(t) of the spider of a run directory, or of
  every case of a campaign (paper, Fig. ValidationMorley);
- ``xy``: any column against any other (``--x``, ``--y``, ``--group``).

The figure of a campaign defaults to the sweep file's ``figure``. Every
quantity is looked up generically in the row: v_bar from the summary if it is
there, else the terminal (or final) velocity over the row's v_charac.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any

from gossamer.core.errors import CaseError
from gossamer.io.results import format_value, read_results

FIGURES = ("lift", "viscous", "stiffness", "gorham", "trajectory", "xy")

# What the paper states, drawn as reference lines (Sec. II C and III B).
PAPER = {
    "lift": [(2.2, "paper: 2.2 (one thread)"), (2.0, "paper: ~2 (tip, several threads)"),
             (1.7, "paper: ~1.7 (uniform)")],
    "viscous": [(2.12, "paper: 2.12")],
    "stiffness": [(2.12, "paper: 2.12")],
    "gorham_nc_per_mg": 100.0,      # Gorham's estimate
    "gorham_paper_nc_per_mg": 86.0,  # the paper's simulations
    "morley_speed": 0.085,           # m/s, steady speed in the chamber
}


def pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def value(row: dict, *names) -> Any:
    """The first of ``names`` (or its ``summary.`` twin) that the row has a value for."""
    for name in names:
        for key in (name, "summary." + name):
            v = row.get(key)
            if v is not None and v != "":
                return v
    return None


def number(v) -> float:
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else math.nan


def terminal_velocity(row: dict) -> float:
    return number(value(row, "terminal_velocity", "final_velocity_z"))


def v_bar(row: dict) -> float:
    vb = number(value(row, "v_bar"))
    if math.isnan(vb):
        vc = number(value(row, "v_charac"))
        vb = terminal_velocity(row) / vc if vc and not math.isnan(vc) else math.nan
    return vb


def is_steady(row: dict) -> bool | None:
    """Whether the row's velocity is an answer: steady at t_end for a march; for a terminal solve,
    converged and not shown unstable. None where the row does not say."""
    if value(row, "mode") == "terminal":
        return row.get("status") == "finished" and value(row, "terminal_stable") is not False
    v = value(row, "steady")
    return v if isinstance(v, bool) else None


def group_order(row: dict) -> tuple:
    """Groups in the order of their number of threads, then charge distribution."""
    n = number(value(row, "n_t", "threads.count"))
    return (math.inf if math.isnan(n) else n, str(value(row, "distribution", "charge.distribution")))


def group_label(row: dict) -> str:
    n = value(row, "n_t", "threads.count")
    dist = value(row, "distribution", "charge.distribution")
    parts = []
    if n is not None:
        parts.append(f"n_t = {n}")
    if dist is not None:
        parts.append(str(dist))
    return ", ".join(parts) or "all"


def write_csv(path: Path, rows: list[dict]) -> None:
    columns: list[str] = []
    for row in rows:
        columns.extend(k for k in row if k not in columns)
    with open(path, "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(columns)
        for row in rows:
            writer.writerow([format_value(row.get(c)) for c in columns])


def finished(rows):
    return [r for r in rows if r.get("status") == "finished"]


def drawn(rows):
    """The rows a figure of velocities draws: the finished ones, and terminal solves that did not
    converge but left a velocity (drawn open, as not steady)."""
    return [r for r in rows if r.get("status") == "finished"
            or (value(r, "mode") == "terminal" and not math.isnan(terminal_velocity(r)))]


# --------------------------------------------------------------------------
# Figures of normalised quantities


def normalised_figure(rows, kind: str, title: str | None = None):
    """v_bar against F_l_bar, F_v_bar or YI_bar, one line per (n_t, distribution)."""
    plt = pyplot()
    x_name = {"lift": "F_l_bar", "viscous": "F_v_bar", "stiffness": "YI_bar"}[kind]
    x_label = {"lift": r"normalised lift $\bar F_l = Q_t E_0 / W_s$",
               "viscous": r"normalised viscous force $\bar F_v$",
               "stiffness": r"normalised bending stiffness $\overline{YI}$"}[kind]
    groups: dict[str, list[dict]] = {}
    for row in drawn(rows):
        groups.setdefault(group_label(row), []).append(row)
    if not groups:
        raise CaseError("", "", f"no finished case to draw the {kind} figure from",
                        "run the campaign first (gossamer sweep)")
    panels = 2 if kind == "lift" else 1
    fig, axes = plt.subplots(1, panels, figsize=(6.4 * panels, 4.8), squeeze=False)
    ax = axes[0][0]
    data = []
    for label, members in sorted(groups.items(), key=lambda item: group_order(item[1][0])):
        members.sort(key=lambda r: number(value(r, x_name)))
        xs = [number(value(r, x_name)) for r in members]
        ys = [v_bar(r) for r in members]
        vt = [terminal_velocity(r) for r in members]
        steady = [is_steady(r) for r in members]
        if kind == "lift":
            # Below F_l_bar = 1 the spider does not take off: the paper's v_bar is zero there.
            ys = [y if x > 1.0 else (0.0 if v <= 1e-3 else y) for x, y, v in zip(xs, ys, vt)]
        if kind == "lift":  # no line across F_l_bar = 1, where the spider starts to fly
            below = [(x, y) for x, y in zip(xs, ys) if x <= 1.0]
            above = [(x, y) for x, y in zip(xs, ys) if x > 1.0]
            line, = ax.plot([p[0] for p in above], [p[1] for p in above], "-", lw=1, label=label)
            ax.plot([p[0] for p in below], [p[1] for p in below], "-", lw=1, color=line.get_color())
        else:
            line, = ax.plot(xs, ys, "-", lw=1, label=label)
        colour = line.get_color()
        ax.scatter([x for x, s in zip(xs, steady) if s is not False], [y for y, s in zip(ys, steady) if s is not False],
                   color=colour, s=18, zorder=3)
        ax.scatter([x for x, s in zip(xs, steady) if s is False], [y for y, s in zip(ys, steady) if s is False],
                   facecolors="none", edgecolors=colour, s=28, zorder=3)
        if panels == 2:
            axes[0][1].plot(xs, vt, "o-", ms=3, lw=1, color=colour, label=label)
        for r, x, y, v, s in zip(members, xs, ys, vt, steady):
            data.append({"group": label, "case_id": r.get("case_id"), x_name: x, "v_bar": y,
                         "terminal_velocity": v, "steady": s, "Q_t": value(r, "Q_t", "charge.total"),
                         "n_t": value(r, "n_t", "threads.count"),
                         "distribution": value(r, "distribution", "charge.distribution"),
                         "mu": value(r, "mu", "air.viscosity"), "Y": value(r, "Y", "threads.youngs_modulus"),
                         "tip_spread": value(r, "tip_spread"), "cone_half_angle": value(r, "cone_half_angle"),
                         "mode": value(r, "mode"), "status": r.get("status"),
                         "stable": value(r, "terminal_stable")})
    for (level, text), style in zip(PAPER[kind], (":", "--", "-.")):
        ax.axhline(level, color="0.45", ls=style, lw=0.9, label=text)
    if kind == "lift":
        ax.axvline(1.0, color="0.6", ls="--", lw=1)
        axes[0][1].axvline(1.0, color="0.6", ls="--", lw=1)
        axes[0][1].axhline(0.0, color="0.6", lw=0.5)
        axes[0][1].set_xlabel(x_label)
        axes[0][1].set_ylabel(r"terminal velocity $v_t$ (m/s)")
        axes[0][1].set_title("(b) dimensional terminal velocity")
        axes[0][1].legend(fontsize=7)
    else:
        ax.set_xscale("log")
    ax.set_xlabel(x_label)
    ax.set_ylabel(r"normalised terminal velocity $\bar v_t = \mu v_t n_t l_t / (Q_t E_0 - W_s)$")
    symbol = {"lift": r"$\bar F_l$", "viscous": r"$\bar F_v$", "stiffness": r"$\overline{YI}$"}[kind]
    ax.set_title(title or ("(a) " if panels == 2 else "") + r"$\bar v_t$ against " + symbol
                 + "  (open: not steady, not converged or unstable)", fontsize=10)
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig, data


# --------------------------------------------------------------------------
# Gorham's contour


def gorham_threshold(masses, charges, velocity):
    """Charge (same units) at which v_z crosses zero for each mass, by linear interpolation."""
    out = []
    for i, m in enumerate(masses):
        column = velocity[i]
        for j in range(len(charges) - 1):
            a, b = column[j], column[j + 1]
            if math.isnan(a) or math.isnan(b):
                continue
            if a <= 0.0 < b:
                out.append((m, charges[j] + (charges[j + 1] - charges[j]) * (0.0 - a) / (b - a)))
                break
    return out


def gorham_figure(rows, title=None):
    import numpy as np

    plt = pyplot()
    cells = {}
    for row in finished(rows):
        m = number(value(row, "m_s", "spider.mass")) * 1e6          # mg
        q = abs(number(value(row, "Q_t", "charge.total"))) * 1e9     # nC
        if not (math.isnan(m) or math.isnan(q)):
            cells[(round(m, 12), round(q, 12))] = (terminal_velocity(row), is_steady(row), row)
    if not cells:
        raise CaseError("", "", "no finished case with a spider mass and a thread charge (columns m_s, Q_t "
                        "or spider.mass, charge.total)", "run a campaign that varies spider.mass and charge.total")
    masses = sorted({k[0] for k in cells})
    charges = sorted({k[1] for k in cells})
    grid = np.full((len(masses), len(charges)), np.nan)
    for (m, q), (v, _, _) in cells.items():
        grid[masses.index(m), charges.index(q)] = v
    fig, ax = plt.subplots(figsize=(6.4, 4.8))
    data = [{"m_s_mg": m, "Q_t_nC": q, "v_z": v, "steady": s, "case_id": r.get("case_id")}
            for (m, q), (v, s, r) in sorted(cells.items())]
    if len(masses) > 1 and len(charges) > 1:
        M, Q = np.meshgrid(masses, charges, indexing="ij")
        vmax = np.nanmax(np.abs(grid))
        filled = ax.contourf(M, Q, grid, levels=np.linspace(-vmax, vmax, 25), cmap="RdBu_r")
        fig.colorbar(filled, ax=ax, label="vertical velocity of the spider $v_z$ (m/s)")
        ax.contourf(M, Q, grid, levels=[-vmax - 1, 0.0], colors="none", hatches=["//"])
        ax.contour(M, Q, grid, levels=[0.0], colors="k", linewidths=1.5, linestyles="--")
    else:
        ax.scatter([d["m_s_mg"] for d in data], [d["Q_t_nC"] for d in data], c=[d["v_z"] for d in data])
    threshold = gorham_threshold(masses, charges, grid.tolist())
    m_line = np.array([min(masses), max(masses)])
    ax.plot(m_line, PAPER["gorham_nc_per_mg"] * m_line, "k-", lw=2, label="Gorham: 100 nC/mg")
    slope = None
    if threshold:
        tm = np.array([t[0] for t in threshold])
        tq = np.array([t[1] for t in threshold])
        slope = float((tm * tq).sum() / (tm * tm).sum())
        ax.plot(tm, tq, "wo", ms=3, mec="k", label=f"v_z = 0 here: {slope:.1f} nC/mg")
    ax.plot(m_line, PAPER["gorham_paper_nc_per_mg"] * m_line, "k:", lw=1.5, label="paper's simulations: 86 nC/mg")
    if len(masses) > 1:
        ax.set_xlim(min(masses), max(masses))
    if len(charges) > 1:
        ax.set_ylim(min(charges), max(charges))
    ax.set_xlabel("spider mass $m_s$ (mg)")
    ax.set_ylabel("thread charge $|Q_t|$ (nC)")
    ax.set_title(title or "Gorham's flat field: vertical velocity (hatched: falls)")
    ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    for m, q in threshold:
        data.append({"m_s_mg": m, "Q_t_nC": q, "v_z": 0.0, "threshold": True})
    if slope is not None:
        data.append({"threshold_nC_per_mg": slope, "threshold": True})
    return fig, data


# --------------------------------------------------------------------------
# Trajectories


def read_history(path: Path) -> dict[str, list[float]]:
    with open(path, newline="") as handle:
        reader = csv.DictReader(handle)
        columns: dict[str, list[float]] = {name: [] for name in reader.fieldnames or []}
        for row in reader:
            for name, text in row.items():
                try:
                    columns[name].append(float(text))
                except (TypeError, ValueError):
                    columns[name].append(math.nan)
    return columns


def trajectory_figure(runs: list[tuple[str, Path]], title=None):
    """z(t) and v_z(t) of each (label, run directory)."""
    plt = pyplot()
    fig, (ax_z, ax_v) = plt.subplots(2, 1, figsize=(6.4, 6.4), sharex=True)
    data = []
    for label, run in runs:
        history = read_history(run / "history.csv")
        t, z, vz = history["t"], history["z"], history["vz"]
        if not t:
            continue
        z0 = run_start(run)
        t, z, vz = [0.0, *t], [z[0] if z0 is None else z0, *z], [0.0, *vz]
        ax_z.plot(t, [100 * v for v in z], lw=1.2, label=label)
        ax_v.plot(t, [100 * v for v in vz], lw=1.2, label=label)
        data.extend({"case": label, "t": a, "z": b, "vz": c} for a, b, c in zip(t, z, vz))
    if not data:
        raise CaseError("", "", "no history.csv with steps to draw", "run the case first")
    ax_v.axhline(100 * PAPER["morley_speed"], color="0.5", ls=":", lw=1)
    ax_v.annotate("paper: 8.5 cm/s after ~0.1 s", (0.99, 100 * PAPER["morley_speed"]),
                  xycoords=("axes fraction", "data"), ha="right", va="bottom", fontsize=7, color="0.35")
    ax_z.set_ylabel("spider height $z$ (cm)")
    ax_v.set_ylabel("vertical velocity $v_z$ (cm/s)")
    ax_v.set_xlabel("time $t$ (s)")
    ax_z.set_title(title or "(a) height and (b) velocity of the spider")
    ax_z.legend(fontsize=7)
    fig.tight_layout()
    return fig, data


def run_start(run: Path) -> float | None:
    """z of the spider at t = 0 from the resolved case.toml (the history starts after step 1)."""
    try:
        import tomllib

        return float(tomllib.loads((run / "case.toml").read_text())["spider"]["position"][2])
    except (OSError, KeyError, ValueError, TypeError, IndexError):
        return None


# --------------------------------------------------------------------------
# Generic x-y


def xy_figure(rows, x: str, y: str, group: list[str] | None, logx=False, logy=False, title=None):
    """Column y against column x, a line per group; points that are not steady answers drawn open."""
    plt = pyplot()
    if not x or not y:
        raise CaseError("--figure xy", "", "the xy figure needs the columns to plot", "give --x COLUMN --y COLUMN")
    fig, ax = plt.subplots(figsize=(6.4, 4.8))
    groups: dict[str, list[dict]] = {}
    for row in drawn(rows):
        key = ", ".join(f"{g}={row.get(g)}" for g in group) if group else "all"
        groups.setdefault(key, []).append(row)
    data = []
    for key, members in sorted(groups.items()):
        pts = sorted((number(value(r, x)), number(y_value(r, y)), str(r.get("case_id")), is_steady(r))
                     for r in members)
        line, = ax.plot([p[0] for p in pts], [p[1] for p in pts], "-", lw=1, label=key)
        shut, hollow = [p for p in pts if p[3] is not False], [p for p in pts if p[3] is False]
        ax.scatter([p[0] for p in shut], [p[1] for p in shut], color=line.get_color(), s=12, zorder=3)
        ax.scatter([p[0] for p in hollow], [p[1] for p in hollow], facecolors="none", edgecolors=line.get_color(),
                   s=28, zorder=3)
        data.extend({"group": key, "case_id": c, x: a, y: b, "steady": st} for a, b, c, st in pts)
    if logx:
        ax.set_xscale("log")
    if logy:
        ax.set_yscale("log")
    ax.set_xlabel(x)
    ax.set_ylabel(y)
    unsteady = any(d["steady"] is False for d in data)
    if title or unsteady:
        ax.set_title((title or "") + ("  (open: not steady, not converged or unstable)" if unsteady else ""),
                     fontsize=10)
    if group:
        ax.legend(fontsize=7)
    fig.tight_layout()
    return fig, data


def y_value(row, name):
    if name == "v_bar":
        return v_bar(row)
    if name == "terminal_velocity":
        return terminal_velocity(row)
    return value(row, name)


# --------------------------------------------------------------------------
# Sources and the command


def resolve_source(source: Path) -> tuple[str, Path, Path | None]:
    """('run', run dir, None) or ('campaign', campaign dir, results.csv)."""
    source = Path(source)
    if source.is_file() and source.suffix == ".csv":
        return "campaign", source.parent, source
    if source.is_dir() and (source / "results.csv").exists():
        return "campaign", source, source / "results.csv"
    if source.is_dir() and (source / "history.csv").exists():
        return "run", source, None
    raise CaseError(str(source), "", "is neither a results.csv, a campaign directory nor a run directory",
                    "give the --out directory of gossamer sweep or gossamer run, or a results.csv")


def plot(source, figure: str | None = None, out=None, name: str | None = None, x=None, y=None,
         group=None, logx=False, logy=False, title=None) -> list[Path]:
    """Draw one figure; returns the PNG and CSV written."""
    kind, where, results = resolve_source(Path(source))
    manifest = {}
    if kind == "campaign" and (where / "sweep.json").exists():
        manifest = json.loads((where / "sweep.json").read_text())
    if figure is None:
        figure = "trajectory" if kind == "run" else (manifest.get("figure") or ("xy" if x and y else None))
    if figure not in FIGURES:
        raise CaseError(str(source), "--figure", f"no figure chosen ({figure!r})",
                        "give --figure one of " + ", ".join(FIGURES))
    if figure == "trajectory":
        if kind == "run":
            runs = [(where.name, where)]
        else:
            runs = []
            for row in finished(read_results(results)):
                run = where / "cases" / str(row["case_id"])
                if (run / "history.csv").exists():
                    label = ", ".join(f"{c}={format_cell(row.get(c))}" for c in manifest.get("columns", [])
                                      if c in row) or str(row["case_id"])
                    runs.append((label, run))
            if not runs:
                raise CaseError(str(results), "", "no finished case with a run directory beside this table",
                                "plot trajectories from the campaign directory (it holds cases/<id>/)")
        fig, data = trajectory_figure(runs, title)
    else:
        if kind == "run":
            raise CaseError(str(source), "--figure", f"the {figure} figure needs a campaign's results.csv",
                            "give a results.csv or a campaign directory")
        rows = read_results(results)
        if figure in ("lift", "viscous", "stiffness"):
            fig, data = normalised_figure(rows, figure, title)
        elif figure == "gorham":
            fig, data = gorham_figure(rows, title)
        else:
            fig, data = xy_figure(rows, x, y, group, logx, logy, title)
    out = Path(out) if out else where
    out.mkdir(parents=True, exist_ok=True)
    stem = name or figure
    png, table = out / f"{stem}.png", out / f"{stem}.csv"
    fig.savefig(png, dpi=150)
    pyplot().close(fig)
    write_csv(table, data)
    return [png, table]


def format_cell(v) -> str:
    return f"{v:.4g}" if isinstance(v, float) else str(v)


def cmd_plot(args) -> int:
    group = [g for item in (args.group or []) for g in item.split(",") if g]
    written = plot(args.source, args.figure, args.out, args.name, args.x, args.y, group, args.logx, args.logy,
                   args.title)
    for path in written:
        print(path)
    return 0


def add_command(sub) -> None:
    p = sub.add_parser("plot", help="draw the paper's figures from a results.csv or a run directory",
                       description="Draw a figure (PNG, with its data as CSV beside it) from a campaign's "
                                   "results.csv / directory or from a run directory.")
    p.add_argument("source", help="results.csv, a campaign directory (gossamer sweep --out) or a run directory")
    p.add_argument("--figure", choices=FIGURES, help="which figure (default: the sweep's figure; "
                                                     "trajectory for a run directory)")
    p.add_argument("--out", help="directory for the PNG and CSV (default: beside the source)")
    p.add_argument("--name", help="file name stem (default: the figure's name)")
    p.add_argument("--x", help="xy figure: column on the x axis")
    p.add_argument("--y", help="xy figure: column on the y axis (v_bar, terminal_velocity or any column)")
    p.add_argument("--group", action="append", help="xy figure: columns that make one line each")
    p.add_argument("--logx", action="store_true")
    p.add_argument("--logy", action="store_true")
    p.add_argument("--title")
    p.set_defaults(func=cmd_plot)
