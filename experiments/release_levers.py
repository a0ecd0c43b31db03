"""Levers on the loaded release: which change makes a fast throw's simulated hit converge in the step?

experiments/timestep_convergence.py finds the default plan's hit not converged at the scene's 1 ms
step, and names the load on the pads while the WSG opens as the cause. This experiment measures
what a user could change about that release, each on the same continuous-time throw (a saved
plan's ThrowParams, its ramps inside the plan's position limit), C MuJoCo float64 on grids of 1,
0.5, 0.25 and 0.125 ms (mjxdart.reference.c_reference), shift of each hit from the 0.125 ms grid's:

* `plan as saved`: the plan itself.
* `rolled grasp`: joint 7 at release turned (about the dart's own axis, which moves neither the
  dart's centre nor its flight direction) so that the grip's load, the specific force the pads
  supply to keep the dart on the gripper's path (a - g, at the release instant), is perpendicular
  to the finger travel: the pads then hold the dart by friction only and open away from it. Of the
  two such angles (pi apart) the one inside joint 7's range.
* `WSG x10`, `WSG x100`: the fingers' opening acceleration 10x and 100x the WSG 50's 5 m/s^2
  (relative; trajectory.WSG_REL_ACCEL), a hypothetical faster gripper, speed cap unchanged.
* `stiffer pads`: the pad pairs' solimp raised from (0.95, 0.99) to (0.99, 0.9999), which cuts the
  soft contacts' creep under tangential load (their regularisation) about 100x.

Also printed: the grip's load at the release instant in the gripper frame (m/s^2; x = finger
travel, y = approach = dart axis), and the last pad contact on each grid. And how smooth the hit
is in the throw: joint 2's release angle moved by SCAN rad, the hit at the scene's 1 ms and at
SCAN_FINE (1/16 ms, within ~3 mm of 1/32 ms on the default plan): a loaded release is a rough
function of the throw in both.

Run: python experiments/release_levers.py [--plan PLAN.json]   (about 2 minutes, 2-core CPU)
Writes experiments/results/release_levers_cpu.json.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import pathlib
import tempfile
import time

import jax

jax.config.update("jax_enable_x64", True)  # the drag rows in float64 like the rest of the C MuJoCo run
import jax.numpy as jnp  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from mjxdart.io import plan_io  # noqa: E402
from mjxdart.physics import kinematics, rollout  # noqa: E402
from mjxdart.physics import scene as scene_mod  # noqa: E402
from mjxdart.planning import trajectory  # noqa: E402
from mjxdart.reference import c_reference  # noqa: E402
from mjxdart.runtime.process import configure_process  # noqa: E402

configure_process()  # the XLA:CPU flag and full matmul precision for this script (mjxdart.runtime.process)

GRIDS = (0.001, 0.0005, 0.00025, 0.000125)  # s
RESULTS = pathlib.Path(__file__).resolve().parent / "results"
DEFAULT_PLAN = RESULTS / "default_plan_cpu.json"
STIFF_SOLIMP = (0.99, 0.9999, 0.001, 0.5, 2.0)
G = np.array([0.0, 0.0, -9.81])  # m/s^2, the scene's gravity
SCAN = (-0.002, -0.001, -0.0005, 0.0, 0.0005, 0.001, 0.002)  # rad added to joint 2's release angle
SCAN_FINE = 6.25e-5  # s


def grip_load(scene, chain, params, cfg: trajectory.TrajectoryConfig, t: float) -> np.ndarray:
    """(3,) m/s^2: a - g of the held dart's centre on the planned path at time t (s), in the gripper
    body frame (x = finger travel, y = approach); second differences on a 0.1 ms grid."""
    h = 1e-4
    fine = trajectory.TrajectoryConfig(kind=cfg.kind, dt=h, steps=int(round((t + 2 * h) / h)) + 1,
                                       t_start=cfg.t_start, position_limit=cfg.position_limit)  # fmt: skip
    q = np.asarray(trajectory.make_plan(params, fine, chain=chain).q, np.float64)
    m, ix = scene.mj_model, scene.index
    d = mujoco.MjData(m)
    k = int(round(t / h))
    pos = []
    for j in (k - 1, k, k + 1):
        d.qpos[ix.arm_qpos] = q[j]
        mujoco.mj_kinematics(m, d)
        R = d.xmat[ix.gripper_body].reshape(3, 3)
        pos.append(d.xpos[ix.gripper_body] + R @ scene_mod.DART_COM_IN_GRIPPER)
    accel = (pos[0] - 2.0 * pos[1] + pos[2]) / h**2
    return R.T @ (accel - G)


def rolled(scene, chain, params, cfg, t_release: float):
    """(params with q_release[6] turned, the turn rad): the grip's load at release perpendicular to the
    finger travel (the load's x component zero), joint 7 inside cfg.position_limit (or its range)."""
    f = grip_load(scene, chain, params, cfg, t_release)
    lim = cfg.position_limit[6] if cfg.position_limit else float(scene.mj_model.jnt_range[6, 1])
    q7 = float(params.q_release[6])
    base = float(np.arctan2(f[0], f[2]))  # turning q7 by delta maps x -> x cos(delta) - z sin(delta)
    turns = [base + k * np.pi for k in (-2, -1, 0, 1)]
    turns = [a for a in turns if abs(q7 + a) < lim - 0.2]
    if not turns:
        raise SystemExit(f"rolled grasp: no turn keeps joint 7 inside +-{lim:.2f} rad from {q7:.2f} rad")
    delta = min(turns, key=abs)
    out = params.replace(q_release=params.q_release.at[6].add(delta))
    residual = grip_load(scene, chain, out, cfg, t_release)
    assert abs(residual[0]) < 1e-2 * np.linalg.norm(residual), residual  # the turn did what it claims
    return out, delta


@contextlib.contextmanager
def wsg_acceleration(factor: float):
    """Temporarily scales the WSG's relative opening acceleration (trajectory.WSG_REL_ACCEL)."""
    saved = trajectory.WSG_REL_ACCEL
    trajectory.WSG_REL_ACCEL = saved * factor
    try:
        yield
    finally:
        trajectory.WSG_REL_ACCEL = saved


def run_case(params, cfg, board, tmp, solimp=None) -> list[dict]:
    """The throw on every grid of GRIDS (c_reference.throw_hits), with each hit's shift from the finest (m)."""
    rows = c_reference.throw_hits(params, cfg, board, GRIDS, tmp, pad_solimp=solimp)
    finest = np.asarray(rows[-1]["hit_board_m"])
    for r in rows:
        r["shift_from_finest_m"] = float(np.linalg.norm(np.asarray(r["hit_board_m"]) - finest))
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--plan", default=str(DEFAULT_PLAN), help="a saved plan.json (default: the kept main-job plan)")
    ap.add_argument("--out", default=str(RESULTS / "release_levers_cpu.json"))
    args = ap.parse_args()
    scene = scene_mod.load_scene()
    chain = kinematics.chain_from_scene(scene)
    params, rcfg, board = rollout.throw_from_plan(plan_io.read_plan(args.plan))
    params = params.replace(q_release=jnp.asarray(params.q_release, jnp.float64),
                            v_release=jnp.asarray(params.v_release, jnp.float64))  # fmt: skip
    cfg = rcfg.trajectory
    plan = trajectory.make_plan(params, cfg, chain=chain)
    t_release, t_open = float(plan.release_time), float(plan.open_time)
    roll_params, delta = rolled(scene, chain, params, cfg, t_release)
    cases = [("plan as saved", params, None, 1.0), (f"rolled grasp ({delta:+.2f} rad on joint 7)", roll_params, None, 1.0),
             ("WSG x10", params, None, 10.0), ("WSG x100", params, None, 100.0), ("stiffer pads", params, STIFF_SOLIMP, 1.0)]  # fmt: skip
    out = {"date": time.strftime("%Y-%m-%d"), "engine": "C MuJoCo float64", "mujoco": mujoco.__version__, "plan": args.plan,
           "release_time": t_release, "open_time": t_open, "cases": []}  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        for label, p, solimp, factor in cases:
            load = grip_load(scene, chain, p, cfg, t_release)
            with wsg_acceleration(factor):
                rows = run_case(p, cfg, board, pathlib.Path(tmp), solimp)
            out["cases"].append({"case": label, "grip_load_release_m_s2": load.tolist(), "grids": rows})
            shifts = ", ".join(f"{r['step_s'] * 1e3:g} ms {r['shift_from_finest_m'] * 1e3:.1f}" for r in rows[:-1])
            contact = ", ".join(f"{r['last_pad_contact_s']:.4f}" for r in rows)
            print(f"{label}: grip load at release {np.round(load, 1)} m/s^2 (gripper frame); 0.125 ms hit "
                  f"{np.round(np.asarray(rows[-1]['hit_board_m']) * 1e3, 1)} mm; shift from it (mm): {shifts}; "
                  f"last pad contact (s): {contact}", flush=True)  # fmt: skip
        out["joint2_scan"] = []
        for off in SCAN:
            p = params.replace(q_release=params.q_release.at[1].add(off))
            for r in c_reference.throw_hits(p, cfg, board, (0.001, SCAN_FINE), pathlib.Path(tmp)):
                out["joint2_scan"].append({"offset_rad": off, **r})
                print(f"joint 2 {off * 1e3:+.1f} mrad, {r['step_s'] * 1e3:g} ms step: hit "
                      f"{np.round(np.asarray(r['hit_board_m']) * 1e3, 1)} mm", flush=True)  # fmt: skip
    path = pathlib.Path(args.out)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
