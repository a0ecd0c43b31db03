"""From a board pose to a verified throw: release NLP, ramp, full MJX rollout, closed-loop refinement.

`solve_throw` runs the pipeline:
  1. release state by the batched Eq. (2) solver with the drag-aware aim-off (mjxdart.release);
  2. the shortest smooth ramp that keeps the preset's limits (mjxdart.rollout.plan_ramp_times);
  3. the full throw in MJX (grasp, WSG release, drag, board crossing);
  4. refinement against the SIMULATED hit: the aim point of the release NLP is moved by the simulated
     miss and the NLP is re-solved warm from the current release state, then re-simulated, until the
     simulated miss is below `tol` or `refine_iterations` are spent (a fixed-point "aim-off" on the
     full simulation; it corrects everything the NLP's flight model leaves out: release dynamics,
     tracking error, drag during the grasp).
Gradient refinement through the ramp + flight and CMA-ES over rollouts are not implemented yet
(see the issue notes); `method` accepts only 'aim-off' for now.
"""

from __future__ import annotations

import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np

from mjxdart import board as board_mod
from mjxdart import drag as drag_mod
from mjxdart import flight, kinematics, release, rollout, trajectory
from mjxdart import scene as scene_mod
from mjxdart.limits import JointLimits

METHODS = ("aim-off",)


@dataclasses.dataclass(frozen=True)
class SearchOptions:
    """Settings of `solve_throw` (host, static).

    Attributes:
      n_starts: release-NLP multi-starts.
      refine_iterations: closed-loop corrections against the full simulation.
      tol: stop when the simulated radial error is below this, m.
      kind: trajectory kind ('smooth' or 'paper_linear').
      method: refinement method.
      speed_limit: overrides the preset's joint-speed bound for the NLP (rad/s; None keeps it). The
        paper's Eq. (2) is infeasible at its 5 rad/s (H100, 4096 starts: smallest violation 0.34) and
        first feasible at 5.19 rad/s; with the ramp-room rows 6.5 rad/s converges 3 % of starts.
      accel_margin: ramp-room accelerations = margin * torque / M_ii (see torque_limited_acceleration).
      bb_min, bb_max: release box, m (None: the paper's [0.125, -1.5, 0.4]..[0.5, 0, 0.875]). The
        default is open (the whole front workspace): the paper's box plus ramp room is feasible too,
        but for ~3x fewer starts.
    """

    n_starts: int = 256
    refine_iterations: int = 4
    tol: float = 1e-3
    kind: str = "smooth"
    method: str = "aim-off"
    speed_limit: float | None = 6.5
    accel_margin: float = 1.2
    bb_min: tuple | None = (-0.5, -1.5, 0.3)
    bb_max: tuple | None = (1.2, 0.8, 2.0)


@dataclasses.dataclass(frozen=True)
class ThrowPlan:
    """Everything needed to replay a throw (host values; serialised by mjxdart.plan_io)."""

    params: trajectory.ThrowParams
    kind: str
    steps: int
    dt: float
    board: board_mod.BoardPose
    limits_name: str
    problem: release.ReleaseProblem
    release: release.ReleaseSolution
    limit_report: trajectory.LimitReport
    ctrl: np.ndarray  # (N, nu)
    qpos0: np.ndarray  # (nq,)
    aim: np.ndarray  # (2,) final NLP aim point, m


def rollout_config(params: trajectory.ThrowParams, kind: str, dt: float, record: bool = False) -> rollout.RolloutConfig:
    """Full-scene horizon: the ramp up, the coast and 0.12 s for the fingers to clear the dart."""
    steps = int(np.ceil((0.02 + float(params.t_up) + float(params.t_coast) + 0.12) / dt))
    return rollout.RolloutConfig(trajectory=trajectory.TrajectoryConfig(kind=kind, dt=dt, steps=steps), record=record)


