"""What one diverged (non-finite) lane costs a vmapped batch of throws, with and without the
rollout's restart of diverged lanes (RolloutConfig.restart_diverged).

MJX's constraint solver runs to its iteration caps on a NaN state (NaN fails every convergence test)
and a vmapped batch waits for its slowest lane. This times the reference throw's static-scan program
at batch B for: B clean copies, the same with lane 0's release velocity NaN, with restart on and off
(two programs, compiled first; the best of --repeats calls each). Appends rows to diverged_lane.csv.

Run: python benchmarks/diverged_lane.py [--batch 4,32] [--repeats 3] [--out FILE]
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import pathlib
import time

import jax
import jax.numpy as jnp

from mjxdart.io.results_file import append_rows, git_commit
from mjxdart.optim import search
from mjxdart.physics import drag as drag_mod
from mjxdart.physics import kinematics, rollout
from mjxdart.physics import scene as scene_mod
from mjxdart.planning import trajectory
from mjxdart.runtime.process import configure_process

configure_process()  # the XLA:CPU flag and full matmul precision for this script (mjxdart.runtime.process)

RESULTS = pathlib.Path(__file__).resolve().parent / "diverged_lane.csv"


def _best(fn, *args, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - t)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--batch", default="4,32", help="comma-separated batch sizes")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default=str(RESULTS))
    args = ap.parse_args()
    scene = scene_mod.load_scene()
    chain = kinematics.chain_from_scene(scene)
    params, board = rollout.reference_throw(scene, chain)
    base = search.rollout_config(trajectory.release_clear_time(params, "ballistic"), "ballistic", scene.timestep)
    drag = drag_mod.WeathervaneDrag()
    device = jax.devices()[0].device_kind
    for b in [int(s) for s in args.batch.split(",")]:
        wide = lambda t, b=b: jax.tree.map(lambda a: jnp.broadcast_to(jnp.asarray(a), (b,) + jnp.shape(a)), t)  # noqa: E731
        clean, boards = wide(params), wide(board)
        one_nan = clean.replace(v_release=clean.v_release.at[0, 3].set(jnp.nan))
        rows = []
        for restart in (True, False):
            program = rollout.throw_program(scene, chain, dataclasses.replace(base, restart_diverged=restart))
            t = time.perf_counter()
            out = jax.block_until_ready(program(one_nan, boards, drag))
            compile_s = time.perf_counter() - t
            assert bool(out.diverged[0]) and not bool(out.diverged[1:].any())
            t_clean = _best(program, clean, boards, drag, repeats=args.repeats)
            t_nan = _best(program, one_nan, boards, drag, repeats=args.repeats)
            rows.append(dict(date=datetime.date.today().isoformat(), commit=git_commit(), device=device, batch=b,
                             steps=base.trajectory.steps, restart_diverged=restart, compile_s=round(compile_s, 1),
                             clean_s=round(t_clean, 4), one_nan_lane_s=round(t_nan, 4),
                             ratio=round(t_nan / t_clean, 2)))  # fmt: skip
            print(rows[-1], flush=True)
        append_rows(pathlib.Path(args.out), rows)


if __name__ == "__main__":
    main()
