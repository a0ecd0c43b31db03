"""Shared by the benchmark scripts: append result rows to a CSV, and the current git commit."""

from __future__ import annotations

import csv
import pathlib
import subprocess


def git_commit() -> str:
    """Short hash of HEAD, or 'unknown' outside a git checkout (e.g. on the device machine)."""
    try:
        return subprocess.check_output(
            ["git", "rev-parse", "--short", "HEAD"], text=True, stderr=subprocess.DEVNULL
        ).strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def append_rows(path: str | pathlib.Path, rows: list[dict]) -> None:
    """Appends rows to a CSV (header written when the file is new). Rows with columns the file lacks
    rewrite it once with the union of the columns (old rows get empty cells), atomically."""
    path = pathlib.Path(path)
    fields = list(rows[0])
    if path.exists():
        with path.open(newline="") as f:
            reader = csv.DictReader(f)
            old_fields, old_rows = list(reader.fieldnames or []), list(reader)
        if [c for c in fields if c not in old_fields]:
            union = old_fields + [c for c in fields if c not in old_fields]
            tmp = path.with_suffix(path.suffix + ".tmp")
            with tmp.open("w", newline="") as f:
                w = csv.DictWriter(f, fieldnames=union)
                w.writeheader()
                w.writerows(old_rows + rows)
            tmp.replace(path)
            return
        fields = old_fields
    new = not path.exists()
    with path.open("a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields, restval="")
        if new:
            w.writeheader()
        w.writerows(rows)
