"""The converged-physics check of saved plans, and their model sensitivity (C MuJoCo float64).

For each plan file: its stored command series, each row held over its 1 ms control period, replayed
at physics steps of 1 ms / n for n in --substeps (mjxdart.reference.c_reference.held_hits); then, at the
reference step (1/16 ms), the same replay with the pad contact's solref time constant 2 -> 4 ms, the
pad friction x0.8 and x1.2, and the elliptic friction cone (the issue's sensitivity table), each
variant also at 2x and 4x the reference's substeps: its shift is meaningful only where the variant
itself has converged.

Run: python experiments/converged_check.py PLAN.json [PLAN2.json ...] [--substeps 1,2,4,8,16,32,64]
Writes experiments/results/converged_check_cpu.json and prints a table (mm from the bull).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import tempfile
import time

import numpy as np

from mjxdart.io import plan_io
from mjxdart.reference import c_reference
from mjxdart.runtime.process import configure_process

configure_process()  # the XLA:CPU flag and full matmul precision for this script (mjxdart.runtime.process)

VARIANT_REFINEMENT = (1, 2, 4)  # each variant also at 2x and 4x the reference's substeps: a variant model may
#   need a finer step than the scene's (the elliptic cone on this grasp: docs/sharp-bits.md)
RESULTS = pathlib.Path(__file__).resolve().parent / "results" / "converged_check_cpu.json"
VARIANTS = {
    "pads 4 ms": dict(pad_time_constant=0.004),
    "friction x0.8": dict(friction_scale=0.8),
    "friction x1.2": dict(friction_scale=1.2),
    "elliptic cone": dict(cone="elliptic"),
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("plans", nargs="+")
    ap.add_argument("--substeps", default="1,2,4,8,16,32,64")
    ap.add_argument("--reference", type=int, default=16)
    ap.add_argument("--out", default=str(RESULTS))
    args = ap.parse_args()
    subs = [int(x) for x in args.substeps.split(",")]
    out = []
    with tempfile.TemporaryDirectory() as tmp:
        for path in args.plans:
            d = plan_io.read_plan(path)
            t = time.perf_counter()
            rows = c_reference.held_hits(d, subs, tmp)
            ref = np.asarray(next(r for r in rows if r["substeps"] == args.reference)["hit_board_m"])
            sens = {}
            for name, v in VARIANTS.items():  # each model at the reference step and finer: is the variant itself converged?
                steps = [args.reference * f for f in VARIANT_REFINEMENT]
                vr = c_reference.held_hits(d, steps, tmp, **v)
                hits = [np.asarray(r["hit_board_m"]) for r in vr]
                sens[name] = {"hit_board_m": vr[0]["hit_board_m"], "shift_m": float(np.linalg.norm(hits[0] - ref)),
                              "finer": [{"substeps": r["substeps"], "hit_board_m": r["hit_board_m"],
                                         "shift_m": float(np.linalg.norm(h - ref))} for r, h in zip(vr[1:], hits[1:], strict=True)],
                              "halving_shift_m": float(np.linalg.norm(hits[1] - hits[0]))}  # fmt: skip
            rec = d.get("simulated", {}).get("hit_board")
            out.append({"plan": str(path), "recorded_hit_board_m": rec, "held": rows, "reference_substeps": args.reference,
                        "sensitivity": sens, "wall_s": round(time.perf_counter() - t, 1)})
            print(f"{path}: recorded {None if rec is None else np.round(np.asarray(rec) * 1e3, 1).tolist()} mm")
            prev = None
            for r in rows:
                h = np.asarray(r["hit_board_m"])
                step = "" if prev is None else f", {np.linalg.norm(h - prev) * 1e3:.1f} mm from the step before"
                print(f"  1/{r['substeps']:<3} ms: hit {np.round(h * 1e3, 1).tolist()} mm, {r['error_m'] * 1e3:.1f} mm from the bull{step}")
                prev = h
            for name, s in sens.items():
                finer = ", ".join(f"1/{f['substeps']}: {f['shift_m'] * 1e3:.1f}" for f in s["finer"])
                print(f"  at 1/{args.reference} ms, {name}: the hit moves {s['shift_m'] * 1e3:.1f} mm (the variant at {finer} mm; "
                      f"its own halving {s['halving_shift_m'] * 1e3:.1f} mm)")
    pathlib.Path(args.out).write_text(json.dumps(out, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
