"""Resumable JSON-lines journals (mjxdart.io.journal): a torn last line is never read and is cut off by the
next append; a killed writer process leaves only complete records."""

import json
import subprocess
import sys
import time

import pytest
from hypothesis import given
from hypothesis import strategies as st

from mjxdart.io import journal


def test_append_then_read(tmp_path):
    p = tmp_path / "j.jsonl"
    assert journal.read(p) == []
    journal.append(p, {"board": [2.0, -0.3, 1.5], "error_mm": 0.7})
    journal.append(p, {"board": [1.8, 0.1, 1.5], "error_mm": None})
    assert journal.read(p) == [{"board": [2.0, -0.3, 1.5], "error_mm": 0.7}, {"board": [1.8, 0.1, 1.5], "error_mm": None}]


@given(cut=st.integers(min_value=1, max_value=60))
def test_torn_tail_is_ignored_and_cut_by_the_next_append(tmp_path_factory, cut):
    p = tmp_path_factory.mktemp("j") / "j.jsonl"
    journal.append(p, {"a": 1})
    full = (json.dumps({"b": "x" * 50, "c": [1, 2, 3]}) + "\n").encode()
    with open(p, "ab") as f:  # a writer killed part-way through its line
        f.write(full[: min(cut, len(full) - 1)])
    assert journal.read(p) == [{"a": 1}]
    journal.append(p, {"d": 2})
    assert journal.read(p) == [{"a": 1}, {"d": 2}]
    assert p.read_bytes().count(b"\n") == 2


def test_non_finite_values_are_refused(tmp_path):
    with pytest.raises(ValueError):
        journal.append(tmp_path / "j.jsonl", {"error": float("nan")})
    assert journal.read(tmp_path / "j.jsonl") == []


def test_killed_writer_leaves_only_complete_records(tmp_path):
    """A process appending big records as fast as it can is SIGKILLed at several moments; every
    record read back is complete, and appending goes on cleanly after each kill."""
    p = tmp_path / "j.jsonl"
    code = ("import sys; from mjxdart.io import journal\n"
            "i = 0\n"
            "while True:\n"
            "    journal.append(sys.argv[1], {'i': i, 'pad': 'x' * 200000}); i += 1\n")  # fmt: skip
    for delay in (0.3, 0.45, 0.6):
        proc = subprocess.Popen([sys.executable, "-c", code, str(p)])
        time.sleep(delay)
        proc.kill()
        proc.wait()
        rows = journal.read(p)
        assert all(len(r["pad"]) == 200000 for r in rows)
    journal.append(p, {"i": -1, "pad": ""})
    assert journal.read(p)[-1] == {"i": -1, "pad": ""}
