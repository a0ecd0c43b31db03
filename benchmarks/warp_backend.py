"""MJX's Warp backend (`impl='warp'`) against its JAX backend on the full throw scene: speed and agreement.

The work is benchmarks/throughput.py's: the reference throw (`mjxdart.physics.rollout.reference_throw`), B
lanes with 1 % random release-velocity perturbations, each lane's own command series, STEPS
full-scene steps from the held-dart start (grasp, WSG opening, the dart leaving the pads by
contact). Both backends run the same `lax.scan` of `vmap(mjx.step)` with the same commands; no drag
(the Warp step is an FFI call, mjxdart's JAX drag would sit between calls), so this compares the
physics step only. C MuJoCo `mujoco.rollout` on all cores runs the same command series in the same
command (mjxdart.runs.bench.c_mujoco_seconds), for the ratio.

Agreement: the dart's state at the horizon (it is in free flight by then) goes through mjxdart's
dart-only flight (RK4, weathervane drag) to the reference board; the hit of each lane under Warp is
compared with the same lane under JAX and with C MuJoCo (float64) on the first `--check` lanes.

Run (GPU; needs warp-lang, not a dependency of mjxdart):
    python benchmarks/warp_backend.py [--batches 4096 8192 32768] [--repeats 3] [--out DIR]
Appends rows to benchmarks/warp_backend.csv (or DIR/warp_backend.csv).
"""

from __future__ import annotations

import argparse
import datetime
import os
import pathlib

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx
from mujoco import rollout as mj_rollout

from mjxdart.io.results_file import append_rows, git_commit
from mjxdart.physics import drag as drag_mod
from mjxdart.physics import flight, kinematics, rollout
from mjxdart.physics import scene as scene_mod
from mjxdart.planning import trajectory
from mjxdart.runs import bench
from mjxdart.runtime.process import configure_process

configure_process()  # the XLA:CPU flag and full matmul precision for this script (mjxdart.runtime.process)

RESULTS = pathlib.Path(__file__).resolve().parent / "warp_backend.csv"
CONTACTS_PER_LANE = 8  # four sphere-capsule pad pairs give one contact each; room to spare
ROWS_PER_LANE = 48  # 4 pyramidal condim-3 contacts (16 rows) + 9 joint limits, with room

STEPS = bench.REFERENCE_STEPS  # the reference throw's grid, as benchmarks/throughput.py's


def lane_inputs(scene, chain, cfg, params, B: int, key):
    """(qpos0 (B, nq), ctrl (B, STEPS, nu)) of B perturbed reference throws."""
    pert = 1.0 + 0.01 * jax.random.normal(key, (B, 7))
    pb = jax.tree.map(lambda x: jnp.broadcast_to(x, (B,) + jnp.shape(x)), params)
    pb = pb.replace(v_release=pb.v_release * pert)

    def one(p):
        plan = trajectory.make_plan(p, cfg.trajectory, chain=chain)
        ctrl, _ = trajectory.actuator_commands(scene, plan)
        return rollout.initial_data(scene, chain, plan.q_start).qpos, ctrl

    return jax.jit(jax.vmap(one))(pb)


def program(mx, d_init, steps: int):
    """jit: (qpos0 (B, nq), ctrl (B, steps, nu)) -> (dart qpos (B, 7), dart qvel (B, 6)) at the horizon."""
    def run(qpos0, ctrl):
        d = jax.vmap(lambda q: d_init.replace(qpos=q))(qpos0)

        def f(d, u):
            return jax.vmap(mjx.step, in_axes=(None, 0))(mx, d.replace(ctrl=u)), None

        d, _ = jax.lax.scan(f, d, jnp.swapaxes(ctrl, 0, 1))
        return d.qpos, d.qvel

    return jax.jit(run)


def hits(scene, board, qpos, qvel):
    """(B, 2) board hits, m, from full-scene end states (B, nq), (B, nv) via the dart-only flight."""
    ix = scene.index
    body = flight.dart_body_from_scene(scene)
    drag = drag_mod.WeathervaneDrag()
    b = jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), board)

    def one(q, v):
        dq, dv = q[ix.dart_qpos : ix.dart_qpos + 7], v[ix.dart_dof : ix.dart_dof + 6]
        s = flight.DartState(pos=dq[:3], quat=dq[3:] / jnp.linalg.norm(dq[3:]), vel=dv[:3], omega=dv[3:])
        return flight.simulate_flight(body, drag, b, s, 1e-3, 1.0).hit_board

    return np.asarray(jax.jit(jax.vmap(one))(jnp.asarray(qpos, jnp.float32), jnp.asarray(qvel, jnp.float32)))


