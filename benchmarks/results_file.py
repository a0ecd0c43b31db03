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
    """Appends rows to a CSV (header written when the file is new)."""
    path = pathlib.Path(path)
    new = not path.exists()
    with path.open("a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        if new:
            w.writeheader()
        w.writerows(rows)
