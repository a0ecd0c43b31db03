"""Time to solution: board pose -> verified plan, for the default board (compile included) and then
for new targets in the same process (compiled functions reused).

Each target's time includes the converged-physics check of its plan (mjxdart.reference.convergence: C
MuJoCo float64, the stored commands held over their control period, at the plan's step, half of it
and the reference step), as `mjxdart throw` runs it; the row records the check's verdict, its hit and
its own seconds (check_s). The default targets lie inside the envelope where the unloaded release is
in reach of the iiwa's torques (docs/converged-physics.md): the seed paper's board (2.0, -0.3, 1.5)
has no feasible release state there, and timing a search that cannot succeed says nothing.

Run: python benchmarks/time_to_solution.py [--targets X,Y,Z ...] [--starts N] [--candidates K]
[--refine R] [--kind K] [--margins 1.2,0.9] [--warm] [--compile-cache DIR]; appends (row by row) to time_to_solution.csv (--out) and every timed
progress line of the search to time_to_solution.log beside it: the breakdown of each target. With
several --margins (the ramp-room acceleration margin of the release NLP, SearchOptions.accel_margin)
the default board is solved once per margin first (the first solve compiles; the margin is a pytree
leaf, so the others do not), then the new targets with the last. With --warm each new target starts
from the previous target's feasible release states (search.solve_throw's warm_states).
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import pathlib
import time

import jax
import numpy as np

from mjxdart.io import plan_io
from mjxdart.io.results_file import append_rows, git_commit
from mjxdart.optim import search
from mjxdart.physics import board as board_mod
from mjxdart.physics import drag as drag_mod
from mjxdart.physics import scene as scene_mod
from mjxdart.planning.limits import get_limits
from mjxdart.reference import convergence
from mjxdart.runtime import compile_cache
from mjxdart.runtime.process import configure_process

configure_process()  # the XLA:CPU flag and full matmul precision for this script (mjxdart.runtime.process)

RESULTS = pathlib.Path(__file__).resolve().parent / "time_to_solution.csv"
TARGETS = [(1.25, -0.3, 1.2), (1.45, -0.15, 1.05), (1.05, 0.05, 1.2), (1.65, -0.35, 1.0), (1.3, -0.45, 1.15)]


def _log(path: pathlib.Path, line: str) -> None:
    """Prints a progress line and appends it to the run's log file (kept even if the run is killed)."""
    print(line, flush=True)
    with path.open("a") as f:
        f.write(line + "\n")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--targets", nargs="+", default=None, metavar="X,Y,Z",
                    help="board centres, m (default: five boards inside the unloaded release's envelope)")
    ap.add_argument("--starts", type=int, default=None)
    ap.add_argument("--candidates", type=int, default=None)
    ap.add_argument("--out", default=str(RESULTS))
    ap.add_argument("--margins", default="1.2", help="comma-separated accel_margin values")
    ap.add_argument("--kind", default=search.SearchOptions().kind)
    ap.add_argument("--ramp-torque", type=float, default=search.SearchOptions().ramp_torque,
                    help="SearchOptions.ramp_torque (share of the torque limits after gravity)")
    ap.add_argument("--refine", type=int, default=12, help="closed-loop iterations (SearchOptions.refine_iterations)")
    ap.add_argument("--compile-cache", default=None, metavar="DIR",
                    help="jax's persistent compilation cache in DIR (mjxdart.runtime.compile_cache; default off, "
                         "so the first target's time includes every compile); rows record it (compile_cache)")
    ap.add_argument("--warm", action="store_true",
                    help="new targets start from the previous target's feasible release states (solve_throw's "
                         "warm_states; the NLP runs only if none stays feasible)")
    args = ap.parse_args()
    targets = [tuple(float(x) for x in t.split(",")) for t in args.targets] if args.targets else TARGETS
    cache = compile_cache.enable(pathlib.Path(args.compile_cache)) if args.compile_cache else None
    if args.compile_cache and cache is None:
        ap.error(f"--compile-cache: {args.compile_cache!r} is not a writable directory")
    gpu = jax.devices()[0].platform == "gpu"
    margins = [float(m) for m in args.margins.split(",")]
    base = search.SearchOptions(
        # the CPU default is the main job's (SearchOptions: 512 starts, 16 candidates; 256 starts until
        # 2026-12-17, whose seed-0 default board ended torque-saturated where the main job's does not)
        n_starts=args.starts or (4096 if gpu else search.SearchOptions().n_starts),
        candidates=args.candidates or (32 if gpu else search.SearchOptions().candidates), kind=args.kind,
        refine_iterations=args.refine, ramp_torque=args.ramp_torque,
    )
    runs = [(0, targets[0], m) for m in margins] + [(i, c, margins[-1]) for i, c in enumerate(targets) if i > 0]
    rows, warm = [], None
    log_path = pathlib.Path(args.out).with_suffix(".log")  # the timed progress lines, beside the CSV
    log_path.parent.mkdir(parents=True, exist_ok=True)
    for n, (i, centre, margin) in enumerate(runs):
        opts = dataclasses.replace(base, accel_margin=margin)
        board = board_mod.board_at(centre)
        t = time.perf_counter()
        # the search's progress lines with the time since this target's start: the breakdown of a target
        log = lambda s, t=t: _log(log_path, f"  [{time.perf_counter() - t:7.2f} s] {s}")  # noqa: E731
        _log(log_path, f"target {centre} (first: {n == 0}), commit {git_commit()}, {jax.devices()[0].device_kind}")
        plan, result, stats = search.solve_throw(jax.random.PRNGKey(i), board, get_limits("paper"), opts, progress=log,
                                                 warm_states=warm if args.warm and n > 0 else None)  # fmt: skip
        if len(stats["release_states"]):
            warm = stats["release_states"]
        t_check = time.perf_counter()
        check = convergence.check_plan(plan_io.plan_to_dict(plan, result, scene_mod.load_scene(), drag_mod.WeathervaneDrag()))
        check_s = time.perf_counter() - t_check
        wall = time.perf_counter() - t
        log(convergence.describe(check))
        row = dict(date=datetime.date.today().isoformat(), commit=git_commit(), device=jax.devices()[0].device_kind, target=str(centre),
                   first=(n == 0), accel_margin=margin, kind=opts.kind, method=opts.method, refine=opts.refine_iterations, ramp_torque=opts.ramp_torque, starts=opts.n_starts, candidates=opts.candidates, wall_s=round(wall, 2),
                   error_mm=round(float(result.error) * 1e3, 2), rollouts=stats["rollouts"], warm_start=stats["warm_start"],
                   flags=",".join(k for k in ("torque_saturated", "saturated_before_release", "contact_after_release", "missed_board")
                                  if bool(getattr(result, k))),
                   limits_violated=",".join(plan.limit_report.violated), physics_step_s=plan.dt / plan.physics_substeps,
                   converged=check["converged"], converged_error_mm=round(check["converged_error_m"] * 1e3, 2),
                   converged_step_s=check["reference_step_s"], check_s=round(check_s, 2),
                   pad_sensitivity_mm=convergence.pad_sensitivity_mm(check), compile_cache=cache is not None)  # fmt: skip
        rows.append(row)
        print(row, flush=True)
        append_rows(pathlib.Path(args.out), [row])  # each row as it comes: a killed run keeps what it has
    print("median error over targets (mm, recorded):", np.median([r["error_mm"] for r in rows]))
    print("median converged error over targets (mm):", np.median([r["converged_error_mm"] for r in rows]))


if __name__ == "__main__":
    main()
