"""Full-throw throughput: MJX batched rollouts against C MuJoCo `mujoco.rollout` on all CPU cores.

The work: `mjxdart.rollout.reference_throw` (a fixed, limit-respecting throw: 0.3 s ramp, WSG
release, up to 0.46 s of full scene, then the dart-only RK4 flight to the board). MJX runs whole
throws (full scene + flight + scoring); the baseline runs the SAME command series for the SAME number
of full-scene steps in `mujoco.rollout` (threads = all cores), without drag (rollout has no per-step
callback; the held dart's drag is negligible) and without the flight phase, so the ratio is if
anything flattering to the baseline. "The same number": the steps MJX ran, i.e. the batch's largest
`ThrowResult.scene_steps` (the batch steps in lockstep until every throw's pads are
rollout.WATCH_DISTANCE clear after its handoff, RolloutConfig.stop_after_handoff), or the full 460
with --no-stop (the program before that change: both in one command with --variants stop no-stop).
Compile time is reported separately; runs are timed after `block_until_ready`, median of repeats.

With --throw default-plan the work is the main job's default throw instead
(experiments/results/default_plan_cpu.json: trapezoid ramp, 584 full-scene steps at most, the
torque-limited fast release), each lane's release velocity perturbed by 1 % as for the reference.

Run: python benchmarks/throughput.py [--batches 256 1024 ...] [--repeats 3] [--variants stop no-stop]
[--throw reference|default-plan]
Appends one row per batch and variant to benchmarks/results.csv (date, commit, device kind, ...).
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import os
import pathlib
import statistics
import time

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import rollout as mj_rollout
from results_file import append_rows, git_commit  # noqa: I001 (benchmarks/ is the script dir)

from mjxdart import drag as drag_mod
from mjxdart import kinematics, plan_io, rollout, trajectory
from mjxdart import scene as scene_mod

RESULTS = pathlib.Path(__file__).resolve().parent / "results.csv"
DEFAULT_PLAN = pathlib.Path(__file__).resolve().parent.parent / "experiments" / "results" / "default_plan_cpu.json"
STEPS = 460


def c_mujoco_baseline(scene, ctrl: np.ndarray, qpos0: np.ndarray, batch: int, repeats: int) -> float:
    """Seconds for `batch` open-loop rollouts of len(ctrl) steps in mujoco.rollout on all cores."""
    m = scene.mj_model
    nthread = os.cpu_count() or 1
    datas = [mujoco.MjData(m) for _ in range(nthread)]
    d = mujoco.MjData(m)
    d.qpos[:] = qpos0
    state = np.zeros(mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_FULLPHYSICS))
    mujoco.mj_getState(m, d, state, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    init = np.tile(state, (batch, 1))
    control = np.tile(ctrl[None], (batch, 1, 1))
    mj_rollout.rollout(m, datas, init[:2], control[:2])  # warm the pool
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        mj_rollout.rollout(m, datas, init, control, persistent_pool=True)
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--batches", type=int, nargs="+", default=None)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--baseline-batch", type=int, default=None, help="C MuJoCo batch (default: each batch, <= 4096)")
    ap.add_argument("--out", default=str(RESULTS))
    ap.add_argument("--variants", nargs="+", choices=("stop", "no-stop"), default=["stop"],
                    help="stop: the full-scene phase ends after the handoffs (the default program); "
                         "no-stop: every throw runs all STEPS steps")  # fmt: skip
    ap.add_argument("--throw", choices=("reference", "default-plan"), default="reference",
                    help="reference: rollout.reference_throw (460 steps); default-plan: the main job's plan "
                         "(experiments/results/default_plan_cpu.json, 584 steps)")  # fmt: skip
    args = ap.parse_args()
    device = jax.devices()[0]
    batches = args.batches or ([256, 1024, 4096, 8192, 16384] if device.platform == "gpu" else [16, 64])
    scene = scene_mod.load_scene()
    chain = kinematics.chain_from_scene(scene)
    if args.throw == "reference":
        params, board = rollout.reference_throw(scene, chain)
        base_cfg = rollout.RolloutConfig(trajectory=trajectory.TrajectoryConfig(kind="smooth", steps=STEPS))
    else:
        d = plan_io.read_plan(DEFAULT_PLAN)
        params, grid_cfg, board = rollout.throw_from_plan(d)
        tc = dataclasses.replace(grid_cfg.trajectory, steps=int(d["trajectory"]["steps"]))
        base_cfg = rollout.RolloutConfig(trajectory=tc)
    drag = drag_mod.WeathervaneDrag()
    for variant in args.variants:
        cfg = dataclasses.replace(base_cfg, stop_after_handoff=variant == "stop")
        rows = _run_variant(args, device, batches, scene, chain, params, board, cfg, drag, variant)
        append_rows(pathlib.Path(args.out), rows)
        print(f"appended {len(rows)} rows to {args.out}")


def _run_variant(args, device, batches, scene, chain, params, board, cfg, drag, variant) -> list[dict]:
    plan = trajectory.make_plan(params, cfg.trajectory, chain=chain)
    ctrl, _ = trajectory.actuator_commands(scene, plan)
    qpos0 = np.asarray(rollout.initial_data(scene, chain, plan.q_start).qpos, np.float64)
    ctrl = np.asarray(ctrl, np.float64)
    sim = rollout.batched_throws(scene, chain, cfg, drag)
    rows = []
    for B in batches:
        key = jax.random.PRNGKey(B)
        # Distinct throws: small random perturbations of the release velocity.
        pert = 1.0 + 0.01 * jax.random.normal(key, (B, 7))
        pb = jax.tree.map(lambda x, B=B: jnp.broadcast_to(x, (B,) + jnp.shape(x)), params)
        pb = pb.replace(v_release=pb.v_release * pert)
        bb = jax.tree.map(lambda x, B=B: jnp.broadcast_to(jnp.asarray(x, jnp.float32), (B,) + np.shape(x)), board)
        t = time.perf_counter()
        lowered = sim.lower(pb, bb)
        compiled = lowered.compile()
        compile_s = time.perf_counter() - t
        out = jax.block_until_ready(compiled(pb, bb))
        times = []
        for _ in range(args.repeats):
            t = time.perf_counter()
            out = jax.block_until_ready(compiled(pb, bb))
            times.append(time.perf_counter() - t)
        run_s = statistics.median(times)
        mem = None
        try:
            stats = device.memory_stats() or {}
            mem = stats.get("peak_bytes_in_use")
        except Exception:  # noqa: BLE001 - CPU devices have no memory stats
            pass
        steps = int(np.max(np.asarray(out.scene_steps)))  # what the lockstep batch ran
        nb = min(B, args.baseline_batch or 4096)
        base_s = c_mujoco_baseline(scene, ctrl[:steps], qpos0, nb, args.repeats) * (B / nb)
        row = dict(
            date=datetime.date.today().isoformat(),
            commit=git_commit(),
            device=device.device_kind,
            batch=B,
            full_scene_steps=steps,
            compile_s=round(compile_s, 2),
            run_s=round(run_s, 4),
            throws_per_s=round(B / run_s, 1),
            full_scene_steps_per_s=round(B * steps / run_s),
            c_mujoco_threads=os.cpu_count(),
            c_mujoco_throws_per_s=round(B / base_s, 1),
            ratio_vs_c_mujoco=round(base_s / run_s, 2),
            peak_device_bytes_per_throw=(round(mem / B) if mem else ""),
            valid_fraction=float(np.mean(np.asarray(out.valid))),
            program=variant,
            throw=args.throw,
            mean_scene_steps=round(float(np.mean(np.asarray(out.scene_steps))), 1),
        )
        rows.append(row)
        print(row, flush=True)
    return rows


if __name__ == "__main__":
    main()
