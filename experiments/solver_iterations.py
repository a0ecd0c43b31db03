"""Fewer Newton iterations at the converged step (issue 48's "the constraint machinery made cheaper"):
how far does each plan's hit move when the contact solver's iteration caps are lowered?

Each plan's stored commands (held over their 1 ms control period) run in C MuJoCo float64 at 1/8 ms with
the scene's solver options and with lowered `opt.iterations` / `opt.ls_iterations`; the hit is compared
with the scene's own caps at the same step, and the Newton iterations each constrained step took at the
scene's caps are counted (a batched solve pays the most any lane needs). A cap the hit does not notice would be a cheaper step for
free; the pads' solve needs more than one or two iterations at this step.

Run: python experiments/solver_iterations.py PLAN.json [...]
Writes experiments/results/solver_iterations_cpu.json and prints the table (mm).
"""

from __future__ import annotations

import argparse
import functools
import json
import pathlib
import tempfile

import numpy as np

from mjxdart.io import plan_io
from mjxdart.reference import c_reference
from mjxdart.runtime.process import configure_process

configure_process()

RESULTS = pathlib.Path(__file__).resolve().parent / "results" / "solver_iterations_cpu.json"
CAPS = ((10, None), (5, None), (3, None), (2, None), (1, None), (10, 1))  # (iterations, ls_iterations or scene's)


def _count_newton_iterations(into: list, d) -> None:
    """Append d's Newton iteration count of its last step to `into` if that step had constraint rows."""
    if d.nefc:
        into.append(int(d.solver_niter[0]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("plans", nargs="+")
    ap.add_argument("--substeps", type=int, default=8, help="physics steps per control period (default 8)")
    ap.add_argument("--out", default=str(RESULTS))
    args = ap.parse_args()
    rows = []
    for path in args.plans:
        d = plan_io.read_plan(path)
        ctrl, qpos0, period, board, drag = c_reference.held_inputs(d)
        with tempfile.TemporaryDirectory() as tmp:
            scene = c_reference.scene_variant(tmp, period / args.substeps)
            opt = scene.mj_model.opt
            own = (int(opt.iterations), int(opt.ls_iterations))
            niter = []  # Newton iterations of every step that had constraint rows
            base = c_reference.c_mujoco_hit(scene, ctrl, qpos0, board, drag, hold=args.substeps,
                                            on_step=functools.partial(_count_newton_iterations, niter))[0]  # fmt: skip
            counts = np.bincount(niter, minlength=own[0] + 1)
            print(f"{path}: scene's caps {own[0]} / {own[1]} (iterations / line search), 1/{args.substeps} ms: "
                  f"{np.linalg.norm(base) * 1e3:.2f} mm from the bull; Newton iterations over the {len(niter)} "
                  "constrained steps: " + ", ".join(f"{n}: {c}" for n, c in enumerate(counts) if c))  # fmt: skip
            rows.append({"plan": str(path), "substeps": args.substeps, "iterations": own[0], "ls_iterations": own[1],
                         "constrained_steps": len(niter), "newton_iterations_histogram": counts.tolist()})  # fmt: skip
            for iters, ls in CAPS:
                opt.iterations, opt.ls_iterations = iters, ls if ls is not None else own[1]
                hit = c_reference.c_mujoco_hit(scene, ctrl, qpos0, board, drag, hold=args.substeps)[0]
                row = {"plan": str(path), "substeps": args.substeps, "iterations": int(opt.iterations),
                       "ls_iterations": int(opt.ls_iterations), "hit_board_m": hit.tolist(),
                       "error_mm": float(np.linalg.norm(hit) * 1e3),
                       "shift_from_scene_caps_mm": float(np.linalg.norm(hit - base) * 1e3)}  # fmt: skip
                rows.append(row)
                print(f"  iterations {row['iterations']:2d}, line search {row['ls_iterations']:2d}: "
                      f"{row['error_mm']:.2f} mm from the bull, moved {row['shift_from_scene_caps_mm']:.3f} mm")  # fmt: skip
            opt.iterations, opt.ls_iterations = own
    pathlib.Path(args.out).write_text(json.dumps(rows, indent=1, allow_nan=True))


if __name__ == "__main__":
    main()
