"""Benchmark result files (`mjxdart bench`, benchmarks/*.py): append rows to a CSV; the source's git commit."""

from __future__ import annotations

import csv
import io
import os
import pathlib
import subprocess

from mjxdart.io.plan_io import atomic_write_text

COMMIT_ENV = "MJXDART_COMMIT"  # names the source tree where git cannot (a copied working tree)


def git_commit(source: str | pathlib.Path | None = None) -> str:
    """Short hash of HEAD of the checkout `source` (default: the one this package is imported from,
    whatever the working directory), with '+dirty' where tracked files differ from HEAD; 'unknown'
    where it is not a git checkout (an installed wheel). $MJXDART_COMMIT, where set, is returned
    as is: the device machine runs a copy of the working tree whose git metadata can be a stale
    commit's, so its rows read '<stale>+dirty' unless the command names the tree it ran."""
    named = os.environ.get(COMMIT_ENV, "").strip()
    if named:
        return named
    cwd = pathlib.Path(source) if source is not None else pathlib.Path(__file__).resolve().parent
    try:
        head = subprocess.check_output(["git", "rev-parse", "--short", "HEAD"], text=True,
                                       stderr=subprocess.DEVNULL, cwd=cwd).strip()  # fmt: skip
        changed = subprocess.check_output(["git", "status", "--porcelain", "--untracked-files=no"], text=True,
                                          stderr=subprocess.DEVNULL, cwd=cwd).strip()  # fmt: skip
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + ("+dirty" if changed else "")


def append_rows(path: str | pathlib.Path, rows: list[dict]) -> None:
    """Appends rows to a CSV: the old rows and the new ones are written to a temporary file that then
    replaces the old one (a killed run leaves the old file or the new one, never half a row). Rows with
    columns the file lacks widen the header to the union of the columns (old rows get empty cells)."""
    path = pathlib.Path(path)
    fields, old_rows = [], []
    for r in rows:  # the union of the new rows' columns, in order of appearance
        fields += [c for c in r if c not in fields]
    if path.exists():
        with path.open(newline="") as f:
            reader = csv.DictReader(f)
            old_fields, old_rows = list(reader.fieldnames or []), list(reader)
        fields = old_fields + [c for c in fields if c not in old_fields]
    buf = io.StringIO(newline="")
    w = csv.DictWriter(buf, fieldnames=fields, restval="")
    w.writeheader()
    w.writerows(old_rows + rows)
    atomic_write_text(path, buf.getvalue())
