"""Does the search need the fine grid everywhere, or only around the release?

The default plan lands 1.9 mm from the bull in C MuJoCo float64 on the scene's 1 ms grid and 166 mm
on the converged 1/32 ms grid (README, first finding). If only the release window needed the fine
grid, the search could sub-step just that window. This runs the plan in C MuJoCo float64 with 1 ms
steps outside a window and 1/32 ms steps inside it (each step with its own grid's command row:
the servo feed-forward depends on the step through the implicit damping), for several windows.

Run: python experiments/partial_fine_grid.py [--plan PLAN] [--out experiments/results/partial_fine_grid_cpu.json]
(~1 min on the 2-core CPU).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import tempfile
import time

import jax

jax.config.update("jax_enable_x64", True)  # the commands derived in float64, as mjxdart.reference.c_reference's check

import jax.numpy as jnp  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from mjxdart.io import plan_io  # noqa: E402
from mjxdart.physics import board as board_mod  # noqa: E402
from mjxdart.physics import drag as drag_mod  # noqa: E402
from mjxdart.physics import rollout  # noqa: E402
from mjxdart.reference import c_reference  # noqa: E402
from mjxdart.runtime.process import configure_process  # noqa: E402

configure_process()  # the XLA:CPU flag and full matmul precision for this script (mjxdart.runtime.process)

ROOT = pathlib.Path(__file__).resolve().parent
FINE, COARSE = 1 / 32000, 1e-3


def run_mixed(scene, ctrl_fine, ctrl_coarse, qpos0, board, window, t_max=2.0):
    """Hit (2,) m of a C MuJoCo float64 run with FINE steps while window[0] <= t < window[1] and COARSE
    steps elsewhere (a coarse step starts only on the coarse grid), and the last pad contact, s."""
    m, ix = scene.mj_model, scene.index
    ratio = int(round(COARSE / FINE))
    drag = drag_mod.WeathervaneDrag()
    drag_row = jax.jit(lambda R, v, w: drag_mod.xfrc_applied_world(drag, R, v, w))
    centre, rot = np.asarray(board.centre, np.float64), np.asarray(board.rot, np.float64)
    d = mujoco.MjData(m)
    d.qpos[:] = qpos0
    d.mocap_pos[ix.board_mocap] = centre
    d.mocap_quat[ix.board_mocap] = board_mod.board_quat(board)
    mujoco.mj_forward(m, d)
    va = ix.dart_dof
    side_prev, last_contact, k = float(rot[:, 2] @ (d.site_xpos[ix.tip_site] - centre)), np.nan, 0
    while k * FINE < t_max:
        t = k * FINE
        fine = window[0] <= t + 1e-12 < window[1] or k % ratio != 0
        m.opt.timestep = FINE if fine else COARSE
        d.ctrl[:] = ctrl_fine[min(k, len(ctrl_fine) - 1)] if fine else ctrl_coarse[min(k // ratio, len(ctrl_coarse) - 1)]
        R = d.xmat[ix.dart_body].reshape(3, 3)
        d.xfrc_applied[ix.dart_body] = np.asarray(drag_row(jnp.asarray(R), jnp.asarray(d.qvel[va : va + 3]),
                                                           jnp.asarray(d.qvel[va + 3 : va + 6])))  # fmt: skip
        tip_prev = d.site_xpos[ix.tip_site].copy()
        mujoco.mj_step(m, d)
        if d.ncon:
            last_contact = t
        k += 1 if fine else ratio
        mujoco.mj_kinematics(m, d)
        tip = d.site_xpos[ix.tip_site]
        side = float(rot[:, 2] @ (tip - centre))
        if side_prev > 0.0 >= side:
            p = tip_prev + (tip - tip_prev) * side_prev / (side_prev - side)
            return (rot.T @ (p - centre))[:2], last_contact
        side_prev = side
    return np.full(2, np.nan), last_contact


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--plan", default=str(ROOT / "results" / "default_plan_cpu.json"))
    ap.add_argument("--out", default=str(ROOT / "results" / "partial_fine_grid_cpu.json"))
    args = ap.parse_args(argv)
    d = plan_io.read_plan(args.plan)
    params, cfg, board = rollout.throw_from_plan(d)
    params = params.replace(q_release=jnp.asarray(np.asarray(params.q_release), jnp.float64),
                            v_release=jnp.asarray(np.asarray(params.v_release), jnp.float64))  # fmt: skip
    tc = cfg.trajectory
    tp = d["trajectory"]["params"]
    t_rel, t_open = tp["t_up"], tp["t_up"] - tp["open_lead"]
    with tempfile.TemporaryDirectory() as tmp:
        scene = c_reference.scene_variant(tmp, FINE)
        ctrl_f, qpos0 = c_reference.command_series(scene, params, tc.kind, tc.steps * tc.dt, tc.position_limit)
        ctrl_c, _ = c_reference.command_series(c_reference.scene_variant(tmp, COARSE), params, tc.kind,
                                               tc.steps * tc.dt, tc.position_limit)  # fmt: skip
        windows = {
            "1 ms everywhere": (9.0, 9.0),
            "1/32 ms everywhere": (0.0, 9.0),
            "1/32 ms during the ramp only (to 5 ms before the opening)": (0.0, t_open - 0.005),
            "1/32 ms from 150 ms before the opening on": (t_open - 0.15, 9.0),
            "1/32 ms from 20 ms before the opening on": (t_open - 0.02, 9.0),
            "1/32 ms from the opening on": (t_open, 9.0),
            "1/32 ms from the planned release on": (t_rel, 9.0),
            "1/32 ms from 5 ms before the opening to 20 ms after the planned release": (t_open - 0.005, t_rel + 0.02),
        }
        rows = []
        for name, w in windows.items():
            t0 = time.time()
            hit, last = run_mixed(scene, ctrl_f, ctrl_c, np.array(qpos0), board, w)
            rows.append(dict(window=name, fine_from_s=min(w[0], 9.0), fine_to_s=w[1], hit_board_m=hit.tolist(),
                             error_mm=float(np.linalg.norm(hit)) * 1e3, last_pad_contact_s=last))  # fmt: skip
            print(f"{name:78s} {rows[-1]['error_mm']:7.1f} mm from the bull (last pad contact {last:.4f} s, "
                  f"{time.time() - t0:.0f} s)", flush=True)
    ref = np.asarray(rows[1]["hit_board_m"])  # 1/32 ms everywhere: the converged model
    for r in rows:
        r["from_converged_hit_mm"] = float(np.linalg.norm(np.asarray(r["hit_board_m"]) - ref)) * 1e3
        print(f"{r['window']:78s} {r['from_converged_hit_mm']:7.1f} mm from the 1/32 ms hit")
    out = dict(plan=str(pathlib.Path(args.plan).name), fine_step_s=FINE, coarse_step_s=COARSE,
               opening_command_s=t_open, planned_release_s=t_rel, rows=rows)  # fmt: skip
    pathlib.Path(args.out).write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
