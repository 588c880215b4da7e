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