def c_mujoco_states(scene, qpos0: np.ndarray, ctrl: np.ndarray):
    """C MuJoCo (float64) end states of the given lanes: (qpos (n, nq), qvel (n, nv))."""
    m = scene.mj_model
    d = mujoco.MjData(m)
    size = mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    init = np.zeros((len(qpos0), size))
    for i, q in enumerate(qpos0):
        mujoco.mj_resetData(m, d)
        d.qpos[:] = q
        mujoco.mj_getState(m, d, init[i], mujoco.mjtState.mjSTATE_FULLPHYSICS)
    state, _ = mj_rollout.rollout(m, [mujoco.MjData(m) for _ in range(os.cpu_count() or 1)], init, ctrl)
    last = state[:, -1]
    return last[:, 1 : 1 + m.nq], last[:, 1 + m.nq : 1 + m.nq + m.nv]


def timed(fn, args, repeats: int):
    """(outputs, compile_s, median run_s): mjxdart.runs.bench.compile_and_time."""
    _, compile_s, out, run_s = bench.compile_and_time(fn, tuple(args), repeats)
    return out, compile_s, run_s


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--batches", type=int, nargs="+", default=[4096, 8192, 32768])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--check", type=int, default=64, help="lanes compared with C MuJoCo")
    ap.add_argument("--baseline-batch", type=int, default=4096)
    ap.add_argument("--out", default=None, help="directory for warp_backend.csv (default benchmarks/)")
    args = ap.parse_args()
    device = jax.devices()[0]
    scene = scene_mod.load_scene()
    chain = kinematics.chain_from_scene(scene)
    params, board = rollout.reference_throw(scene, chain)
    cfg = rollout.RolloutConfig(trajectory=trajectory.TrajectoryConfig(kind="smooth", steps=STEPS))
    m = scene.mj_model
    rows = []
    for B in args.batches:
        qpos0, ctrl = lane_inputs(scene, chain, cfg, params, B, jax.random.PRNGKey(B))
        res = {}
        for impl in ("jax", "warp"):
            extra = dict(naconmax=CONTACTS_PER_LANE * B, njmax=ROWS_PER_LANE) if impl == "warp" else {}
            try:
                mx = mjx.put_model(m, impl=impl)
                d_init = mjx.make_data(m, impl=impl, **extra)
                (q, v), compile_s, run_s = timed(program(mx, d_init, STEPS), (qpos0, ctrl), args.repeats)
            except Exception as e:  # noqa: BLE001 - report the backend's failure, keep the other's numbers
                print(f"{impl} B={B}: failed: {type(e).__name__}: {e}", flush=True)
                res[impl] = None
                continue
            res[impl] = dict(q=np.asarray(q), v=np.asarray(v), compile_s=compile_s, run_s=run_s)
            print(f"{impl} B={B}: compile {compile_s:.1f} s, run {run_s:.3f} s, {B * STEPS / run_s:,.0f} steps/s", flush=True)
        n = min(args.check, B)
        cq, cv = c_mujoco_states(scene, np.asarray(qpos0[:n], np.float64), np.asarray(ctrl[:n], np.float64))
        h_c = hits(scene, board, cq, cv)
        nb = min(B, args.baseline_batch)
        base_s = bench.c_mujoco_seconds(scene, np.asarray(ctrl[0], np.float64), np.asarray(qpos0[0], np.float64), nb,
                                   args.repeats) * (B / nb)  # fmt: skip
        h = {k: hits(scene, board, r["q"], r["v"]) for k, r in res.items() if r is not None}
        for impl, r in res.items():
            if r is None:
                continue
            row = dict(date=datetime.date.today().isoformat(), commit=git_commit(), device=device.device_kind, impl=impl,
                       batch=B, full_scene_steps=STEPS, compile_s=round(r["compile_s"], 2), run_s=round(r["run_s"], 4),
                       throws_per_s=round(B / r["run_s"], 1), full_scene_steps_per_s=round(B * STEPS / r["run_s"]),
                       c_mujoco_threads=os.cpu_count(), c_mujoco_throws_per_s=round(B / base_s, 1),
                       ratio_vs_c_mujoco=round(base_s / r["run_s"], 2),
                       finite_fraction=float(np.mean(np.all(np.isfinite(h[impl]), axis=1))),
                       hit_vs_c_mujoco_median_mm=round(float(np.nanmedian(np.linalg.norm(h[impl][:n] - h_c, axis=1))) * 1e3, 3),
                       hit_vs_c_mujoco_max_mm=round(float(np.nanmax(np.linalg.norm(h[impl][:n] - h_c, axis=1))) * 1e3, 3))  # fmt: skip
            if impl == "warp" and "jax" in h:
                dj = np.linalg.norm(h["warp"] - h["jax"], axis=1)
                row.update(hit_vs_jax_median_mm=round(float(np.nanmedian(dj)) * 1e3, 3),
                           hit_vs_jax_p99_mm=round(float(np.nanpercentile(dj, 99)) * 1e3, 3))  # fmt: skip
            rows.append(row)
            print(row, flush=True)
    path = pathlib.Path(args.out) / "warp_backend.csv" if args.out else RESULTS
    path.parent.mkdir(parents=True, exist_ok=True)
    append_rows(path, rows)
    print(f"appended {len(rows)} rows to {path}")


if __name__ == "__main__":
    main()
