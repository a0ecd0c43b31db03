"""The handoff's pad clearance and the watch's step (issue 48's "stepping the arm and the dart at
different rates where the physics allows"): how far does a plan's MJX hit move when the dart-only
flight takes over at a smaller pad clearance, and the full scene after the handoff steps once per
control period?

Each plan is re-simulated in MJX as its search ran it (`rollout.simulate_plan`: its parameters, grid,
horizon, physics step and drag, at its search width), with each (clearance, watch) setting of
--settings. Per plan and setting: the handoff time, the full-scene control periods, the flags, the
hit's distance from the first setting's hit and from the plan's converged hit (C MuJoCo float64 at
the check's reference step, stored in the plan by `mjxdart sweep` / `mjxdart throw`).

Run: python experiments/handoff_clearance.py SWEEP_OUT_OR_PLAN.json [...] [--settings 10/fine 2/1]
     (CLEAR_MM/WATCH pairs; WATCH 'fine' steps the watch at the physics step)
Writes experiments/results/handoff_clearance_cpu.json and prints one line per plan (mm, ms).
"""

from __future__ import annotations

import argparse
import json
import pathlib

import numpy as np

from mjxdart.io import plan_io
from mjxdart.physics import rollout
from mjxdart.runtime.process import configure_process

configure_process()

import jax  # noqa: E402  (after the XLA flags)

RESULTS = pathlib.Path(__file__).resolve().parent / "results" / "handoff_clearance_cpu.json"
FLAGS = ("contact_after_release", "torque_saturated", "saturated_before_release", "not_released", "diverged")


def _plans(paths: list[str]) -> list[pathlib.Path]:
    out = []
    for p in map(pathlib.Path, paths):
        out += sorted(p.glob("boards/*/plan.json")) if p.is_dir() else [p]
    return out


def _setting(text: str) -> tuple[float, int | None]:
    clear_mm, watch = text.split("/")
    return float(clear_mm) * 1e-3, None if watch == "fine" else int(watch)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("plans", nargs="+", help="plan.json files or sweep output folders (their boards/*/plan.json)")
    ap.add_argument("--settings", nargs="+", default=["10/fine", "2/1"], help="CLEAR_MM/WATCH pairs (default 10/fine 2/1)")
    ap.add_argument("--out", default=str(RESULTS))
    args = ap.parse_args()
    try:
        settings = [_setting(s) for s in args.settings]
    except ValueError:
        ap.error(f"--settings: {args.settings}, allowed CLEAR_MM/WATCH pairs (WATCH an integer or 'fine')")
    plans = _plans(args.plans)
    if not plans:
        ap.error(f"no plan.json in {args.plans}")
    rows = []
    for path in plans:
        d = plan_io.read_plan(path)
        converged = np.asarray(d["simulated"].get("convergence", {}).get("converged_hit_board_m", [np.nan] * 2), float)
        row = {"plan": str(path), "board": d["board"]["centre"], "physics_step_s": d["simulated"].get("physics_step"),
               "settings": []}  # fmt: skip
        for clear, watch in settings:
            r = rollout.simulate_plan(d, clear_distance=clear, watch_substeps=watch)
            hit = np.asarray(jax.device_get(r.hit_board), float)
            row["settings"].append({
                "clear_distance_m": clear, "watch_substeps": watch, "hit_board_m": hit.tolist(),
                "handoff_time_s": float(r.handoff_time), "scene_steps": int(r.scene_steps),
                "flags": [f for f in FLAGS if bool(getattr(r, f))],
                "to_converged_mm": round(float(np.linalg.norm(hit - converged)) * 1e3, 3),
            })  # fmt: skip
        first = np.asarray(row["settings"][0]["hit_board_m"])
        for s in row["settings"]:
            s["shift_from_first_mm"] = round(float(np.linalg.norm(np.asarray(s["hit_board_m"]) - first)) * 1e3, 3)
        rows.append(row)
        print(f"{path}: " + " | ".join(
            f"{s['clear_distance_m'] * 1e3:g} mm / {s['watch_substeps'] or 'fine'}: handoff {s['handoff_time_s'] * 1e3:.0f} ms, "
            f"{s['scene_steps']} periods, shift {s['shift_from_first_mm']:.3f}, to converged {s['to_converged_mm']:.2f} {s['flags']}"
            for s in row["settings"]), flush=True)  # fmt: skip
    shifts = np.array([[s["shift_from_first_mm"] for s in r["settings"]] for r in rows])
    gaps = np.array([[s["to_converged_mm"] for s in r["settings"]] for r in rows])
    summary = {"plans": len(rows), "settings": args.settings,
               "shift_mm_min_max": [[float(a), float(b)] for a, b in zip(shifts.min(0), shifts.max(0), strict=True)],
               "to_converged_mm_median": [float(x) for x in np.median(gaps, 0)],
               "flags_changed": sum(len({tuple(s["flags"]) for s in r["settings"]}) > 1 for r in rows)}  # fmt: skip
    print(json.dumps(summary))
    pathlib.Path(args.out).write_text(json.dumps({"summary": summary, "rows": rows}, indent=1) + "\n")


if __name__ == "__main__":
    main()
