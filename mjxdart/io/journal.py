"""Resumable JSON-lines journals: one record per finished unit of work (a board, a target, a batch).

Long experiments and sweeps append a record as soon as a unit is done and skip the units already in
the journal when rerun, so an interrupted run loses at most the unit in progress. A kill can still
land in the middle of a write: `read` ignores a torn last line (no newline, or not JSON) and
`append` first cuts such a tail off, so the file never holds a corrupt record after the next append.
"""

from __future__ import annotations

import json
import os
import pathlib


def _valid_prefix(data: bytes) -> int:
    """Length of the longest prefix of `data` made of complete, parseable JSON lines."""
    end = 0
    for line in data.splitlines(keepends=True):
        if not line.endswith(b"\n"):
            break
        try:
            json.loads(line)
        except ValueError:
            break
        end += len(line)
    return end


def read(path: str | os.PathLike) -> list[dict]:
    """All complete records of the journal at `path` ([] if it does not exist)."""
    p = pathlib.Path(path)
    if not p.exists():
        return []
    data = p.read_bytes()
    return [json.loads(line) for line in data[: _valid_prefix(data)].splitlines()]


def append(path: str | os.PathLike, record: dict) -> None:
    """Appends one record (one line, flushed and fsynced) after cutting off any torn tail."""
    p = pathlib.Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    line = (json.dumps(record, allow_nan=False) + "\n").encode()
    with open(p, "ab+") as f:
        f.seek(0)
        good = _valid_prefix(f.read())
        if good != f.tell():
            f.truncate(good)
        f.write(line)
        f.flush()
        os.fsync(f.fileno())
