"""Progress a person reads, for work of known length: a text bar and a callback that prints one."""

from __future__ import annotations

import sys
import time


def bar(done: int, total: int, width: int = 24) -> str:
    """'[#####...] done/total (pct %)': the share of `total` done, as `width` characters."""
    frac = done / total if total else 1.0
    n = int(round(frac * width))
    return f"[{'#' * n}{'.' * (width - n)}] {done}/{total} ({frac * 100:.0f} %)"


def progress_bar(label: str, width: int = 24, stream=None):
    """A progress callback (done, total) that prints one bar line per call: label, the bar, the
    seconds so far and the time left at the rate so far (the first call's share includes compiling)."""
    t0 = time.perf_counter()

    def show(done: int, total: int) -> None:
        el = time.perf_counter() - t0
        left = "" if done in (0, total) else f", ~{el / done * (total - done):.0f} s left"
        print(f"{label} {bar(done, total, width)}, {el:.0f} s{left}", file=stream or sys.stdout, flush=True)

    return show
