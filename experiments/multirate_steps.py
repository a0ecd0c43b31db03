"""Stepping the ramp-up coarser than the release (issue 48's "different rates where the physics allows"):
does a plan's converged hit hold when the physics step is coarse until shortly before the gripper opens?

Each plan's stored commands (held over their 1 ms control period) run in C MuJoCo float64 at 1 / n_coarse
ms until `margin` ms before the open command, then at 1 / n_fine ms to the board; the hit is compared
with the same commands at 1 / n_fine ms throughout and with the uniform 1/32 ms reference. If the grasp
state at the switch were step-independent, the coarse ramp-up would cost nothing; it is not: the dart
settles in the pads differently at a coarse step, and that moves the hit by millimetres.

Run: python experiments/multirate_steps.py PLAN.json [...]
Writes experiments/results/multirate_steps_cpu.json and prints the table (mm).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import tempfile

import mujoco
import numpy as np

from mjxdart.io import plan_io
from mjxdart.physics import board as board_mod
from mjxdart.reference import c_reference
from mjxdart.runtime.process import configure_process

configure_process()

RESULTS = pathlib.Path(__file__).resolve().parent / "results" / "multirate_steps_cpu.json"


def mixed_hit(scene, ctrl, qpos0, board, drag, period: float, n_coarse: int, n_fine: int, k_switch: int, t_max: float = 2.0):
    """The board hit (2,) m of the command series held over `period`, n_coarse physics steps per period
    before period k_switch and n_fine from it on (opt.timestep changed between periods)."""
    m, ix = scene.mj_model, scene.index
    d = mujoco.MjData(m)
    d.qpos[:] = qpos0
    centre, rot = np.asarray(board.centre), np.asarray(board.rot)
    d.mocap_pos[ix.board_mocap] = centre
    d.mocap_quat[ix.board_mocap] = board_mod.board_quat(board)
    mujoco.mj_forward(m, d)
    va = ix.dart_dof
    side_prev = float(rot[:, 2] @ (d.site_xpos[ix.tip_site] - centre))
    for k in range(int(t_max / period)):
        n = n_coarse if k < k_switch else n_fine
        m.opt.timestep = period / n
        d.ctrl[:] = ctrl[min(k, len(ctrl) - 1)]
        for _ in range(n):
            R = d.xmat[ix.dart_body].reshape(3, 3)
            d.xfrc_applied[ix.dart_body] = c_reference.drag_row_float64(drag, R, d.qvel[va : va + 3], d.qvel[va + 3 : va + 6])
            tip_prev = d.site_xpos[ix.tip_site].copy()
            mujoco.mj_step(m, d)
            mujoco.mj_kinematics(m, d)
            tip = d.site_xpos[ix.tip_site]
            side = float(rot[:, 2] @ (tip - centre))
            if side_prev > 0.0 >= side:
                p = tip_prev + (tip - tip_prev) * side_prev / (side_prev - side)
                return (rot.T @ (p - centre))[:2]
            side_prev = side
    return np.full(2, np.nan)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("plans", nargs="+")
    ap.add_argument("--out", default=str(RESULTS))
    args = ap.parse_args()
    rows = []
    for path in args.plans:
        d = plan_io.read_plan(path)
        ctrl, qpos0, period, board, drag = c_reference.held_inputs(d)
        p = d["trajectory"]["params"]
        k_open = int((p["t_up"] + p["t_coast"] / 2 - p["open_lead"]) / period)
        with tempfile.TemporaryDirectory() as tmp:
            scene = c_reference.scene_variant(tmp, period / 8)
            uniform = {n: mixed_hit(scene, ctrl, qpos0, board, drag, period, n, n, 0) for n in (8, 16, 32)}
            print(f"{path}: open command at {k_open} ms; uniform 1/8, 1/16, 1/32 ms: "
                  + ", ".join(f"{np.linalg.norm(h) * 1e3:.2f}" for h in uniform.values()) + " mm from the bull")  # fmt: skip
            for n_coarse in (1, 2):
                for margin in (5, 20, 50):
                    for n_fine in (8, 16):
                        h = mixed_hit(scene, ctrl, qpos0, board, drag, period, n_coarse, n_fine, k_open - margin)
                        row = {"plan": str(path), "n_coarse": n_coarse, "switch_ms_before_open": margin, "n_fine": n_fine,
                               "hit_board_m": h.tolist(), "error_mm": float(np.linalg.norm(h) * 1e3),
                               "shift_from_uniform_fine_mm": float(np.linalg.norm(h - uniform[n_fine]) * 1e3),
                               "shift_from_reference_mm": float(np.linalg.norm(h - uniform[32]) * 1e3),
                               "coarse_share_of_steps": round((k_open - margin) / (k_open - margin + (len(ctrl) - k_open + margin) * n_fine / n_coarse), 3)}  # fmt: skip
                        rows.append(row)
                        print(f"  1/{n_coarse} ms until {margin} ms before the open, then 1/{n_fine} ms: "
                              f"{row['error_mm']:.2f} mm; {row['shift_from_uniform_fine_mm']:.2f} mm from uniform 1/{n_fine} ms, "
                              f"{row['shift_from_reference_mm']:.2f} mm from 1/32 ms")  # fmt: skip
    pathlib.Path(args.out).write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
