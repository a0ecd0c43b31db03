"""How much ramp room does Eq. (2) leave? Feasibility with mjxdart's ramp-room rows (torque-limited
accelerations times a margin) over joint-speed limits, release boxes and margins.

Run: python experiments/release_ramp_room.py [--starts 4096] [--out DIR]; writes release_ramp_room.json.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import time

import jax
import jax.numpy as jnp
import numpy as np

from mjxdart.physics import board as board_mod
from mjxdart.physics import flight, kinematics, rollout, scene
from mjxdart.planning import release
from mjxdart.planning.limits import get_limits
from mjxdart.runtime.process import configure_process

configure_process()  # the XLA:CPU flag and full matmul precision for this script (mjxdart.runtime.process)

OPEN_BOX = dict(bb_min=np.array([-0.5, -1.5, 0.3]), bb_max=np.array([1.2, 0.8, 2.0]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--starts", type=int, default=4096)
    ap.add_argument("--out", default=str(pathlib.Path(__file__).resolve().parent / "results"))
    args = ap.parse_args()
    sc = scene.load_scene()
    chain, body = kinematics.chain_from_scene(sc), flight.dart_body_from_scene(sc)
    solver = release.make_solver(chain, body)
    board = jax.tree.map(jnp.asarray, board_mod.default_board())
    target = release.ReleaseTarget(board, jnp.zeros(2))
    paper = release.ReleaseProblem.from_limits(get_limits("paper"))
    rows = []
    for margin in (1.0, 2.0, 4.0):
        a = rollout.torque_limited_acceleration(sc, get_limits("paper"), margin=0.6 * margin)
        for box_name, box in (("paper", {}), ("open", OPEN_BOX)):
            for v in (5.5, 6.5, 8.0):
                prob = jax.tree.map(jnp.asarray, paper.replace(v_max=np.full(7, v), a_max=a, **box))
                z0 = release.starts(jax.random.PRNGKey(0), prob, chain, target, args.starts)
                t = time.perf_counter()
                res = jax.block_until_ready(solver(prob, target, z0))
                i, ok, frac = release.pick_best(res, 1e-5)
                row = dict(margin=0.6 * margin, box=box_name, v_max=v, feasible=bool(ok), fraction=frac,
                           cost=float(res.cost[i]), min_violation=float(res.max_violation[i]),
                           z=np.asarray(res.z[i]).tolist(), wall_s=time.perf_counter() - t)  # fmt: skip
                rows.append(row)
                print(
                    f"a margin {0.6 * margin:.1f} box {box_name:5s} v_max {v:4.1f}: feasible={ok!s:5s} "
                    f"frac={frac:.2%} |v|^2={row['cost']:.1f} minviol={row['min_violation']:.3g}",
                    flush=True,
                )
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "release_ramp_room.json").write_text(json.dumps(dict(device=jax.devices()[0].device_kind, rows=rows)))


if __name__ == "__main__":
    main()
