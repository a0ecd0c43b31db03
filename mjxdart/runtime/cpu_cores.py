"""How many CPU cores this process should use (no jax import: the sweep's parent process reads it too).

`mjxdart sweep --workers N` on a CPU-only machine runs N worker processes on the same cores and tells
each its share in $MJXDART_CORES; release.cpu_parts splits the release NLP over that many processes
(mjxdart.planning.nlp_processes) instead of over every core of the machine (N workers x all cores would
oversubscribe them). The test suite gives each pytest-xdist worker its share the same way.
"""

from __future__ import annotations

import os

CORES_ENV = "MJXDART_CORES"


def machine_cores() -> int:
    """The cores this process may run on (sched_getaffinity; os.cpu_count off Linux, where it is missing)."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def available_cores() -> int:
    """$MJXDART_CORES if it is an integer >= 1 (a sweep worker's share), else machine_cores()."""
    share = os.environ.get(CORES_ENV, "").strip()
    if share.isdigit() and int(share) >= 1:
        return int(share)
    return machine_cores()


def worker_share(workers: int) -> int:
    """Each of `workers` processes' share of this process's available cores (>= 1)."""
    return max(1, available_cores() // max(1, workers))
