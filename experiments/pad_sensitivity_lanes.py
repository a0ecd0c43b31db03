"""Does the search's choice of lane decide how much a throw depends on the pads' stiffness?

Runs search.solve_throw on one board (256 starts, 8 candidates, the defaults otherwise) and, for every
lane the converged-physics check may pick (clean and within the acceptance error), runs the check
(C float64, commands held 1 ms) and the same commands with the pad contact's solref time constant
2 -> 4 ms at 1/32 ms: the shift from the lane's converged hit. If the shifts differ much between
lanes, the lane pick could prefer the insensitive one; if not, the sensitivity is the board's.

Run: python experiments/pad_sensitivity_lanes.py X,Y,Z    (~6 min on the 2-core CPU, compiles included)
Writes experiments/results/pad_sensitivity_lanes_cpu.json.
"""

from __future__ import annotations

import json
import pathlib
import sys
import tempfile

import jax
import numpy as np

from mjxdart.optim import search
from mjxdart.physics import board as board_mod
from mjxdart.planning.limits import get_limits
from mjxdart.reference import c_reference, convergence
from mjxdart.runtime.process import configure_process

configure_process()

RESULTS = pathlib.Path(__file__).resolve().parent / "results" / "pad_sensitivity_lanes_cpu.json"


def main() -> None:
    centre = tuple(float(x) for x in sys.argv[1].split(","))
    captured = []
    pick = search._converged_lane

    def capture(c, params_k, results, order, j, stats, progress):  # every lane the check may pick, then the pick
        for i in [int(x) for x in order]:
            captured.append((i, float(results.error[i]), search.lane_plan_dict(c, search._lane(params_k, i), np.asarray(results.hit_board[i]))))
        return pick(c, params_k, results, order, j, stats, progress)

    search._converged_lane = capture
    opts = search.SearchOptions(n_starts=256, candidates=8)
    _, _, stats = search.solve_throw(jax.random.PRNGKey(0), board_mod.board_at(centre), get_limits("paper"), opts)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for i, err, d in captured:
            check = convergence.check_plan(d)
            soft = c_reference.held_hits(d, [32], tmp, pad_time_constant=0.004)[0]
            shift = float(np.linalg.norm(np.asarray(soft["hit_board_m"]) - np.asarray(check["converged_hit_board_m"])))
            rows.append({"board": centre, "lane": i, "picked": i == stats["converged_pick"]["lane"], "mjx_mm": err * 1e3,
                         "converged": check["converged"], "converged_mm": check["converged_error_m"] * 1e3,
                         "halving_mm": check["halving_shift_m"] * 1e3, "pads_4ms_shift_mm": shift * 1e3})  # fmt: skip
            print(json.dumps(rows[-1]), flush=True)
    RESULTS.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
