"""The seed paper's section III-E comparison, redone: four ways to move the arm through a release state.

For release states from the batched Eq. (2) solver (several boards, many starts), each method builds
a throw and is scored on the same checks, sampled at 1 ms:
  * paper_linear -- the paper's final method: configuration-space line with constant acceleration,
    endpoints by stepping along v until a joint limit or self-collision, follow-through capped at
    FOLLOW_CAP m of tool travel (the paper's proposed fix);
  * task_linear  -- the paper's first method: a straight task-space line (differential IK);
  * rrt_star     -- the paper's second method: RRT* from the home pose to the paper ramp's start,
    then the paper's line through the release (a geometric path: its speeds are not scored);
  * ballistic    -- an mjxdart ramp: quintic up, gripper moving with the free dart while the WSG
    opens, separation along the dart axis, quintic down (durations by rollout.plan_ramp_times);
  * trapezoid    -- mjxdart's default ramp (`mjxdart throw`): trapezoidal acceleration with jerk
    phases up to the release velocity, a short constant-velocity coast centred on the release (peak
    joint speed, tool path tangent to the flight), the mirror image down; ramp times as the search
    plans them (from the NLP's per-state ramp accelerations, lengthened 5 % at a time until every
    limit holds).
Release states: the default search's NLP (search.release_problem: Eq. 2 with the ramp-room rows),
the same states for every method.
Scores: success (every limit of the preset kept, self-collision-free, pads clear of the ideal free
dart from 10 ms after the grip is lost), joint path length, peak joint speed / acceleration / torque
as fractions of the limits, minimum pad-dart clearance after release, planning time.

    python experiments/trajectory_methods.py --starts 4096 --states 100 --out experiments/results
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
from mjxdart.physics import collision, flight, kinematics, rollout
from mjxdart.physics import scene as scene_mod
from mjxdart.planning import release, rrt, task_space, trajectory
from mjxdart.planning.limits import get_limits
from mjxdart.runtime.process import configure_process

configure_process()  # the XLA:CPU flag and full matmul precision for this script (mjxdart.runtime.process)

FOLLOW_CAP = 0.3  # m of tool travel in the paper_linear follow-through
BOARDS = [(1.6, 0.0, 1.5), (2.0, -0.3, 1.5), (2.4, 0.3, 1.6)]
DT = 1e-3
SAMPLES = 1600  # 1.6 s at 1 ms covers every plan here
OPTIONS = search.SearchOptions(kind="trapezoid", physics_substeps=1)  # the 1 ms search's NLP and trapezoid ramps


def release_states(scene, chain, body, limits, n_starts, n_states, key):
    problem = search.release_problem(scene, limits, OPTIONS)
    pj = jax.tree.map(jnp.asarray, problem)
    solver = release.make_solver(chain, body)
    states, boards = [], []
    for i, c in enumerate(BOARDS):
        b = jax.tree.map(jnp.asarray, board_mod.facing_robot(c))
        target = release.ReleaseTarget(b, jnp.zeros(2))
        res = solver(pj, target, release.starts(jax.random.fold_in(key, i), pj, chain, target, n_starts))
        mv = np.nan_to_num(np.asarray(res.max_violation), nan=np.inf)
        ok = np.nonzero(mv <= 1e-5)[0]
        print(f"board {c}: {len(ok)}/{n_starts} feasible", flush=True)
        states += [np.asarray(res.z[j]) for j in ok]
        boards += [c] * len(ok)
    return np.array(states[:n_states]), boards[:n_states], problem


def make_evaluator(scene, chain, checker, limits, kind):
    """jit: params -> metrics of one plan sampled at 1 ms (vmapped over plans)."""
    cfg = trajectory.TrajectoryConfig(kind=kind, dt=DT, steps=SAMPLES)
    lim = {k: jnp.asarray(getattr(limits, k), jnp.float32) for k in ("position", "velocity", "acceleration", "torque")}

    def one(params):
        plan = trajectory.make_plan(params, cfg, chain=chain if kind in trajectory.NEEDS_CHAIN else None)
        tau = trajectory.servo_torque(scene, plan.q, plan.qd, plan.qdd)
        ratio = lambda x, l: jnp.max(jnp.abs(x) / l)  # noqa: E731
        rel = kinematics.dart_release_state(chain, params.q_release, params.v_release)
        # ideal free dart (vacuum) from the planned release state, at every sample time
        s = plan.t - plan.release_time
        g = jnp.asarray(flight.GRAVITY, s.dtype)
        R_r = flight.quat_to_mat(rel.quat)
        w_world = R_r @ rel.omega
        pos = rel.pos + rel.vel * s[:, None] + 0.5 * g * s[:, None] ** 2
        rot = jax.vmap(lambda si: task_space._expm_so3(w_world * si) @ R_r)(s)
        grip_lost = plan.open_time + rollout.RELEASE_DELAY
        after = plan.t >= grip_lost + 0.01
        clear = collision.dart_clearance(checker, plan.q, plan.finger, pos, rot)
        return dict(
            position=ratio(plan.q, lim["position"]),
            velocity=ratio(plan.qd, lim["velocity"]),
            acceleration=ratio(plan.qdd, lim["acceleration"]),
            torque=ratio(tau, lim["torque"]),
            self_clearance=jnp.min(collision.self_clearance(checker, plan.q)),
            dart_clearance=jnp.min(jnp.where(after, clear, jnp.inf)),
            path_length=jnp.sum(jnp.abs(jnp.diff(plan.q, axis=0))),
        )

    return jax.jit(jax.vmap(one))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--starts", type=int, default=4096)
    ap.add_argument("--states", type=int, default=100)
    ap.add_argument("--rrt-states", type=int, default=100)
    ap.add_argument("--rrt-nodes", type=int, default=1500)
    ap.add_argument("--out", default="experiments/results")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--figure-from", metavar="JSON",
                    help="only write the table (.md) and figure (.png) of a saved trajectory_methods.json, beside it")
    args = ap.parse_args(argv)
    if args.figure_from:
        src = pathlib.Path(args.figure_from)
        result = json.loads(src.read_text())
        src.with_suffix(".md").write_text(table(result))
        figure(result, src.with_suffix(".png"))
        return
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    scene = scene_mod.load_scene()
    chain, body = kinematics.chain_from_scene(scene), flight.dart_body_from_scene(scene)
    limits = get_limits("paper").replace(velocity=np.full(7, 6.5))
    checker = collision.build_checker(scene)
    t0 = time.perf_counter()
    Z, boards, problem = release_states(scene, chain, body, limits, args.starts, args.states, jax.random.PRNGKey(args.seed))
    n = len(Z)
    print(f"{n} release states in {time.perf_counter() - t0:.0f} s", flush=True)
    if n == 0:
        raise SystemExit("no feasible release state: nothing to compare (more --starts?)")
    a_max = np.asarray(problem.a_max)
    rows = {}

    # paper_linear: endpoint search (batched), then the line with those durations
    t = time.perf_counter()
    clear_fn = lambda q: collision.self_clearance(checker, q)  # noqa: E731
    speed = jax.vmap(lambda z: jnp.linalg.norm(kinematics.tool_velocity(chain, z[:7], z[7:])[0]))(jnp.asarray(Z))
    endpoints = jax.jit(jax.vmap(lambda z, s: trajectory.linear_endpoints(
        z[:7], z[7:], jnp.asarray(limits.position, z.dtype), clear_fn, s, FOLLOW_CAP)))  # fmt: skip
    t_up, t_down = map(np.asarray, endpoints(jnp.asarray(Z, jnp.float32), speed))
    plan_s = {"paper_linear": (time.perf_counter() - t) / n}
    stack = lambda ps: jax.tree.map(lambda *x: jnp.stack(x), *ps)  # noqa: E731
    f32 = lambda x: jnp.float32(x)  # noqa: E731
    params = {
        "paper_linear": stack([trajectory.ThrowParams(jnp.asarray(z[:7]), jnp.asarray(z[7:]), f32(max(tu, 1e-3)), f32(0.0),
                                                      f32(max(td, 1e-3)), f32(rollout.RELEASE_DELAY))
                               for z, tu, td in zip(Z, t_up, t_down, strict=True)]),  # fmt: skip
    }
    t = time.perf_counter()
    ramp = [max(0.1, 1.1 * trajectory.min_ramp_time(z[7:], a_max, "task_linear")) for z in Z]
    params["task_linear"] = stack([trajectory.ThrowParams(jnp.asarray(z[:7]), jnp.asarray(z[7:]), f32(r), f32(0.0), f32(r),
                                                          f32(rollout.RELEASE_DELAY)) for z, r in zip(Z, ramp, strict=True)])  # fmt: skip
    plan_s["task_linear"] = (time.perf_counter() - t) / n
    t = time.perf_counter()
    params["ballistic"] = stack([rollout.plan_ramp_times(scene, z[:7], z[7:], limits, "ballistic", a_max=a_max)[0] for z in Z])
    plan_s["ballistic"] = (time.perf_counter() - t) / n
    t = time.perf_counter()
    pj = jax.tree.map(jnp.asarray, problem)
    accel = np.asarray(jax.jit(jax.vmap(lambda z: release.ramp_accel(pj, chain, z[:7], z[7:])))(jnp.asarray(Z)))
    params["trapezoid"] = stack([rollout.plan_ramp_times(scene, z[:7], z[7:], limits, "trapezoid", t_coast=OPTIONS.coast(),
                                                         a_max=a, start=1.0, growth=1.05, tries=8)[0]
                                 for z, a in zip(Z, accel, strict=True)])  # fmt: skip
    plan_s["trapezoid"] = (time.perf_counter() - t) / n
    for kind in ("paper_linear", "task_linear", "ballistic", "trapezoid"):
        t = time.perf_counter()
        m = jax.tree.map(np.asarray, make_evaluator(scene, chain, checker, limits, kind)(params[kind]))
        kept = (m["position"] <= 1) & (m["velocity"] <= 1) & (m["acceleration"] <= 1) & (m["torque"] <= 1)
        m["success"] = kept & (m["self_clearance"] > 0) & (m["dart_clearance"] > 0)
        if kind == "paper_linear":
            m["success"] &= (t_up > 0) & (t_down > 0)
        rows[kind] = {k: v.tolist() for k, v in m.items()}
        print(f"{kind}: evaluated in {time.perf_counter() - t:.1f} s; success {np.mean(m['success']):.0%}", flush=True)
    # RRT*: home -> the paper ramp's start, then the paper line (geometric; limits are its joint range).
    # A CPU planner (the baseline): its checks run on the host even on a GPU machine, where a
    # few-point batch costs more in kernel launches than it computes (10 s a plan on the H100).
    valid_j = jax.jit(lambda q: (collision.self_clearance(checker, q) > 0.01) & jnp.all(jnp.abs(q) <= limits.position, -1))
    cpu = jax.devices("cpu")[0]
    valid = lambda q: np.asarray(valid_j(jax.device_put(np.asarray(q, np.float32), cpu)))  # noqa: E731
    rng = np.random.default_rng(args.seed)
    rr = dict(success=[], path_length=[], turn_angle=[], seconds=[], nodes=[], memory_bytes=[])
    for i in range(min(args.rrt_states, n)):
        z = Z[i]
        start_ramp = z[:7] - 0.5 * max(t_up[i], 1e-3) * z[7:]
        r = rrt.plan(scene_mod.REFERENCE_ARM_Q, start_ramp, -np.asarray(limits.position), np.asarray(limits.position),
                     valid, rng, max_nodes=args.rrt_nodes, step=0.3)  # fmt: skip
        turn = np.nan
        if r.found and len(r.path) >= 2:
            e = r.path[-1] - r.path[-2]
            turn = float(np.degrees(np.arccos(np.clip(e @ z[7:] / (np.linalg.norm(e) * np.linalg.norm(z[7:]) + 1e-12), -1, 1))))
        rr["success"].append(bool(r.found and rows["paper_linear"]["success"][i]))
        rr["path_length"].append(float(r.length + np.sum(np.abs(z[7:])) * 0.5 * (t_up[i] + t_down[i])) if r.found else np.inf)
        rr["turn_angle"].append(turn)
        rr["seconds"].append(r.seconds)
        rr["nodes"].append(r.nodes)
        rr["memory_bytes"].append(r.memory_bytes)
        if i % 10 == 0:
            print(f"rrt* {i}: found {r.found} in {r.seconds:.1f} s, {r.nodes} nodes", flush=True)
    rows["rrt_star"] = rr
    plan_s["rrt_star"] = float(np.mean(rr["seconds"])) if rr["seconds"] else np.nan
    summary = {}
    for kind, m in rows.items():
        s = dict(states=len(m["success"]), success_rate=float(np.mean(m["success"])), plan_seconds=plan_s[kind])
        for k in ("path_length", "velocity", "acceleration", "torque", "dart_clearance", "self_clearance", "turn_angle"):
            if k in m:
                v = np.asarray(m[k], float)
                v = v[np.isfinite(v)]
                s[k + "_median"] = float(np.median(v)) if v.size else None
        summary[kind] = s
    result = dict(device=jax.devices()[0].device_kind, rrt_device=cpu.device_kind, states=n, starts=args.starts, boards=BOARDS,
                  follow_cap=FOLLOW_CAP, summary=summary, rows=rows, release_states=np.asarray(Z).tolist(), release_boards=boards)  # fmt: skip
    (out / "trajectory_methods.json").write_text(json.dumps(result, default=float))
    (out / "trajectory_methods.md").write_text(table(result))
    print(table(result))
    figure(result, out / "trajectory_methods.png")


def table(result: dict) -> str:
    """The markdown table of a result dict (medians; RRT*'s own paths-found rate in the last column)."""
    lines = ["| method | states | success | path (rad) | peak qd | peak qdd | peak tau | dart clearance (mm) | plan (ms) | path found |",
             "|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    fmt = lambda x, k=1.0, p=2: "-" if x is None else f"{x * k:.{p}f}"  # noqa: E731
    for kind, s in result["summary"].items():
        found = "-"
        if kind == "rrt_star":
            pl = np.asarray(result["rows"][kind]["path_length"], float)
            found = f"{int(np.sum(np.isfinite(pl)))}/{pl.size}"
        lines.append(f"| {kind} | {s['states']} | {s['success_rate']:.0%} | {fmt(s.get('path_length_median'))} | "
                     f"{fmt(s.get('velocity_median'))} | {fmt(s.get('acceleration_median'))} | {fmt(s.get('torque_median'))} | "
                     f"{fmt(s.get('dart_clearance_median'), 1e3, 1)} | {fmt(s['plan_seconds'], 1e3, 1)} | {found} |")  # fmt: skip
    rrt_dev = result.get("rrt_device", result["device"])
    return (f"Device: {result['device']}; {result['states']} release states from {result['starts']} starts x "
            f"{len(result['boards'])} boards; medians; peaks are fractions of the 'paper' limits (speed 6.5 rad/s); "
            f"RRT* planned on the host ({rrt_dev}); its success also needs the paper line through the release.\n\n"
            + "\n".join(lines) + "\n")  # fmt: skip


def figure(result: dict, path) -> None:
    """Success rate, peak acceleration and dart clearance per method, from the result dict (or JSON)."""
    rows, summary, n = result["rows"], result["summary"], result["states"]
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mjxdart.figures import plots

    with plt.rc_context(plots.STYLE):  # the style of every mjxdart figure
        _draw(plt, rows, summary, n, result["device"], path)


def _draw(plt, rows, summary, n, device, path) -> None:
    fig, ax = plt.subplots(1, 3, figsize=(13, 3.6))
    kinds = list(rows)
    ax[0].bar(kinds, [summary[k]["success_rate"] for k in kinds], color="tab:blue", label="throw succeeds")
    if "rrt_star" in rows:  # the planner's own success: a collision-free path to the ramp start
        pl = np.asarray(rows["rrt_star"]["path_length"], float)
        ax[0].bar(["rrt_star"], [np.mean(np.isfinite(pl))], fill=False, edgecolor="tab:blue", hatch="//",
                  label="RRT* path found")  # fmt: skip
        ax[0].legend(loc="upper left")
    ax[0].set_ylabel("success rate")
    for a, key, label in ((ax[1], "acceleration", "peak |qdd| / limit"), (ax[2], "dart_clearance", "pad-dart clearance after release (m)")):
        data = [np.clip(np.asarray(rows[k][key], float), -1e3, 1e3) for k in kinds if key in rows[k]]
        a.boxplot(data, tick_labels=[k for k in kinds if key in rows[k]], showfliers=False)
        a.set_ylabel(label)
        if key == "acceleration":
            a.axhline(1.0, color="k", lw=0.8, ls="--")
            a.set_yscale("log")
        else:
            a.axhline(0.0, color="k", lw=0.8, ls="--")
    for a in ax:
        a.tick_params(axis="x", rotation=20)
    fig.suptitle(f"Trajectory methods over {n} release states ({device})")
    fig.tight_layout()
    fig.savefig(path, dpi=120)


if __name__ == "__main__":
    main()
