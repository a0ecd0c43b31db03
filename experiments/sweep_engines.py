"""The same CPU sweep through both engines: `mjxdart sweep --workers N` (processes, fixed shards) and
`--engine ray --workers N` (Ray actors, load-balanced): wall time and each worker's idle share.

A process worker's busy time is the sum of its boards' wall_s (its journal); its idle share is
1 - busy / the sweep's wall (a worker that finishes its shard early waits for the others: the cost
of fixed shards). A Ray worker's busy time runs from a board's hand-out to its result; its idle share
is 1 - busy / its life (start-up and imports included). Each engine starts on an empty output folder
with the persistent compile cache as the machine has it (the first run may fill it for the second:
run twice and keep the second pair, or pass MJXDART_CACHE_DIR=off).

Run: python experiments/sweep_engines.py [--workers 2] [--boards X0 X1 NX Y0 Y1 NY Z] [--starts 64]
Writes experiments/results/sweep_engines_cpu.json.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import subprocess
import sys
import tempfile
import time

from mjxdart.io import journal
from mjxdart.runs import sweep

ROOT = pathlib.Path(__file__).resolve().parent.parent


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--grid", nargs=7, type=float, default=[1.0, 1.4, 3, -0.4, 0.0, 2, 1.2], metavar="V")
    ap.add_argument("--starts", type=int, default=64)
    ap.add_argument("--candidates", type=int, default=4)
    ap.add_argument("--out", default=str(ROOT / "experiments" / "results" / "sweep_engines_cpu.json"))
    args = ap.parse_args()
    g = args.grid
    grid = ["--x", str(g[0]), str(g[1]), str(int(g[2])), "--y", str(g[3]), str(g[4]), str(int(g[5])), "--z", str(g[6])]
    base = [sys.executable, "-m", "mjxdart.cli", "sweep", *grid, "--starts", str(args.starts), "--candidates",
            str(args.candidates), "--workers", str(args.workers), "--json"]  # fmt: skip
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for engine, extra in (("process", []), ("ray", ["--engine", "ray"])):
            out = pathlib.Path(tmp) / engine
            t0 = time.perf_counter()
            r = subprocess.run([*base, *extra, "--out", str(out)], capture_output=True, text=True)
            wall = time.perf_counter() - t0
            if r.returncode != 0:
                raise SystemExit(f"{engine}: exit {r.returncode}\n{r.stderr[-3000:]}")
            summary = json.loads(r.stdout.strip().splitlines()[-1])
            recs = list(sweep.records(out).values())
            if engine == "process":
                workers = []
                for k in range(args.workers):
                    mine = [x for x in recs if x["shard"] == f"{k + 1}/{args.workers}"]
                    busy = sum(x["wall_s"] for x in mine)
                    workers.append({"number": k + 1, "boards": len(mine), "busy_s": round(busy, 1),
                                    "idle_share": round(1 - busy / wall, 3)})  # fmt: skip
            else:
                workers = json.loads((out / "ray_workers.json").read_text())["workers"]
            row = {"engine": engine, "workers": args.workers, "boards": summary["boards"], "done": summary["done"],
                   "wall_s": round(wall, 1), "solve_s_total": summary["wall_s_total"], "per_worker": workers,
                   "within_goal_clean": summary["within_goal_clean"], "converged": summary["converged"],
                   "journal_lines": sum(len(journal.read(p)) for p in out.glob("sweep-*-of-*.jsonl"))}  # fmt: skip
            rows.append(row)
            print(json.dumps(row), flush=True)
    pathlib.Path(args.out).write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
