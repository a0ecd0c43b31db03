"""Are the release NLP's states executable? Ramp room with and without gravity, then throw shaping.

For the default board:
  1. the release NLP (Eq. 2 + ramp-room rows) from `--starts` starts, twice: ramp room from the
     constant, gravity-free accelerations (`a_max`, the search default) and from the torque left after
     gravity at the release configuration and both ramp ends (`ReleaseProblem.ramp_torque`);
  2. the cheapest `--candidates` feasible (or least-violating) states of the default variant are
     shaped (mjxdart.planning.shaping: release state and ramp durations moved until the planned smooth ramp keeps
     the joint range, the speeds and 0.9 of the inverse-dynamics torque limits, hit on the aim);
  3. every shaped throw is simulated in full MJX (grasp, WSG release, drag, board crossing).
Reports feasible counts, smallest violations, the shaping residuals and the simulated errors/flags.

    python experiments/executable_throws.py --starts 4096 --candidates 64 --out experiments/results
"""

from __future__ import annotations

import argparse
import json
import pathlib
import time

import jax
import jax.numpy as jnp
import numpy as np

from mjxdart.optim import search
from mjxdart.physics import board as board_mod
from mjxdart.physics import drag as drag_mod
from mjxdart.physics import flight, kinematics, rollout
from mjxdart.physics import scene as scene_mod
from mjxdart.planning import release, shaping, trajectory
from mjxdart.planning.limits import get_limits
from mjxdart.runtime.process import configure_process

