"""Process-wide settings for programs built on mjxdart: the `mjxdart` command, the benchmark and
experiment scripts, the tests. The library itself never sets them on import (mjxdart.runtime.precision sets
the matmul precision in scope at its entry points); a program that owns its process calls
``configure_process()`` first, before any jax work starts a backend."""

from __future__ import annotations

import os
import pathlib
import pickle
import threading
import time

from mjxdart._xla_env import configure_xla_flags
from mjxdart.runtime import precision


def configure_process() -> None:
    """Sets XLA_FLAGS for the installed jax (the XLA:CPU fusion-emitter flag, mjxdart._xla_env) and
    jax's default matmul precision to full float32 (precision.MATMUL_PRECISION) for the whole
    process. Idempotent. The flag only takes effect if no jax backend has started yet."""
    configure_xla_flags()
    import jax

    jax.config.update("jax_default_matmul_precision", precision.MATMUL_PRECISION)


def exit_when_orphaned(parent: int, period_s: float = 1.0) -> None:
    """Starts a daemon thread that ends this process once its parent (pid) has gone: a worker process
    whose parent was SIGKILLed (which cannot kill its workers) does not go on working for nobody."""

    def watch():
        while os.getppid() == parent:
            time.sleep(period_s)
        os._exit(3)

    threading.Thread(target=watch, daemon=True).start()


def answer_job(out: str | pathlib.Path, result) -> None:
    """A worker process's answer to one job (mjxdart.planning.nlp_processes, mjxdart.reference.replay_pool):
    `result` pickled into `out`, whole or not at all (written beside it, then renamed), then "ok" on
    stdout, which the parent reads before it reads `out`."""
    part = pathlib.Path(out).with_suffix(".partial")
    part.write_bytes(pickle.dumps(result))
    part.replace(out)
    print("ok", flush=True)
