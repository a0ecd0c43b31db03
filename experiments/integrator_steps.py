"""Another integrator at a coarser step (issue 48's "the full-scene step made cheaper"): does the throw's
hit converge at a larger physics step with MuJoCo's RK4 or Euler than with implicitfast? (The scene
integrated with implicitfast when this was written; it integrates with Euler since 2026-12-25.)

Each plan's stored commands, held over their control period, run in C MuJoCo float64 with each
integrator at control period / n for every n of --substeps; each hit is compared with the converged
reference (Euler at control period / --reference; the converged check itself replays the scene's
own integrator, at 1/32 ms) and
with the same integrator at half the step. A cheaper converged throw needs an integrator whose hit
holds within 1 mm of the reference at a step so much larger that it pays for its evaluations per
step (RK4 evaluates the dynamics 4 times a step; implicitfast once, plus a factorisation).

Run: python experiments/integrator_steps.py PLAN.json [...] [--substeps 1,2,4,8,16] [--reference 64]
Writes experiments/results/integrator_steps_cpu.json and prints the table (mm).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import tempfile
import time

import numpy as np

from mjxdart.io import plan_io
from mjxdart.physics import scene as scene_mod
from mjxdart.reference import c_reference
from mjxdart.runtime.process import configure_process

configure_process()

RESULTS = pathlib.Path(__file__).resolve().parent / "results" / "integrator_steps_cpu.json"
INTEGRATORS = scene_mod.INTEGRATORS


def _hit(tmp: str, period: float, n: int, integrator: str, ctrl, qpos0, board, drag) -> tuple[np.ndarray, float, float]:
    """(hit (2,) m or NaN, last pad contact s, wall s) of one held replay with `integrator` at period / n."""
    scene = c_reference.scene_variant(tmp, period / n)
    scene.mj_model.opt.integrator = INTEGRATORS[integrator]
    t = time.perf_counter()
    hit, _, last_contact = c_reference.c_mujoco_hit(scene, ctrl, qpos0, board, drag, hold=n)
    return np.asarray(hit, np.float64), float(last_contact), time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("plans", nargs="+")
    ap.add_argument("--substeps", default="1,2,4,8,16", help="physics steps per control period (comma-separated)")
    ap.add_argument("--reference", type=int, default=64, help="the Euler reference's substeps (default 64)")
    ap.add_argument("--integrators", default="euler,rk4,implicitfast")
    ap.add_argument("--out", default=str(RESULTS))
    args = ap.parse_args()
    subs = sorted(int(x) for x in args.substeps.split(","))
    names = args.integrators.split(",")
    for name in names:
        if name not in INTEGRATORS:
            ap.error(f"--integrators: {name!r}, allowed {', '.join(INTEGRATORS)}")
    rows = []
    for path in args.plans:
        d = plan_io.read_plan(path)
        ctrl, qpos0, period, board, drag = c_reference.held_inputs(d)
        with tempfile.TemporaryDirectory() as tmp:
            ref, _, _ = _hit(tmp, period, args.reference, "euler", ctrl, qpos0, board, drag)
            print(f"{path}: Euler at 1/{args.reference} of the {period * 1e3:g} ms period: "
                  f"{np.linalg.norm(ref) * 1e3:.2f} mm from the bull (the reference)")  # fmt: skip
            for name in names:
                prev = None
                for n in subs:
                    hit, contact, wall = _hit(tmp, period, n, name, ctrl, qpos0, board, drag)
                    row = {"plan": str(path), "integrator": name, "substeps": n, "step_s": period / n,
                           "hit_board_m": hit.tolist(), "error_mm": float(np.linalg.norm(hit) * 1e3),
                           "from_reference_mm": float(np.linalg.norm(hit - ref) * 1e3),
                           "last_pad_contact_s": contact, "replay_s": round(wall, 2),
                           "coarser_step_shift_mm": None if prev is None else float(np.linalg.norm(hit - prev) * 1e3)}  # fmt: skip
                    rows.append(row)
                    prev = hit
                    shift = "" if row["coarser_step_shift_mm"] is None else f", {row['coarser_step_shift_mm']:.2f} mm from twice the step"
                    print(f"  {name:12s} 1/{n:<3d}: {row['error_mm']:8.2f} mm from the bull, "
                          f"{row['from_reference_mm']:8.2f} mm from the reference{shift} ({wall:.1f} s)")  # fmt: skip
    pathlib.Path(args.out).write_text(json.dumps(rows, indent=1, allow_nan=True))


if __name__ == "__main__":
    main()
