"""XLA:CPU flag workaround, applied before jax initialises a backend.

jax 0.7.1 .. 0.10.x ship XLA:CPU "fusion emitters" that make MJX on an arm-like chain 100-1000x
slower (measured: ~20 steps/s at vmap 64 on the 2-core CI machine; ~10k steps/s with the flag off).
jax >= 0.11 is fast and *aborts* on the flag ("Unknown flag in XLA_FLAGS"), and older jax does not
need it. The flag only changes XLA:CPU code generation, so it is harmless for a GPU backend of the
same jax version. This module is imported first by ``mjxdart/__init__.py``, by ``tests/conftest.py``
and by ``.ci/run`` (``python -m mjxdart._xla_env``) so the rule lives in one place.
"""

from __future__ import annotations

import importlib.metadata
import os
import re

FUSION_FLAG = "--xla_cpu_use_fusion_emitters=false"
_SLOW_RANGE = ((0, 7, 1), (0, 11, 0))  # [first affected, first fixed)


def _parse_version(text: str) -> tuple[int, int, int]:
    """'0.10.2' / '0.10.2.dev1' -> (0, 10, 2)."""
    parts = [int(p) for p in re.findall(r"\d+", text)[:3]]
    return tuple((parts + [0, 0, 0])[:3])  # type: ignore[return-value]


def needs_fusion_flag(jax_version: str) -> bool:
    """True where this jax version needs the fusion-emitter flag for fast MJX on CPU."""
    v = _parse_version(jax_version)
    return _SLOW_RANGE[0] <= v < _SLOW_RANGE[1]


def configured_xla_flags(current: str | None, jax_version: str) -> str:
    """Returns XLA_FLAGS with the fusion flag appended or removed as the jax version requires."""
    flags = [f for f in (current or "").split() if not f.startswith("--xla_cpu_use_fusion_emitters")]
    if needs_fusion_flag(jax_version):
        flags.append(FUSION_FLAG)
    return " ".join(flags)


def configure_xla_flags() -> str:
    """Sets os.environ['XLA_FLAGS'] for the installed jax; returns the value (idempotent)."""
    try:
        version = importlib.metadata.version("jax")
    except importlib.metadata.PackageNotFoundError:
        return os.environ.get("XLA_FLAGS", "")
    value = configured_xla_flags(os.environ.get("XLA_FLAGS"), version)
    if value:
        os.environ["XLA_FLAGS"] = value
    else:
        os.environ.pop("XLA_FLAGS", None)
    return value


if __name__ == "__main__":  # `eval "$(python -m mjxdart._xla_env)"` in shell scripts
    print(f"export XLA_FLAGS='{configure_xla_flags()}'")
