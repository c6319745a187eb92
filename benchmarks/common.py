"""Small pieces the benchmark scripts share (they run as scripts, with benchmarks/ on the path)."""

from __future__ import annotations

import csv
import os


def write_rows(path, rows) -> str:
    """Writes dict rows as a CSV file, columns in first-seen order over all rows (a cell a row
    lacks is left empty), creating the folder; returns the path."""
    fields = list(dict.fromkeys(k for r in rows for k in r))
    os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields, restval="")
        w.writeheader()
        w.writerows(rows)
    return path
