"""The benchmark table of docs/performance.md, generated from the CSVs of measurements.

    python -m benchmarks.table            # rewrite the block between the page's markers
    python -m benchmarks.table --check    # exit 1 if the page does not show what the CSVs hold

For each scene of benchmarks/results.csv and each thread count it ran with, the newest row (the
CSV is appended to, so the last such row is the newest measurement); then the performance
targets, each with what the rows above measure. Standard library only, so the
check runs in the tests without the solver.

What each scene is belongs here and in docs/performance.md, not in the solver's code.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results.csv"
PAGE = ROOT / "docs" / "performance.md"
START, END = "<!-- benchmark-table:start -->", "<!-- benchmark-table:end -->"

# Every scene starts from rest with l_t = 0.5 m, N_t = 100 and the Morley field (benchmarks/__main__.py).
SCENES = {
    "S1": "1 thread, the chamber case (1.373 nC, dt_max = 0.01 s)",
    "S2t": "2 threads, tip charge",
    "S2u": "2 threads, uniform charge",
    "S8t": "8 threads, tip charge",
    "S8u": "8 threads, uniform charge",
    "S32u": "32 threads, uniform charge",
    "S100u": "100 threads, uniform charge",
    "S100ul": "100 threads, uniform charge at the paper's lift F_l_bar = 2.5 (3.31 nC in all)",
}


def describe(scene: str) -> str:
    """What a scene label stands for: a named scene, a scaling scene (n16u), and any settings after a comma."""
    name, _, settings = scene.partition(",")
    name = name.strip()
    if name in SCENES:
        what = SCENES[name]
    elif name[:1] == "n" and name[1:-1].isdigit() and name[-1:] in ("t", "u"):
        charge = "tip" if name[-1] == "t" else "uniform"
        what = f"{int(name[1:-1])} threads, {charge} charge"
    else:
        what = "-"
    return f"{what}; {settings.strip()}" if settings.strip() else what


def newest_rows(path: Path) -> dict[tuple[str, str], dict]:
    """The last row of each (scene, threads), in the order they first appear."""
    rows: dict[tuple[str, str], dict] = {}
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            rows[(row["scene"], threads(row))] = row
    return rows


def number(text: str) -> str:
    """Three significant digits, thousands separated, no exponent below 1,000."""
    x = float(text)
    return f"{x:,.0f}" if abs(x) >= 1000 else f"{x:.3g}"


def count(text: str) -> str:
    return f"{round(float(text)):,}"


def short_time(text: str) -> str:
    """A simulated time such as 4.5e-05 as 4.5e-5."""
    mantissa, _, exponent = f"{float(text):.2g}".partition("e")
    return f"{mantissa}e{int(exponent)}" if exponent else mantissa


def status(row: dict) -> str:
    if row["status"] == "budget":
        return f"budget: reached t = {short_time(row['t_end'])} s"
    return row["status"]


def wall(row: dict) -> str:
    """The fastest run's wall time, and the slowest in brackets where the scene ran more than once."""
    text = number(row["wall_s"])
    if int(row.get("repeats") or 1) > 1 and row.get("wall_s_max"):
        text += f" ({number(row['wall_s_max'])})"
    return text


def gmres(row: dict) -> str:
    """GMRES iterations; '-' where every Newton iteration was one direct solve (as many linear as Newton its)."""
    return "-" if row["linear_its"] == row["newton_its"] else count(row["linear_its"])


def vectors(row: dict) -> str:
    return {"True": "512-bit", "False": "256-bit"}.get(row.get("wide_vectors") or "", "-")


def threads(row: dict) -> str:
    """The compiled kernels' threads; rows measured before the column existed ran on one."""
    return row.get("threads") or "1"


HEADER = ["scene", "what it is", "status", "steps (rejected)", "Newton its", "GMRES its",
          "wall s (slowest)", "ms per Newton it", "peak MB", "vectors", "threads"]


def scene_line(label: str, what: str, row: dict) -> str:
    cells = [label, what, status(row), f"{count(row['steps'])} ({count(row['rejected'])})",
             count(row["newton_its"]), gmres(row), wall(row), number(row["ms_per_newton"]),
             count(row["peak_mb"]), vectors(row), threads(row)]
    return "| " + " | ".join(cells) + " |"


def table(lines: list[str]) -> list[str]:
    return ["| " + " | ".join(HEADER) + " |", "|" + " --- |" * len(HEADER), *lines]