def solve_throw(
    key: jax.Array,
    board: board_mod.BoardPose,
    limits: JointLimits,
    options: SearchOptions = SearchOptions(),
    drag: drag_mod.DragModel | None = None,
    scene: scene_mod.Scene | None = None,
    progress=print,
) -> tuple[ThrowPlan, rollout.ThrowResult, dict]:
    """Board pose -> (ThrowPlan, ThrowResult, stats). See the module docstring."""
    if options.method not in METHODS:
        raise ValueError(f"method {options.method!r}: allowed {', '.join(METHODS)}")
    t0 = time.perf_counter()
    scene = scene or scene_mod.load_scene()
    chain, body = kinematics.chain_from_scene(scene), flight.dart_body_from_scene(scene)
    drag = drag if drag is not None else drag_mod.WeathervaneDrag()
    overrides = dict(a_max=rollout.torque_limited_acceleration(scene, limits, margin=options.accel_margin))
    if options.speed_limit is not None:
        overrides["v_max"] = np.full(7, float(options.speed_limit))
    if options.bb_min is not None:
        overrides["bb_min"] = np.asarray(options.bb_min, float)
    if options.bb_max is not None:
        overrides["bb_max"] = np.asarray(options.bb_max, float)
    problem = release.ReleaseProblem.from_limits(limits, **overrides)
    plan_limits = limits.replace(velocity=np.asarray(problem.v_max))
    solver = release.make_solver(chain, body)
    k_nlp, _ = jax.random.split(key)
    sol = release.solve_release(k_nlp, problem, chain, body, board, options.n_starts, flight_model="drag",
                                drag=drag, solver=solver, progress=progress)  # fmt: skip
    stats = dict(nlp_status=sol.status, rollouts=0, nlp_solves=1)
    if sol.status != "feasible":
        progress(f"release NLP: {sol.message}")
    params, rep = rollout.plan_ramp_times(
        scene, sol.q, sol.v, plan_limits, options.kind, a_max=np.asarray(problem.a_max)
    )
    cfg = rollout_config(params, options.kind, scene.timestep)
    board_j = jax.tree.map(jnp.asarray, board)
    sim = jax.jit(lambda p, b: rollout.simulate_throw(scene, chain, cfg, p, b, drag))
    result = sim(params, board_j)
    stats["rollouts"] += 1
    aim = jnp.asarray(sol.aim, jnp.float32)
    best = (float(result.error), params, result, sol, rep, aim)
    progress(f"rollout 0: error {float(result.error) * 1e3:.1f} mm")
    target_solver = jax.jit(lambda p, t, z: solver(p, t, z))
    problem_j = jax.tree.map(jnp.asarray, problem)
    for it in range(options.refine_iterations):
        if not bool(result.valid) or float(result.error) < options.tol:
            break
        aim = aim - result.hit_board.astype(aim.dtype)
        z = jnp.concatenate([jnp.asarray(sol.q), jnp.asarray(sol.v)]).astype(jnp.float32)[None]
        res = target_solver(problem_j, release.ReleaseTarget(board_j, aim), z)
        stats["nlp_solves"] += 1
        if float(res.max_violation[0]) > 1e-4:
            progress(f"refine {it + 1}: NLP could not move the aim point (violation {float(res.max_violation[0]):.2g})")
            break
        q, v = np.asarray(res.z[0, :7], float), np.asarray(res.z[0, 7:], float)
        sol = dataclasses.replace(sol, q=q, v=v, aim=np.asarray(aim), cost=float(res.cost[0]))
        # Same ramp durations, so the same horizon: the compiled rollout is reused.
        params = params.replace(q_release=jnp.asarray(q, jnp.float32), v_release=jnp.asarray(v, jnp.float32))
        rep = rollout.ramp_limit_report(scene, params, plan_limits, options.kind)
        result = sim(params, board_j)
        stats["rollouts"] += 1
        progress(f"refine {it + 1}: error {float(result.error) * 1e3:.1f} mm")
        if float(result.error) < best[0]:
            best = (float(result.error), params, result, sol, rep, aim)
    _, params, result, sol, rep, aim = best
    plan = trajectory.make_plan(params, cfg.trajectory)
    ctrl, _ = trajectory.actuator_commands(scene, plan)
    qpos0 = rollout.initial_data(scene, chain, plan.q_start).qpos
    stats["wall_s"] = time.perf_counter() - t0
    stats["device"] = jax.devices()[0].device_kind
    throw_plan = ThrowPlan(
        params=params,
        kind=options.kind,
        steps=cfg.trajectory.steps,
        dt=scene.timestep,
        board=board,
        limits_name=limits.name,
        problem=problem,
        release=sol,
        limit_report=rep,
        ctrl=np.asarray(ctrl),
        qpos0=np.asarray(qpos0),
        aim=np.asarray(aim),
    )
    return throw_plan, result, stats
