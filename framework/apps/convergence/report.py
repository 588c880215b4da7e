"""The study's outputs: convergence.csv, a markdown table and the work-precision plot."""

from __future__ import annotations

import csv
import io
from pathlib import Path

COLUMNS = ["case", "study", "setting", "value", "dt_initial", "dt_max", "nodes", "ftol", "stol", "controller",
           "lagged_tangent", "status", "steps", "rejected_steps", "newton_iterations", "wall_time", "cpu_time",
           "loop_wall_time", "t_end", "vt", "vt_reference", "vt_error", "vt_rel_error", "z_error",
           "shape_error", "last_residual", "largest_rejected_dt", "force_imbalance", "dt_min_used",
           "dt_max_used", "reference", "message"]



def write_csv(path: Path, rows: list[dict]) -> None:
    from gossamer.io.files import write_atomic

    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=COLUMNS, extrasaction="ignore", lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: ("" if row.get(k) is None else row.get(k)) for k in COLUMNS})
    write_atomic(path, buffer.getvalue())


def _e(value, spec=".1e") -> str:
    return "-" if value is None or value == "" else format(float(value), spec)


def markdown_table(rows: list[dict], orders: dict | None = None) -> str:
    """The rows as a markdown table (what docs/accuracy.md shows), then the observed orders."""
    lines = ["| study | setting | value | steps | rejected | Newton its | CPU (s) | wall (s) | v_z(t_end) error (m/s) "
             "| z(t) error (m) | shape error (m) | last residual |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    seen = set()
    for r in rows:
        key = (r["study"], r["setting"], r["value"])
        if key in seen or (r["study"], r["setting"]) in (("controller", "paper"), ("tangent", "exact")):
            continue  # the paper controller with exact tangents: the dt_max (paper) rows
        seen.add(key)
        value = r["value"]
        value = f"{int(float(value))}" if r["study"] == "nodes" else f"{float(value):g}"
        lines.append(f"| {r['study']} | {r['setting']} | {value} | {_e(r['steps'], '.0f')} | "
                     f"{_e(r['rejected_steps'], '.0f')} | {_e(r['newton_iterations'], '.0f')} | "
                     f"{_e(r['cpu_time'], '.2f')} | {_e(r['wall_time'], '.2f')} | {_e(r['vt_error'])} | "
                     f"{_e(r['z_error'])} | {_e(r['shape_error'])} | {_e(r['last_residual'])} |")
    lines.append("")
    lines.append("(controller = paper and tangent = exact are the dt_max (paper) runs.)")
    if orders:
        lines.append("")
        for name, entry in orders.items():
            parts = [f"{q.replace('_error', '')} {v['order']:.2f}" for q, v in entry.items() if v["order"] is not None]
            lines.append(f"- observed order, {name}: " + (", ".join(parts) or "n/a"))
    return "\n".join(lines)


def read_csv(path: Path) -> list[dict]:
    with open(path) as f:
        rows = list(csv.DictReader(f))
    for row in rows:
        for key, value in row.items():
            try:
                row[key] = float(value) if value not in ("", "True", "False") else (
                    None if value == "" else value == "True")
            except ValueError:
                pass
    return rows


SERIES_STYLE = {
    ("dt", "fixed dt"): ("o-", "fixed dt"),
    ("dt", "dt_max (paper)"): ("s-", "adaptive, paper controller (dt_max)"),
    ("controller", "newton"): ("^--", "adaptive, newton controller (dt_max)"),
    ("tangent", "lagged"): ("v:", "lagged RFT tangent (dt_max)"),
    ("tolerance", "ftol (stol = 1e-4 ftol)"): ("D-.", "Newton ftol"),
    ("nodes", "N_t"): ("x-", "N_t (fixed dt)"),
}


def plot_work_precision(rows: list[dict], path: Path, title: str = "", time_axis: str = "cpu_time") -> None:
    """Error against run time (log-log): one panel per output, one series per setting.

    ``time_axis`` is ``cpu_time`` (default: on a shared machine the wall time also counts the
    other processes' share of the cores) or ``wall_time``; both are in the CSV.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    panels = [("z_error", "spider z(t): max error (m)"), ("vt_error", "v_z(t_end) error (m/s)"),
              ("shape_error", "thread shape at t_shape: max error (m)")]
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.6))
    for ax, (quantity, label) in zip(axes, panels):
        drawn = False
        for (study, setting), (style, name) in SERIES_STYLE.items():
            pts = [(float(r[time_axis]), float(r[quantity]), r["value"]) for r in rows
                   if r["study"] == study and r["setting"] == setting and r.get(quantity) not in (None, "")
                   and float(r[quantity]) > 0]
            if not pts:
                continue
            pts.sort(key=lambda p: p[0])
            x, y, v = zip(*pts)
            ax.loglog(x, y, style, label=name, markersize=5)
            for xi, yi, vi in zip(x, y, v):
                vi = float(vi)
                text = f"{int(vi)}" if study == "nodes" else f"{vi:.0e}" if study == "tolerance" else f"{vi:g}"
                ax.annotate(text, (xi, yi), textcoords="offset points", xytext=(3, 3), fontsize=6)
            drawn = True
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.set_xlabel(("CPU" if time_axis == "cpu_time" else "wall") + " time of the run (s)")
        ax.set_ylabel(label)
        ax.grid(True, which="both", alpha=0.3)
        if drawn:
            ax.legend(fontsize=7)
    if title:
        fig.suptitle(f"work-precision: {title}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


