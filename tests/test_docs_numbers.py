"""The numbers of docs/accuracy.md come from the commands on that page: the single-thread study (its
cheapest, 4 s) is run again and its table must be the page's, but for the CPU and wall columns."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PAGE = ROOT / "docs" / "accuracy.md"


def table_of(text: str, heading: str) -> list[list[str]]:
    """The rows of the first table after ``heading``, without the CPU (s) and wall (s) columns."""
    section = text[text.index(heading):]
    lines = [line for line in section.splitlines() if line.startswith("| ")]
    rows = []
    for line in lines:
        cells = [c.strip() for c in line.strip("|").split("|")]
        if cells[0].startswith("---"):
            continue
        if cells[0] == "study":
            header = cells
            if rows:
                break
            continue
        rows.append([c for c, name in zip(cells, header) if name not in ("CPU (s)", "wall (s)")])
        if len(rows) > 200:
            break
    return rows


@pytest.mark.slow
def test_the_single_thread_study_of_the_accuracy_page_reproduces(tmp_path):
    page = PAGE.read_text()
    command = re.search(r"^gossamer convergence cases/paper/morley_chamber\.toml.*?--out /tmp/accuracy/single",
                        page, re.S | re.M).group(0)
    args = command.replace("\\\n", " ").split()[2:]
    args[args.index("--out") + 1] = str(tmp_path / "single")
    done = subprocess.run([sys.executable, "-m", "gossamer.apps.cli", "convergence", *args, "--quiet"],
                          capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert done.returncode == 0, done.stderr
    fresh = (tmp_path / "single" / "convergence.md").read_text()
    heading = "### One thread, uniform field: closed-form terminal velocity"
    expected = table_of(page, heading)
    assert len(expected) == 26                       # the study's 26 runs, a row each
    assert table_of(fresh, "| study") == expected


@pytest.mark.slow
def test_the_tables_of_the_validation_page_are_what_the_code_gives():
    """docs/scripts/validation.py recomputes every measured table of docs/validation.md (about 5 s)."""
    done = subprocess.run([sys.executable, "docs/scripts/validation.py", "--check", "docs/validation.md"],
                          capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert done.returncode == 0, done.stdout + done.stderr


def stability_rows(text: str) -> list[list[str]]:
    """The stability table's rows without the wall (s) column."""
    block = text.split("<!-- BEGIN stability table -->", 1)[1].split("<!-- END stability table -->", 1)[0]
    rows = [[c.strip() for c in line.strip("|").split("|")] for line in block.splitlines() if line.startswith("| ")]
    wall = rows[0].index("wall (s)")
    return [row[:wall] + row[wall + 1:] for row in rows]


@pytest.mark.slow
def test_the_stability_table_is_what_the_matrix_gives(tmp_path):
    """benchmarks/stability.py reruns the 28 cases (about 90 s with the processes' start-up) into a copy
    of docs/stability.md; the table must be the page's, but for the wall-time column."""
    page = ROOT / "docs" / "stability.md"
    copy = tmp_path / "stability.md"
    copy.write_text(page.read_text())
    done = subprocess.run([sys.executable, "benchmarks/stability.py", "--out", str(tmp_path / "matrix"),
                           "--doc", str(copy)], capture_output=True, text=True, timeout=900, cwd=ROOT)
    assert done.returncode == 0, done.stdout + done.stderr
    expected = stability_rows(page.read_text())
    assert len(expected) == 30                         # the header, its rule and the 28 cases
    fresh = stability_rows(copy.read_text())
    assert [same_but_digits(a, b) for a, b in zip(fresh, expected)] == [True] * len(expected), \
        [(a[0], a[-2], b[-2]) for a, b in zip(fresh, expected) if not same_but_digits(a, b)]


NUMBER = re.compile(r"[-+]?\d+(?:\.\d+)?(?:e[-+]?\d+)?")


def same_but_digits(fresh: list[str], page: list[str], rtol: float = 2e-3) -> bool:
    """The same cells, their numbers within rtol: the violent cases (32 uniform threads from 0.1 mm apart)
    are chaotic in their last digits; two runs of the same code under different machine load gave v_z =
    0.06682 and 0.06686 m/s (6e-4)."""
    if len(fresh) != len(page):
        return False
    for a, b in zip(fresh, page):
        if NUMBER.sub("#", a) != NUMBER.sub("#", b):
            return False
        for x, y in zip(NUMBER.findall(a), NUMBER.findall(b)):
            if abs(float(x) - float(y)) > rtol * max(abs(float(x)), abs(float(y))):
                return False
    return True


@pytest.mark.parametrize("page", ["results.md", "beyond-the-paper.md"])
def test_the_steady_state_tables_of_the_results_pages_are_those_of_the_campaigns(page):
    """docs/scripts/steady_results.py rewrites every table of the steady-state sections of
    docs/results.md and docs/beyond-the-paper.md from the campaigns' CSVs (docs/results/steady/); each
    page must be what it writes, and every table is on one of them."""
    done = subprocess.run([sys.executable, "docs/scripts/steady_results.py", "--check", f"docs/{page}"],
                          capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert done.returncode == 0, done.stdout + done.stderr
    sys.path.insert(0, str(ROOT / "docs" / "scripts"))
    import steady_results

    placed = [name for names in steady_results.PAGES.values() for name in names]
    assert sorted(placed) == sorted(steady_results.SECTIONS)
