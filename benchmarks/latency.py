"""Latency of one batched throw at the search's small batch widths, under the XLA flags in effect.

The closed-loop search (mjxdart.optim.search) re-simulates its `candidates` lanes (32 on the GPU) once per
refinement iteration, so a new target's time is dominated by how long ONE small batch of full
throws takes, not by throughput. This times `rollout.throw_program` on the reference throw with the
search's horizon at each batch width (compile separately, then the median call) and records the
XLA_FLAGS and scan unroll it ran under, so runs under different flags can be compared.

Run: python benchmarks/latency.py [--batches 32 256] [--steps 540] [--unroll 1] [--out DIR]
Appends rows to benchmarks/latency.csv (or DIR/latency.csv).
"""

from __future__ import annotations

import argparse
import datetime
import os
import pathlib
import statistics
import time

import jax
import jax.numpy as jnp

from mjxdart.io.results_file import append_rows, git_commit
from mjxdart.physics import drag as drag_mod
from mjxdart.physics import kinematics, rollout
from mjxdart.physics import scene as scene_mod
from mjxdart.planning import trajectory
from mjxdart.runtime.process import configure_process

configure_process()  # the XLA:CPU flag and full matmul precision for this script (mjxdart.runtime.process)

RESULTS = pathlib.Path(__file__).resolve().parent / "latency.csv"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--batches", type=int, nargs="+", default=[32, 256])
    ap.add_argument("--steps", type=int, default=540, help="full-scene steps (the default search's horizon)")
    ap.add_argument("--unroll", type=int, default=1)
    ap.add_argument("--dynamic", action="store_true",
                    help="the search's program: horizon as a traced argument on a 1 s grid (throw_program(dynamic_horizon=True))")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    scene = scene_mod.load_scene()
    chain = kinematics.chain_from_scene(scene)
    params, board = rollout.reference_throw(scene, chain)
    grid = max(args.steps, 1000) if args.dynamic else args.steps
    cfg = rollout.RolloutConfig(trajectory=trajectory.TrajectoryConfig(kind="smooth", steps=grid),
                                scan_unroll=args.unroll)  # fmt: skip
    program = rollout.throw_program(scene, chain, cfg, dynamic_horizon=args.dynamic)
    extra = (args.steps,) if args.dynamic else ()
    drag = drag_mod.WeathervaneDrag()
    rows = []
    for B in args.batches:
        pb = jax.tree.map(lambda x, B=B: jnp.broadcast_to(jnp.asarray(x), (B,) + jnp.shape(x)), params)
        pb = pb.replace(v_release=pb.v_release * (1.0 + 0.01 * jax.random.normal(jax.random.PRNGKey(B), (B, 7))))
        bb = jax.tree.map(lambda x, B=B: jnp.broadcast_to(jnp.asarray(x, jnp.float32), (B,) + jnp.shape(x)), board)
        t = time.perf_counter()
        compiled = program.lower(pb, bb, drag, *extra).compile()
        compile_s = time.perf_counter() - t
        jax.block_until_ready(compiled(pb, bb, drag, *extra))
        times = []
        for _ in range(args.repeats):
            t = time.perf_counter()
            jax.block_until_ready(compiled(pb, bb, drag, *extra))
            times.append(time.perf_counter() - t)
        call_s = statistics.median(times)
        row = dict(date=datetime.date.today().isoformat(), commit=git_commit(), device=jax.devices()[0].device_kind, batch=B,
                   steps=args.steps, dynamic=args.dynamic, unroll=args.unroll, xla_flags=os.environ.get("XLA_FLAGS", ""),
                   compile_s=round(compile_s, 2), call_s=round(call_s, 4), us_per_step=round(call_s / args.steps * 1e6, 1))  # fmt: skip
        rows.append(row)
        print(row, flush=True)
    path = pathlib.Path(args.out) / "latency.csv" if args.out else RESULTS
    path.parent.mkdir(parents=True, exist_ok=True)
    append_rows(path, rows)


if __name__ == "__main__":
    main()
