"""Full float32 matmul precision, in scope rather than process-wide.

GPUs run float32 matmuls as TF32 by default (~1e-3 relative error): kinematics, the release NLP's
1e-5 feasibility and MJX contact need true float32 (on an H100 with the default precision 0 of 4096
release starts converged where CPU float32 converged 2-7 %). The public entry points run under
``precise``; importing mjxdart leaves ``jax.config`` alone, so a user's own matmuls keep their setting.
The precision is part of jax's trace context: a program traced inside the scope is compiled for it.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import TypeVar

import jax

F = TypeVar("F", bound=Callable)

MATMUL_PRECISION = "highest"


def precise(fn: F) -> F:
    """Decorator: runs fn with jax.default_matmul_precision(MATMUL_PRECISION) in scope."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with jax.default_matmul_precision(MATMUL_PRECISION):
            return fn(*args, **kwargs)

    return wrapper  # type: ignore[return-value]
