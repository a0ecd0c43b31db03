"""Can the default board be thrown with a release the pads let go of cleanly? (release NLP, CPU)

The pad load of a release (unloading.pad_load): the acceleration the pads must give the held dart
beyond gravity, b = a - g, on the joint-space coast through the release state. The WSG 50 opens
each finger at 2.5 m/s^2, so a clean release needs |b| along the finger travel well under that
(the dart otherwise follows a retreating pad or bounces between them as they part).

1. The search's own problem (search.release_problem): feasible starts and the |b| of each.
2. The same with the pad-load rows (ReleaseProblem.coast_load, m/s^2; gripper frame: |b_x|, |b_z| <=
   coast_load, b_y <= 0): how many starts stay feasible.
3. For the best state of 1: the joint torques the ballistic coast (task_space.release_acceleration:
   the gripper following the free dart, b = 0, orientation too) would need, as fractions of the limits.
4. With --boards: for each board centre, the search problem's feasible states and, per state, the
   least torque (as a fraction of the limits) that unloads the pads at the release instant with the
   gripper's orientation free (unloading.unloading_torque): where an unloaded release is in reach.

Run: python experiments/release_unloading.py [--starts 256] [--loads 2 15] [--boards X,Y,Z ...]
"""

from __future__ import annotations

import argparse
import json
import pathlib

import jax
import jax.numpy as jnp
import numpy as np

from mjxdart.optim import search
from mjxdart.physics import board as board_mod
from mjxdart.physics import flight, kinematics, unloading
from mjxdart.physics import scene as scene_mod
from mjxdart.planning import release, task_space
from mjxdart.planning.limits import get_limits
from mjxdart.runtime.process import configure_process

configure_process()  # the XLA:CPU flag and full matmul precision for this script (mjxdart.runtime.process)

RESULTS = pathlib.Path(__file__).resolve().parent / "results" / "release_unloading_cpu.json"
# the NLP of the joint-space coast (no unloading rows): the feasible states whose pad load this study measures
JOINT_COAST = search.SearchOptions(kind="trapezoid")


def _report(chain, res, tol=1e-5):
    mv = np.asarray(res.max_violation)
    out = []
    for i in np.argsort(mv)[:5]:
        z = res.z[i]
        b, alpha = unloading.pad_load(chain, z[:7], z[7:])
        R = kinematics.forward(chain, z[:7]).tool_rot
        out.append({"max_violation": float(mv[i]), "cost": float(res.cost[i]), "b_gripper_m_s2": np.asarray(R.T @ b).round(2).tolist(),
                    "alpha_rad_s2": float(jnp.linalg.norm(alpha))})  # fmt: skip
    return int((mv <= tol).sum()), out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--starts", type=int, default=256)
    ap.add_argument("--loads", type=float, nargs="+", default=[2.0, 15.0])
    ap.add_argument("--boards", nargs="*", default=None, help="board centres X,Y,Z (m): the envelope map only")
    args = ap.parse_args()
    if args.boards:
        return envelope(args)
    sc = scene_mod.load_scene()
    chain, body = kinematics.chain_from_scene(sc), flight.dart_body_from_scene(sc)
    lim = get_limits("paper")
    base = search.release_problem(sc, lim, JOINT_COAST)
    target = release.ReleaseTarget(board_mod.as_device(board_mod.default_board()), jnp.zeros(2))
    solver = release.make_solver(chain, body, release.SolverOptions())
    z0 = release.starts(jax.random.PRNGKey(0), jax.tree.map(jnp.asarray, base), chain, target, args.starts)
    out = {"starts": args.starts}
    res = solver(jax.tree.map(jnp.asarray, base), target, z0)
    n, best = _report(chain, res)
    out["search_problem"] = {"feasible": n, "best": best}
    print(f"search problem: {n} of {args.starts} feasible; pad load b (gripper frame) of the best: "
          f"{[r['b_gripper_m_s2'] for r in best]}")  # fmt: skip
    i = int(np.argmin(np.where(np.asarray(res.max_violation) <= 1e-5, np.asarray(res.cost), np.inf)))
    z = res.z[i]
    qdd = task_space.release_acceleration(chain, z[:7], z[7:])
    tau = kinematics.inverse_dynamics(chain, z[:7], z[7:], qdd)
    ratio = (np.abs(np.asarray(tau)) / np.asarray(lim.torque, float)).round(2).tolist()
    out["ballistic_coast_torque_over_limit"] = ratio
    print(f"ballistic coast at its cheapest feasible state: torque / limit {ratio}")
    for load in args.loads:
        res = solver(jax.tree.map(jnp.asarray, base.replace(coast_load=load)), target, z0)
        n, best = _report(chain, res)
        out[f"coast_load_{load:g}"] = {"feasible": n, "best": best}
        print(f"pad-load rows at {load:g} m/s^2: {n} of {args.starts} feasible; least violating b {[r['b_gripper_m_s2'] for r in best[:3]]}")
    RESULTS.write_text(json.dumps(out, indent=1))
    print(f"wrote {RESULTS}")


def envelope(args) -> None:
    sc = scene_mod.load_scene()
    chain, body = kinematics.chain_from_scene(sc), flight.dart_body_from_scene(sc)
    lim = get_limits("paper")
    tau_max = np.asarray(lim.torque, float)
    prob = jax.tree.map(jnp.asarray, search.release_problem(sc, lim, JOINT_COAST))
    solver = release.make_solver(chain, body, release.SolverOptions())
    unload = jax.jit(jax.vmap(lambda z: unloading.unloading_torque(chain, z[:7], z[7:], tau_max)[0]))
    load = jax.jit(jax.vmap(lambda z: jnp.linalg.norm(unloading.pad_load(chain, z[:7], z[7:])[0])))
    rows = []
    for spec in args.boards:
        centre = [float(x) for x in spec.split(",")]
        board = board_mod.as_device(board_mod.board_at(centre))
        target = release.ReleaseTarget(board, jnp.zeros(2))
        z0 = release.starts(jax.random.PRNGKey(0), prob, chain, target, args.starts)
        res = solver(prob, target, z0)
        feas = np.asarray(res.max_violation) <= 1e-5
        Z = np.asarray(res.z)[feas]
        row = {"centre": centre, "feasible": int(feas.sum())}
        if len(Z):
            ratio = np.max(np.abs(np.asarray(unload(jnp.asarray(Z)))) / tau_max, axis=1)
            b = np.asarray(load(jnp.asarray(Z)))
            speed = np.asarray(jax.vmap(lambda z: jnp.linalg.norm(kinematics.tool_velocity(chain, z[:7], z[7:])[0]))(jnp.asarray(Z)))
            row.update(unloading_torque_min=float(ratio.min()), unloading_torque_median=float(np.median(ratio)),
                       within_limits=int((ratio <= 1.0).sum()), pad_load_median=float(np.median(b)),
                       tool_speed_median=float(np.median(speed)))  # fmt: skip
        rows.append(row)
        print(row, flush=True)
    out = RESULTS.with_name("release_unloading_envelope_cpu.json")
    out.write_text(json.dumps(rows, indent=1))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
