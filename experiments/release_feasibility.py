"""Feasibility of the seed paper's Eq. (2) and the smallest relaxation that makes it feasible.

For the default board: the paper problem at 5 rad/s over many starts (smallest violation), then a
bisection on the joint-speed limit, a sweep of omega_max at 5 rad/s, and a growth of the release box;
under the `iiwa14` datasheet limits: is the default board reachable, and the farthest reachable board
distance at the default height. One compiled solver serves every variant (the problem is a pytree).

Run: python experiments/release_feasibility.py [--starts 4096] [--out DIR]; writes release_feasibility.json.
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--starts", type=int, default=4096)
    ap.add_argument("--out", default=str(pathlib.Path(__file__).resolve().parent / "results"))
    args = ap.parse_args()
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    sc = scene.load_scene()
    chain, body = kinematics.chain_from_scene(sc), flight.dart_body_from_scene(sc)
    solver = release.make_solver(chain, body)
    key = jax.random.PRNGKey(0)
    rows = []

    def solve(label, problem, board):
        problem = jax.tree.map(jnp.asarray, problem)
        target = release.ReleaseTarget(jax.tree.map(jnp.asarray, board), jnp.zeros(2))
        z0 = release.starts(key, problem, chain, target, args.starts)
        t = time.perf_counter()
        res = jax.block_until_ready(solver(problem, target, z0))
        wall = time.perf_counter() - t
        i, ok, frac = release.pick_best(res, 1e-5)
        row = dict(
            label=label,
            feasible=bool(ok),
            feasible_fraction=frac,
            best_cost=float(res.cost[i]),
            smallest_violation=float(res.max_violation[i]),
            max_joint_speed=float(np.max(np.abs(res.z[i, 7:]))),
            violations={k: float(v[i]) for k, v in res.violations.items()},
            wall_s=wall,
            z=np.asarray(res.z[i]).tolist(),
        )
        rows.append(row)
        print(
            f"{label:48s} feasible={ok!s:5s} frac={frac:6.2%} |v|^2={row['best_cost']:8.3f} "
            f"max|v|={row['max_joint_speed']:.3f} minviol={row['smallest_violation']:.3g} ({wall:.1f} s)",
            flush=True,
        )
        return ok

    paper = release.ReleaseProblem.from_limits(get_limits("paper_strict"))
    board = board_mod.default_board()
    solve("paper, 5 rad/s (compile included)", paper, board)
    solve("paper, 5 rad/s", paper, board)
    lo, hi = 5.0, 8.0
    for _ in range(4):
        mid = 0.5 * (lo + hi)
        if solve(f"paper, v_max {mid:.3f} rad/s", paper.replace(v_max=np.full(7, mid)), board):
            hi = mid
        else:
            lo = mid
    for om in (1.0, 2.0, 4.0):
        solve(f"paper 5 rad/s, omega_max {om}", paper.replace(omega_max=om), board)
    for grow in (0.1, 0.25, 0.5):
        solve(
            f"paper 5 rad/s, box grown {grow} m",
            paper.replace(bb_min=np.array(release.PAPER_BB_MIN) - grow, bb_max=np.array(release.PAPER_BB_MAX) + grow),
            board,
        )
    open_box = dict(bb_min=np.array([-0.5, -1.5, 0.3]), bb_max=np.array([1.2, 0.8, 2.0]))
    a_paper = rollout.torque_limited_acceleration(sc, get_limits("paper"))
    for v in (5.0, 6.0, 8.0):
        solve(
            f"paper box, ramp room (torque-limited a), v_max {v}",
            paper.replace(v_max=np.full(7, v), a_max=a_paper),
            board,
        )
        solve(f"open box, ramp room, v_max {v}", paper.replace(v_max=np.full(7, v), a_max=a_paper, **open_box), board)
    iiwa = release.ReleaseProblem.from_limits(get_limits("iiwa14"), **open_box)
    solve("iiwa14 limits, open box, default board", iiwa, board)
    for x in (0.8, 1.0, 1.25, 1.5, 2.0):
        solve(f"iiwa14 limits, open box, board at x={x} m", iiwa, board_mod.facing_robot([x, -0.3, 1.5]))
    result = dict(device=jax.devices()[0].device_kind, starts=args.starts, v_max_feasible_bracket=[lo, hi], rows=rows)
    (out / "release_feasibility.json").write_text(json.dumps(result, indent=1))
    print(f"smallest feasible speed limit in [{lo:.3f}, {hi:.3f}] rad/s; written {out / 'release_feasibility.json'}")


if __name__ == "__main__":
    main()
