"""results.csv of a campaign: one row per case, written as cases finish.

Only one process (rank 0 of a sweep) owns the table. A row is appended and
flushed as soon as its case is done; when a row brings a column the file does
not have yet (a new summary figure, a failed case first and a finished one
later) or replaces a row (a failed case retried), the whole file is rewritten
through a temporary file and a rename. Rows are keyed by ``case_id``, so a
case never has two rows, and a row, once written, is never dropped by a
later write.
"""

from __future__ import annotations

import csv
import math
import os
from pathlib import Path
from typing import Any, Iterable

ID = "case_id"
TEXT_COLUMNS = (ID, "status", "message", "host", "finished_at")  # read as written: an id like 1e5663822654 is no number


def format_value(value: Any) -> str:
    """One cell: floats round-trip (repr), None and non-finite numbers are empty."""
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else ""
    return str(value)


def parse_value(text: str) -> Any:
    """The inverse of :func:`format_value` for reading: int, float, bool, None or str."""
    if text is None or text == "":
        return None
    if text in ("true", "True"):
        return True
    if text in ("false", "False"):
        return False
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        return text


def flatten_summary(summary: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Every scalar of a summary.json; 3-vectors become ``<key>_x``, ``_y``, ``_z``.

    Lists of strings (the active plugins) are joined with ``;``; a table of
    scalars (the terminal solve's ``terminal``, the ``force_balance``) gives
    ``<table>_<key>`` columns; deeper tables and other lists are left to summary.json.
    """
    flat: dict[str, Any] = {}
    for key, value in summary.items():
        name = prefix + key
        if value is None or isinstance(value, (bool, int, float, str)):
            flat[name] = value
        elif isinstance(value, (list, tuple)):
            if len(value) == 3 and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
                for axis, v in zip("xyz", value):
                    flat[f"{name}_{axis}"] = v
            elif all(isinstance(v, str) for v in value):
                flat[name] = ";".join(value)
        elif isinstance(value, dict) and not prefix:
            flat.update(flatten_summary(value, f"{key}_"))
    return flat


class ResultsTable:
    """The rows of results.csv, keyed by case id, mirrored to the file on every change."""

    def __init__(self, path: Path | str, leading: Iterable[str] = (ID,)):
        self.path = Path(path)
        self.leading = list(leading)
        self.columns: list[str] = []
        self.rows: dict[str, dict[str, str]] = {}
        if self.path.exists():
            with open(self.path, newline="") as handle:
                reader = csv.DictReader(handle)
                self.columns = list(reader.fieldnames or [])
                for row in reader:
                    if row.get(ID):
                        # A later row of the same case (should not happen) wins.
                        self.rows[row[ID]] = {k: (v if v is not None else "") for k, v in row.items()
                                              if k is not None}
        for name in self.leading:
            if name not in self.columns:
                self.columns.insert(self.leading.index(name), name)

    def __contains__(self, case_id: str) -> bool:
        return case_id in self.rows

    def __len__(self) -> int:
        return len(self.rows)

    def get(self, case_id: str) -> dict[str, str] | None:
        return self.rows.get(case_id)

    def add(self, row: dict[str, Any]) -> None:
        """Add or replace the row of ``row['case_id']`` and make it durable before returning."""
        cells = {key: format_value(value) for key, value in row.items()}
        case_id = cells[ID]
        new_columns = [key for key in cells if key not in self.columns]
        replace = case_id in self.rows
        self.columns.extend(new_columns)
        self.rows[case_id] = cells
        if replace or new_columns or not self.path.exists():
            self.rewrite()
        else:
            with open(self.path, "a", newline="") as handle:
                csv.writer(handle).writerow([cells.get(c, "") for c in self.columns])
                handle.flush()
                os.fsync(handle.fileno())

    def drop(self, case_id: str) -> None:
        if self.rows.pop(case_id, None) is not None:
            self.rewrite()

    def rewrite(self) -> None:
        tmp = self.path.with_name(self.path.name + ".tmp")
        with open(tmp, "w", newline="") as handle:
            writer = csv.writer(handle)
            writer.writerow(self.columns)
            for cells in self.rows.values():
                writer.writerow([cells.get(c, "") for c in self.columns])
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, self.path)


def read_results(path: Path | str) -> list[dict[str, Any]]:
    """The rows of a results.csv with numbers, booleans and empty cells parsed."""
    with open(path, newline="") as handle:
        return [{k: ((v or None) if k in TEXT_COLUMNS else parse_value(v)) for k, v in row.items() if k is not None}
                for row in csv.DictReader(handle)]