configure_process()  # the XLA:CPU flag and full matmul precision for this script (mjxdart.runtime.process)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--starts", type=int, default=256)
    ap.add_argument("--candidates", type=int, default=8)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--kind", choices=["smooth", "trapezoid"], default="trapezoid",
                    help="ramp kind of the NLP's ramp-room rows, the shaping and the rollout")
    ap.add_argument("--t-coast", type=float, default=0.04, help="coast around the release, s (NLP rows, shaping, rollout)")
    ap.add_argument("--variants", nargs="+", default=["constant_a_max", "gravity_ramp_torque_0.9"],
                    choices=["constant_a_max", "gravity_ramp_torque_0.9"],
                    help="NLP variants to run; the candidates come from the last one (the most feasible if none)")
    ap.add_argument("--out", default="experiments/results")
    args = ap.parse_args(argv)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    scene = scene_mod.load_scene()
    chain, body = kinematics.chain_from_scene(scene), flight.dart_body_from_scene(scene)
    limits = get_limits("paper")
    opt = search.SearchOptions(kind="trapezoid", physics_substeps=1)  # the 1 ms search this study measured
    board = board_mod.default_board()
    bj = jax.tree.map(jnp.asarray, board)
    base = dict(v_max=np.full(7, float(opt.speed_limit)), bb_min=np.asarray(opt.bb_min), bb_max=np.asarray(opt.bb_max),
                ramp_factor=float(trajectory.RAMP_TIME_FACTOR[args.kind]), t_coast=args.t_coast)  # fmt: skip
    a_const = rollout.torque_limited_acceleration(scene, limits, margin=opt.accel_margin)
    variants = {
        "constant_a_max": dict(a_max=a_const),
        "gravity_ramp_torque_0.9": dict(a_max=np.ones(7), ramp_torque=0.9 * limits.torque),
    }
    variants = {k: variants[k] for k in args.variants}
    solver = release.make_solver(chain, body)
    target = release.ReleaseTarget(bj, jnp.zeros(2))
    report = {"device": jax.devices()[0].device_kind, "starts": args.starts, "kind": args.kind, "t_coast": args.t_coast,
              "board": board.centre.tolist(), "nlp": {}}  # fmt: skip
    kept = {}
    for name, extra in variants.items():
        problem = jax.tree.map(jnp.asarray, release.ReleaseProblem.from_limits(limits, **base, **extra))
        t0 = time.perf_counter()
        res = solver(problem, target, release.starts(jax.random.PRNGKey(args.seed), problem, chain, target, args.starts))
        mv = np.nan_to_num(np.asarray(res.max_violation), nan=np.inf)
        wall = time.perf_counter() - t0
        feas = np.nonzero(mv <= 1e-5)[0]
        report["nlp"][name] = dict(feasible=int(len(feas)), smallest_violation=float(mv.min()), wall_s=wall)
        print(name, report["nlp"][name], flush=True)
        order = feas[np.argsort(np.asarray(res.cost)[feas])] if len(feas) else np.argsort(mv)
        rest = np.argsort(mv)
        order = np.concatenate([order, rest[~np.isin(rest, order)]])[: args.candidates]
        kept[name] = (len(feas), problem, np.asarray(res.z)[order])
    last = list(variants)[-1]
    name = last if kept[last][0] else max(kept, key=lambda n: kept[n][0])
    _, problem, Z = kept[name]
    report["candidates_from"] = name
    k = len(Z)
    scfg = shaping.ShapingConfig(kind=args.kind, iterations=40, t_coast=args.t_coast)
    params = shaping.start_params(jnp.asarray(Z, jnp.float32), a_const, scfg)
    boards = jax.tree.map(lambda x: jnp.broadcast_to(x, (k,) + x.shape), bj)
    shaper = shaping.make_shaper(scene, chain, body, scfg)
    lim = shaping.ShapingLimits.from_problem(problem, limits.torque)
    drag = drag_mod.WeathervaneDrag()
    dragged = jax.jit(jax.vmap(lambda q, v: flight.simulate_flight(body, drag, bj, kinematics.dart_release_state(chain, q, v)).hit_board))
    aims = jnp.zeros((k, 2))
    t0 = time.perf_counter()
    for _ in range(3):
        shaped = shaper(params, lim, boards, aims)
        params = shaped.params
        aims = aims - dragged(params.q_release, params.v_release)
    jax.block_until_ready(aims)
    report["shaping"] = dict(
        wall_s=time.perf_counter() - t0,
        feasible=int(np.sum(np.asarray(shaped.feasible))),
        worst_median={g: float(np.median(np.asarray(v))) for g, v in shaped.worst.items()},
        worst_min={g: float(np.min(np.asarray(v))) for g, v in shaped.worst.items()},
    )
    print("shaping", report["shaping"], flush=True)
    horizon = float(np.ceil(float(jnp.max(trajectory.release_clear_time(params, args.kind))) / 0.1) * 0.1)
    cfg = search.rollout_config(horizon, args.kind, scene.timestep)
    t0 = time.perf_counter()
    results = rollout.throw_program(scene, chain, cfg)(params, boards, drag)
    err = np.asarray(results.error)
    report["rollout"] = dict(
        wall_s=time.perf_counter() - t0,
        error_mm_quartiles=np.nanpercentile(np.where(np.isfinite(err), err, np.nan), [0, 25, 50, 75, 100]).tolist() if np.isfinite(err).any() else None,
        hit_board_fraction=float(np.mean(np.isfinite(err))),
        torque_saturated=float(np.mean(np.asarray(results.torque_saturated))),
        contact_after_release=float(np.mean(np.asarray(results.contact_after_release))),
        release_velocity_error_median=float(np.median(np.asarray(results.release_velocity_error))),
        slip_angle_median_deg=float(np.degrees(np.median(np.asarray(results.slip_angle)))),
        feasible_and_clean=int(np.sum(np.asarray(shaped.feasible) & ~np.asarray(results.torque_saturated))),
    )  # fmt: skip
    if report["rollout"]["error_mm_quartiles"] is not None:
        report["rollout"]["error_mm_quartiles"] = [e * 1e3 for e in report["rollout"]["error_mm_quartiles"]]
    print("rollout", report["rollout"], flush=True)
    tag = "gpu" if jax.default_backend() == "gpu" else "cpu"
    np.savez(out / f"executable_throws_{args.kind}_{tag}.npz", z=np.asarray(Z),
             **{f: np.asarray(getattr(params, f)) for f in ("q_release", "v_release", "t_up", "t_coast", "t_down", "open_lead")},
             shaped_feasible=np.asarray(shaped.feasible), error=err, torque_saturated=np.asarray(results.torque_saturated),
             tracking_error=np.asarray(results.tracking_error), slip_angle=np.asarray(results.slip_angle))  # fmt: skip
    (out / f"executable_throws_{args.kind}_{tag}.json").write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
