"""The grip force against the pads' stiffness: does a lighter grasp make the release less dependent on
the pad contact model?

The pads push the dart for the 22-28 ms the WSG 50 fingers take to open, and twice as soft pads
(solref 2 -> 4 ms) move the converged hit a median 6.9 mm over the 24-board sweep
(docs/converged-physics.md). The scene grips with 80 N per finger (Drake's effort limit; the WSG 50
takes 5-80 N). A softer pad sinks further under the same force, so the grip force sets how deep the
pads are when they start to open. Here each plan's stored commands, held over their control period,
run in C MuJoCo float64 at control period / --substeps with the finger servos' force limit at each
--grips value (both fingers, N) and each pad time constant of --pads; the table gives each hit's
miss, its shift from the scene's grip, and the soft-pad shift at that grip. The plans were searched
with the 80 N grip: a lighter grip moves their nominal hit, which a search with that grip would
close; the soft-pad shift is what a search could not close.

Run: python experiments/grip_force.py PLAN.json [...] [--grips 80,40,20,10] [--pads 0.002,0.004] [--substeps 16]
Writes experiments/results/grip_force_cpu.json and prints the table (mm).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import tempfile

import numpy as np

from mjxdart.io import plan_io
from mjxdart.reference import c_reference
from mjxdart.runtime.process import configure_process

configure_process()

RESULTS = pathlib.Path(__file__).resolve().parent / "results" / "grip_force_cpu.json"


def _replay(tmp: str, period: float, n: int, pad_tc: float, grip_n: float, ctrl, qpos0, board, drag):
    """(hit (2,) m or NaN, last pad contact s) with the finger servos clamped at +-grip_n N."""
    scene = c_reference.scene_variant(tmp, period / n, pad_time_constant=pad_tc)
    scene.mj_model.actuator_forcerange[scene.index.finger_actuators] = [-grip_n, grip_n]
    hit, _, last_contact = c_reference.c_mujoco_hit(scene, ctrl, qpos0, board, drag, hold=n)
    return np.asarray(hit, np.float64), float(last_contact)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("plans", nargs="+")
    ap.add_argument("--grips", default="80,40,20,10", help="finger force limits, N (comma-separated; 80: the scene's)")
    ap.add_argument("--pads", default="0.002,0.004", help="pad solref time constants, s (the first: the scene's)")
    ap.add_argument("--substeps", type=int, default=16, help="physics steps per control period (default 16)")
    ap.add_argument("--out", default=str(RESULTS))
    args = ap.parse_args()
    grips = [float(g) for g in args.grips.split(",")]
    pads = [float(p) for p in args.pads.split(",")]
    if any(not 0.0 < g <= 200.0 for g in grips):
        ap.error(f"--grips: {args.grips!r}, allowed forces 0 < F <= 200 N")
    if any(not 0.0 < p <= 1.0 for p in pads):
        ap.error(f"--pads: {args.pads!r}, allowed time constants 0 < t <= 1 s")
    rows = []
    for path in args.plans:
        d = plan_io.read_plan(path)
        ctrl, qpos0, period, board, drag = c_reference.held_inputs(d)
        print(f"{path} at 1/{args.substeps} of the {period * 1e3:g} ms period (mm from the bull)")
        with tempfile.TemporaryDirectory() as tmp:
            base = None
            for g in grips:
                hits = {p: _replay(tmp, period, args.substeps, p, g, ctrl, qpos0, board, drag) for p in pads}
                nominal = hits[pads[0]][0]
                base = nominal if base is None else base
                row = {"plan": str(path), "grip_n": g, "substeps": args.substeps,
                       "hits": {str(p): {"hit_board_m": h.tolist(), "error_mm": float(np.linalg.norm(h) * 1e3),
                                         "last_pad_contact_s": c} for p, (h, c) in hits.items()},
                       "shift_from_first_grip_mm": float(np.linalg.norm(nominal - base) * 1e3),
                       "pad_shift_mm": {str(p): float(np.linalg.norm(hits[p][0] - nominal) * 1e3) for p in pads[1:]}}  # fmt: skip
                rows.append(row)
                soft = ", ".join(f"{p * 1e3:g} ms pads move it {s:.2f}" for p, s in zip(pads[1:], row["pad_shift_mm"].values(), strict=True))
                print(f"  grip {g:5.1f} N: {row['hits'][str(pads[0])]['error_mm']:8.2f}, "
                      f"{row['shift_from_first_grip_mm']:8.2f} from grip {grips[0]:g} N; {soft}")  # fmt: skip
    pathlib.Path(args.out).write_text(json.dumps(rows, indent=1, allow_nan=True))


if __name__ == "__main__":
    main()
