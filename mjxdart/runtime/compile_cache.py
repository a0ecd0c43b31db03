"""jax's persistent compilation cache for the command line: a second run skips XLA's compiles.

On the CPU much of a first `mjxdart throw` is XLA compiling (the throw program ~35 s, the release
NLP's solver ~43 s of tracing and compiling since its loops run outside the vmap over starts, ~100 s
before; 2-core dev machine, benchmarks/release_nlp.csv). `mjxdart throw | simulate | render` keep the
compiled programs in a directory, so a later run with the same jax, scene and shapes loads them
instead (measured: the batched default-plan throw program 37.6 s cold, 15.4 s from the cache, the
rest being tracing and lowering, which every run repeats; the same results bit for bit).

Where: $MJXDART_CACHE_DIR, else $XDG_CACHE_HOME/mjxdart/xla, else ~/.cache/mjxdart/xla;
MJXDART_CACHE_DIR=off (or empty) turns it off. Entries are keyed by jax on the program, the jax
version and the backend, so a stale one is never used. The directory is not size-capped (the
default main job wrote 6.4 MB in 10 entries; other boards reuse them, other batch widths or scenes
add their own); delete it at will. A run killed while jax writes an entry can leave it
truncated: jax then warns ("Error reading persistent compilation cache entry"), compiles again and
gives the same result; deleting the directory silences it.
"""

from __future__ import annotations

import os
import pathlib

ENV = "MJXDART_CACHE_DIR"
_OFF = ("", "off", "none", "0", "false")
MIN_COMPILE_S = 1.0  # programs that compile faster are not written (jax's default threshold)


def cache_dir(environ=None) -> pathlib.Path | None:
    """The cache directory the environment asks for (module docstring), or None when it is off."""
    env = os.environ if environ is None else environ
    if ENV in env:
        value = env[ENV].strip()
        return None if value.lower() in _OFF else pathlib.Path(value).expanduser()
    base = env.get("XDG_CACHE_HOME") or "~/.cache"
    return pathlib.Path(base).expanduser() / "mjxdart" / "xla"


def enable(directory: pathlib.Path | None, min_compile_s: float = MIN_COMPILE_S) -> pathlib.Path | None:
    """Points jax's persistent compilation cache at `directory` (created if missing); None or an
    unwritable directory leaves it off. Call before the first compile. Returns the directory in use."""
    if directory is None:
        return None
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    if not os.access(directory, os.W_OK):
        return None
    import jax

    jax.config.update("jax_compilation_cache_dir", str(directory))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", float(min_compile_s))
    return directory