def targets(by_threads: dict[tuple[str, str], dict]) -> list[str]:
    """The performance targets against the rows that measure them: one core unless a target says two."""
    out = []
    rows = {scene: row for (scene, count), row in by_threads.items() if count == "1"}

    def walls(scene):
        return float(rows[scene]["wall_s"])

    def line(target, measured, met):
        out.append(f"| {target} | {measured} | {'met' if met else 'not met'} |")

    for scene, limit in (("S1", 0.5), ("S8t", 1.0), ("S8u", 2.0)):
        if scene in rows:
            line(f"{scene} <= {limit:g} s", f"{number(rows[scene]['wall_s'])} s", walls(scene) <= limit)
    if "S8u" in rows and "S8t" in rows:
        ratio = walls("S8u") / walls("S8t")
        line("S8u <= 4 x S8t", f"{ratio:.2g} x", ratio <= 4)
    if "S8u" in rows and rows["S8u"].get("numpy_ms"):
        row = rows["S8u"]
        yardstick = float(row["numpy_ms"]) * int(row["newton_its"]) / 1e3
        line("S8u <= 0.1 x one numpy all-pairs evaluation x its Newton iterations",
             f"{number(row['wall_s'])} s against 0.1 x {number(row['numpy_ms'])} ms x {count(row['newton_its'])} "
             f"= {number(str(0.1 * yardstick))} s", walls("S8u") <= 0.1 * yardstick)
    for scene in ("S8t", "S8u"):
        sbt = rows.get(f"{scene}, slender_body")
        if sbt is not None and scene in rows:
            ratio = walls(f"{scene}, slender_body") / walls(scene)
            line(f"{scene} with slender-body drag <= 3 x with RFT", f"{ratio:.2g} x",
                 sbt["status"] == "finished" and ratio <= 3)
    for scene in ("S100u", "S100ul"):
        one, two = rows.get(scene), by_threads.get((scene, "2"))
        if one is not None:
            met = one["status"] == "finished" and float(one["wall_s"]) <= 300 and float(one["peak_mb"]) <= 1229
            line(f"{scene} from rest to t = 1 s with no solver or time keys in <= 300 s and <= 1.2 GB",
                 f"{status(one)}, {number(one['wall_s'])} s, {count(one['peak_mb'])} MB", met)
        if one is not None and two is not None:
            ratio = float(two["wall_s"]) / float(one["wall_s"])
            line(f"{scene} on 2 threads <= 0.6 x on one", f"{ratio:.2g} x",
                 two["status"] == "finished" and ratio <= 0.6)
    if not out:
        return []
    return ["| target | measured | |", "| --- | --- | --- |", *out]


def render(results: Path = RESULTS) -> str:
    """The block the page shows between its markers (without the markers)."""
    rows = newest_rows(results)
    lines = [f"The newest row of each scene and thread count in `{results.relative_to(ROOT)}`:", "",
             *table([scene_line(scene, describe(scene), row) for (scene, _), row in rows.items()])]
    goals = targets(rows)
    if goals:
        lines += ["", "Against the targets:", "", *goals]
    return "\n".join(lines)


def page_block(page: Path = PAGE) -> str:
    """What the page shows between its markers."""
    text = page.read_text()
    if START not in text or END not in text:
        raise ValueError(f"{page} has no {START} ... {END} block")
    return text.split(START, 1)[1].split(END, 1)[0].strip("\n")


def check(page: Path = PAGE) -> bool:
    """True if the page's table is what the CSVs give."""
    return page_block(page) == render()


def write(page: Path = PAGE) -> bool:
    """Rewrite the page's block; True if it changed."""
    text = page.read_text()
    head, rest = text.split(START, 1)
    _, tail = rest.split(END, 1)
    new = f"{head}{START}\n{render()}\n{END}{tail}"
    if new != text:
        page.write_text(new)
    return new != text


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.table", description=__doc__.split("\n\n")[0])
    parser.add_argument("--check", action="store_true", help="exit 1 if the page is stale; write nothing")
    args = parser.parse_args(argv)
    if args.check:
        if check():
            return 0
        print(f"{PAGE.relative_to(ROOT)} is stale: run python -m benchmarks.table", file=sys.stderr)
        return 1
    changed = write()
    print(f"{PAGE.relative_to(ROOT)}: {'table rewritten' if changed else 'up to date'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
