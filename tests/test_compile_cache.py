"""mjxdart.runtime.compile_cache: where the CLI keeps compiled programs, and that a second run reuses them."""

import os
import pathlib
import subprocess
import sys

from mjxdart.runtime import compile_cache

_PROGRAM = """
import sys
from mjxdart.runtime import compile_cache
compile_cache.enable(__import__("pathlib").Path(sys.argv[1]), min_compile_s=0.0)
import jax, jax.numpy as jnp
print(float(jax.jit(lambda x: jnp.sin(x) @ jnp.cos(x).T + 1.0)(jnp.ones((4, 4)))[0, 0]))
"""


def _run(*args, env=None):
    out = subprocess.run([sys.executable, "-c", *args], capture_output=True, text=True, timeout=120,
                         env={**os.environ, **(env or {})})  # fmt: skip
    assert out.returncode == 0, out.stderr[-2000:]
    return out


def test_cache_dir_from_the_environment():
    assert compile_cache.cache_dir({"MJXDART_CACHE_DIR": "/x/y"}) == pathlib.Path("/x/y")
    for off in ("off", "", " OFF ", "none", "0"):
        assert compile_cache.cache_dir({"MJXDART_CACHE_DIR": off}) is None
    assert compile_cache.cache_dir({"XDG_CACHE_HOME": "/c"}) == pathlib.Path("/c/mjxdart/xla")
    assert compile_cache.cache_dir({}) == pathlib.Path("~/.cache/mjxdart/xla").expanduser()


def test_enable_off_or_unwritable_is_a_no_op(tmp_path):
    assert compile_cache.enable(None) is None
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert compile_cache.enable(blocker / "sub") is None  # cannot be created: left off, no error


def test_second_process_reads_the_entries_the_first_wrote(tmp_path):
    d = tmp_path / "xla"
    first = _run(_PROGRAM, str(d)).stdout
    entries = {p.name: p.stat().st_mtime_ns for p in d.iterdir()}
    assert any(n.startswith("jit__lambda") for n in entries), entries
    second = _run(_PROGRAM, str(d)).stdout
    assert second == first
    assert {p.name: p.stat().st_mtime_ns for p in d.iterdir()} == entries  # read, nothing rewritten


def test_a_truncated_entry_costs_a_compile_not_a_wrong_result(tmp_path):
    """What a run killed while jax writes an entry leaves behind (module docstring)."""
    d = tmp_path / "xla"
    first = _run(_PROGRAM, str(d))
    entry = next(p for p in d.iterdir() if p.name.startswith("jit__lambda"))
    entry.write_bytes(entry.read_bytes()[: entry.stat().st_size // 2])
    again = _run(_PROGRAM, str(d))
    assert again.stdout == first.stdout
    assert "persistent compilation cache" in again.stderr


def test_the_cli_turns_it_on_for_its_jax_commands(tmp_path):
    d = tmp_path / "cli-cache"
    code = ("import sys, jax; from mjxdart import cli; rc = cli.main(['simulate', sys.argv[1]]); "
            "print(rc, jax.config.jax_compilation_cache_dir)")  # fmt: skip
    out = _run(code, str(tmp_path / "missing.json"), env={"MJXDART_CACHE_DIR": str(d)}).stdout.split()
    assert out == ["2", str(d)]  # the missing plan is a user error (exit 2); the cache was set first
    off = _run(code, str(tmp_path / "missing.json"), env={"MJXDART_CACHE_DIR": "off"}).stdout.split()
    assert off == ["2", "None"]
