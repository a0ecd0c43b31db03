"""Per-board table and figure of a sweep's converged-physics check: each board's hit at every physics
step the check ran (C MuJoCo float64, the plan's stored commands held over its control period).

    python experiments/converged_sweep_report.py SWEEP_OUT [--json J] [--figure F]

Reads SWEEP_OUT/sweep.json and SWEEP_OUT/boards/NNNN/plan.json (the `simulated.convergence` record
that `mjxdart sweep` writes), prints a markdown table (board, recorded hit, the hit at each step, the
halving shift, the verdict), and writes the same numbers as JSON and a figure of the distance from
the bull against the physics step, one line per board.
"""

from __future__ import annotations

import argparse
import json
import pathlib

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parent
DEFAULT_JSON = ROOT / "results" / "converged_sweep_cpu" / "steps.json"
DEFAULT_FIGURE = ROOT / "figures" / "converged_sweep_steps.png"


def _mm(metres) -> float | None:
    """metres as mm (3 decimals); None for a missing or non-finite value (a miss)."""
    if metres is None or not np.isfinite(float(metres)):
        return None
    return round(1e3 * float(metres), 3)


def _cell(mm: float | None) -> str:
    return "miss" if mm is None else f"{mm:.2f}"


def board_rows(out: pathlib.Path) -> list[dict]:
    """One dict per board that has a checked plan: centre (3,) m, recorded error mm, {substeps: error
    mm} of the check, halving shift mm, converged flag."""
    centres = json.loads((out / "sweep.json").read_text())["centres"]
    rows = []
    for i, centre in enumerate(centres):
        path = out / "boards" / f"{i:04d}" / "plan.json"
        if not path.exists():
            continue
        d = json.loads(path.read_text())
        c = d.get("simulated", {}).get("convergence")
        if c is None:
            continue
        recorded = d["simulated"].get("error")  # m, the search's MJX hit
        rows.append({
            "index": i,
            "centre_m": [round(float(x), 3) for x in centre],
            "recorded_mm": _mm(recorded),
            "steps_mm": {int(h["substeps"]): _mm(h["error_m"]) for h in c["hits"]},  # None: no board crossing
            "halving_shift_mm": _mm(c["halving_shift_m"]),
            "converged": bool(c["converged"]),
            "control_period_s": float(c["control_period_s"]),
        })  # fmt: skip
    return rows


def markdown(rows: list[dict]) -> str:
    steps = sorted({s for r in rows for s in r["steps_mm"]})
    head = "| board (m) | recorded | " + " | ".join(f"1/{s} ms" for s in steps) + " | halving | verdict |"
    lines = [head, "|" + "---|" * (len(steps) + 4)]
    for r in rows:
        cells = " | ".join(_cell(r["steps_mm"].get(s)) for s in steps)
        verdict = "converged" if r["converged"] else "UNCONVERGED"
        lines.append(f"| ({', '.join(f'{x:g}' for x in r['centre_m'])}) | {_cell(r['recorded_mm'])} | {cells} | "
                     f"{_cell(r['halving_shift_mm'])} | {verdict} |")  # fmt: skip
    return "\n".join(lines)


def figure(rows: list[dict], path: pathlib.Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for r in rows:
        steps = [s for s in sorted(r["steps_mm"]) if r["steps_mm"][s] is not None]
        dt_ms = [1e3 * r["control_period_s"] / s for s in steps]
        ax.plot(dt_ms, [r["steps_mm"][s] for s in steps], "o-", lw=0.8, ms=3, alpha=0.7,
                color="tab:blue" if r["converged"] else "tab:red")  # fmt: skip
    ax.set_xscale("log")
    steps = sorted({s for r in rows for s in r["steps_mm"]})
    ax.set_xticks([1e3 * rows[0]["control_period_s"] / s for s in steps], [f"1/{s}" for s in steps])
    ax.minorticks_off()
    ax.invert_xaxis()
    ax.axhline(6.35, color="k", lw=0.6, ls="--")
    ax.text(ax.get_xlim()[0], 6.35, " inner bull", va="bottom", fontsize=8)
    ax.set_xlabel("physics step, ms (commands held 1 ms)")
    ax.set_ylabel("distance from the bull, mm (C MuJoCo float64)")
    ax.set_title(f"{len(rows)} boards: the converged check at each step", fontsize=10)
    ax.set_ylim(bottom=0)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=pathlib.Path, help="the sweep's output directory")
    ap.add_argument("--json", type=pathlib.Path, default=DEFAULT_JSON)
    ap.add_argument("--figure", type=pathlib.Path, default=DEFAULT_FIGURE)
    args = ap.parse_args()
    rows = board_rows(args.out)
    if not rows:
        raise SystemExit(f"{args.out}: no board with a converged check (sweep.json and boards/*/plan.json)")
    print(markdown(rows))
    finest = [r["steps_mm"][max(r["steps_mm"])] for r in rows]
    conv = np.array([np.inf if v is None else v for v in finest])
    print(f"\n{sum(r['converged'] for r in rows)} of {len(rows)} converged; finest step: median {np.median(conv):.2f} mm, "
          f"max {conv.max():.2f} mm")  # fmt: skip
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(rows, indent=1))
    figure(rows, args.figure)


if __name__ == "__main__":
    main()
