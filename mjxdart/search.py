"""From a board pose to a verified throw: release NLP, ramp, full MJX rollout, closed-loop refinement.

`solve_throw` runs the pipeline:
  1. release state by the batched Eq. (2) solver with the drag-aware aim-off (mjxdart.release);
  2. the shortest ramp of the chosen kind that keeps the preset's limits (mjxdart.rollout.plan_ramp_times),
     starting from the accelerations the NLP's ramp-room rows assumed;
  3. the full throw of every candidate in MJX, one batch (grasp, WSG release, drag, board crossing);
  4. refinement against the SIMULATED hit, all candidates at once:
     * 'gauss-newton' (default): each candidate's release joint velocities take the damped
       minimum-norm Gauss-Newton step that cancels its simulated miss, with the Jacobian of the
       differentiable drag flight predictor (forward mode through the RK4 flight; the contact-rich
       MJX rollout itself is not differentiated: its release is where contact breaks gradients), and
       all candidates are re-simulated in one batch; a candidate that got worse returns to its best
       and halves its step. It corrects what the predictor leaves out (release dynamics, tracking
       error, drag during the grasp) as long as that part changes slowly with the release velocity.
     * 'aim-off': the best candidate alone; the NLP's aim point is moved by the simulated miss and the
       NLP re-solved warm (a fixed-point iteration; slower and it stops when the NLP cannot follow).
CMA-ES (mjxdart.cmaes) serves the release NLP's derivative-free variant (release.make_cmaes_solver);
CMA-ES over full rollouts is not yet a refinement method here.
"""

from __future__ import annotations

import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np

from mjxdart import board as board_mod
from mjxdart import drag as drag_mod
from mjxdart import flight, kinematics, release, rollout, shaping, trajectory
from mjxdart import scene as scene_mod
from mjxdart.limits import JointLimits

METHODS = ("gauss-newton", "aim-off")


@dataclasses.dataclass(frozen=True)
class SearchOptions:
    """Settings of `solve_throw` (host, static).

    Attributes:
      n_starts: release-NLP multi-starts.
      candidates: cheapest feasible release states carried through aim-off, ramps and one batched
        rollout; the best simulated one is refined.
      refine_iterations: closed-loop corrections against the full simulation.
      tol: stop when the simulated radial error is below this, m.
      kind: trajectory kind (mjxdart.trajectory.KINDS; 'ballistic' releases without finger recontact).
      method: refinement method.
      speed_limit: overrides the preset's joint-speed bound for the NLP (rad/s; None keeps it). The
        paper's Eq. (2) is infeasible at its 5 rad/s (H100, 4096 starts: smallest violation 0.34) and
        first feasible at 5.19 rad/s; with the ramp-room rows 6.5 rad/s converges 3 % of starts.
      accel_margin: ramp-room accelerations = margin * torque / M_ii (see torque_limited_acceleration).
      bb_min, bb_max: release box, m (None: the paper's [0.125, -1.5, 0.4]..[0.5, 0, 0.875]). The
        default is open (the whole front workspace): the paper's box plus ramp room is feasible too,
        but for ~3x fewer starts.
      ramp_torque: None, or the share of the preset's torque limits the NLP's ramp-room rows may
        spend after gravity (ReleaseProblem.ramp_torque: per-configuration accelerations, torque left
        after gravity at the release configuration and both ramp ends, over the link inertia); None
        uses the constant accelerations of accel_margin.
      t_coast: constant-velocity segment around the release, s (None: trajectory.DEFAULT_T_COAST of
        the kind); the NLP's ramp-room rows and the ramps use the same value.
      shape: move every candidate (release state and ramp durations) by mjxdart.shaping until its
        planned ramp keeps the joint range, speeds and inverse-dynamics torques, hit on the aim; the
        closed loop then re-aims by re-shaping. False: the older fixed ramp lengthening
        (rollout.plan_ramp_times) and NLP retargeting.
    """

    n_starts: int = 256
    candidates: int = 8
    refine_iterations: int = 12
    tol: float = 1e-3
    kind: str = "trapezoid"
    method: str = "gauss-newton"
    speed_limit: float | None = 6.5
    accel_margin: float = 1.2
    bb_min: tuple | None = (-0.5, -1.5, 0.3)
    bb_max: tuple | None = (1.2, 0.8, 2.0)
    ramp_torque: float | None = 0.9
    t_coast: float | None = None
    shape: bool = False

    def coast(self) -> float:
        """The coast duration in use, s."""
        if self.kind not in trajectory.COAST_KINDS:
            return 0.0
        return float(trajectory.DEFAULT_T_COAST[self.kind] if self.t_coast is None else self.t_coast)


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
    position_limit: tuple | None = None  # TrajectoryConfig.position_limit of the plan
    sim_batch: int = 1  # vmap width of the rollout that produced the recorded result (for exact replays)


def rollout_config(
    clear_time: float, kind: str, dt: float, record: bool = False, position_limit=None
) -> rollout.RolloutConfig:
    """Full-scene horizon: the ramp up and release segments (`trajectory.release_clear_time`, s), then
    0.04 s (ballistic: the dart has already slid out of the jaws) or 0.12 s for the fingers to clear."""
    tail = 0.04 if kind == "ballistic" else 0.12
    steps = int(np.ceil((0.02 + clear_time + tail) / dt))
    traj = trajectory.TrajectoryConfig(kind=kind, dt=dt, steps=steps, position_limit=position_limit)
    return rollout.RolloutConfig(trajectory=traj, record=record)


_COMPILED: dict = {}


def _lane(tree, i):
    """Lane i of a batched pytree."""
    return jax.tree.map(lambda x: x[i], tree)


def _cached(key, build):
    """Jitted functions live across solve_throw calls, so a new target does not recompile."""
    if key not in _COMPILED:
        _COMPILED[key] = build()
    return _COMPILED[key]


def _predicted_hit(chain, body, drag, board, q, v) -> jax.Array:
    """(2,) board-frame hit, m, of the drag flight from the rigid release state (q, v) (one throw)."""
    return flight.simulate_flight(body, drag, board, kinematics.dart_release_state(chain, q, v)).hit_board


def make_gauss_newton_step(chain: kinematics.ArmChain, body: flight.DartBody):
    """jit(vmap) step (Z (k, 14), board, drag, miss (k, 2) m, scale (k,), v_max (7,)) -> Z (k, 14).

    Moves each lane's release joint velocities v_r by the damped minimum-norm Gauss-Newton step that
    cancels its SIMULATED miss, with the Jacobian d hit / d v_r (2, 7) of the drag flight predictor
    (forward mode through mjxdart.flight's RK4 scan: 7 tangents, cheap; the contact-rich MJX rollout
    is not differentiated). The release configuration stays put (its box, range and ramp room), the
    speeds stay within v_max. `scale` shortens the step of lanes whose last step made things worse.
    """

    def step(z, board, dm, miss, scale, v_max):
        q, v = z[:7], z[7:]
        J = jax.jacfwd(lambda v: _predicted_hit(chain, body, dm, board, q, v))(v)  # (2, 7) m per rad/s
        JJ = J @ J.T
        dv = -J.T @ jnp.linalg.solve(JJ + 1e-6 * jnp.trace(JJ) * jnp.eye(2, dtype=J.dtype), miss)
        return jnp.concatenate([q, jnp.clip(v + scale * dv, -v_max, v_max)])

    return jax.jit(jax.vmap(step, in_axes=(0, None, None, 0, 0, None)))


def _refine_gauss_newton(options, params_k, results, boards, sim, gn_step, board_j, drag, v_max, stats, progress):
    """Closed loop on the full simulation for all k lanes at once: each lane takes a Gauss-Newton step
    on its simulated miss (make_gauss_newton_step), all lanes are re-simulated in one batch, a lane that
    got worse goes back to its best and halves its step. Stops when a lane without servo saturation or
    recontact is within options.tol (or after refine_iterations). Returns the best (params_k, results,
    error (k,))."""
    take = lambda m, a, b: jax.tree.map(lambda x, y: jnp.where(m.reshape(m.shape + (1,) * (x.ndim - 1)), x, y), a, b)  # noqa: E731
    best_p, best_r = params_k, results
    best_err = np.asarray(results.error)
    scale = jnp.ones(best_err.shape[0], params_k.v_release.dtype)
    for it in range(options.refine_iterations):
        # Done once a lane the search would pick (no servo saturation, no recontact) is within tol.
        clean = ~np.asarray(best_r.torque_saturated) & ~np.asarray(best_r.contact_after_release)
        if not np.isfinite(best_err).any() or np.where(clean, best_err, np.inf).min() < options.tol:
            break
        valid = np.asarray(best_r.valid)
        miss = jnp.where(jnp.asarray(valid)[:, None], best_r.hit_board, 0.0).astype(params_k.v_release.dtype)
        Z = jnp.concatenate([best_p.q_release, best_p.v_release], axis=1)
        Zn = gn_step(Z, board_j, drag, miss, scale, jnp.asarray(v_max, Z.dtype))
        trial = best_p.replace(q_release=Zn[:, :7], v_release=Zn[:, 7:])
        res = sim(trial, boards)
        stats["rollouts"] += len(best_err)
        err = np.asarray(res.error)
        better = valid & (err < best_err)
        m = jnp.asarray(better)
        best_p, best_r = take(m, trial, best_p), take(m, res, best_r)
        best_err = np.where(better, err, best_err)
        scale = jnp.where(m, jnp.minimum(scale * 1.5, 1.0), scale * 0.5)
        progress(f"refine {it + 1}: lane errors {np.round(best_err * 1e3, 1)} mm")
    return best_p, best_r, best_err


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
    overrides = dict(
        a_max=rollout.torque_limited_acceleration(scene, limits, margin=options.accel_margin),
        ramp_factor=float(trajectory.RAMP_TIME_FACTOR[options.kind]),
        t_coast=options.coast(),
    )
    if options.ramp_torque is not None:
        overrides["ramp_torque"] = float(options.ramp_torque) * np.asarray(limits.torque, float)
    if options.kind == "ballistic":  # release states whose gripper can follow the free dart
        overrides["coast_accel"] = overrides["a_max"]
    if options.speed_limit is not None:
        overrides["v_max"] = np.full(7, float(options.speed_limit))
    if options.bb_min is not None:
        overrides["bb_min"] = np.asarray(options.bb_min, float)
    if options.bb_max is not None:
        overrides["bb_max"] = np.asarray(options.bb_max, float)
    problem = release.ReleaseProblem.from_limits(limits, **overrides)
    problem_j = jax.tree.map(jnp.asarray, problem)
    plan_limits = limits.replace(velocity=np.asarray(problem.v_max))
    board_j = jax.tree.map(jnp.asarray, board)
    stats = dict(rollouts=0, nlp_solves=0, method=options.method)

    # 1. Release NLP over many starts (vacuum flight, aim at the bull).
    solver = _cached(("solver", str(scene.path)), lambda: release.make_solver(chain, body))
    target0 = release.ReleaseTarget(board_j, jnp.zeros(2))
    res = solver(problem_j, target0, release.starts(key, problem_j, chain, target0, options.n_starts))
    stats["nlp_solves"] += options.n_starts
    mv = np.nan_to_num(np.asarray(res.max_violation), nan=np.inf)
    feasible = np.nonzero(mv <= 1e-5)[0]
    progress(f"release NLP: {options.n_starts} starts, {len(feasible) / options.n_starts:.1%} feasible")
    k = options.candidates
    if len(feasible):
        order = feasible[np.argsort(np.asarray(res.cost)[feasible])]
    else:
        order = np.argsort(mv)
        progress(
            f"release NLP: no start feasible; smallest violation {mv[order[0]]:.3g}: simulating the least violating"
        )
    # k lanes: the cheapest feasible states, then the least violating others (repeats only if n < k).
    rest = np.argsort(mv)
    order = np.concatenate([order, rest[~np.isin(rest, order)]])
    idx = np.resize(order[:k], k)
    Z = res.z[idx]

    # 2. Drag aim-off of every candidate (Gauss-Newton retargeting, batched).
    retarget = _cached(("retarget", str(scene.path)), lambda: release.make_retargeter(chain, body, batched=True))
    dragged_fn = _cached(("dragged", str(scene.path)), lambda: jax.jit(jax.vmap(
        lambda z, b, dm: _predicted_hit(chain, body, dm, b, z[:7], z[7:]), in_axes=(0, None, None))))  # fmt: skip
    dragged = lambda Z: dragged_fn(Z, board_j, drag)  # noqa: E731
    gn_step = _cached(("gn", str(scene.path)), lambda: make_gauss_newton_step(chain, body))
    aims = jnp.zeros((k, 2))
    for _ in range(6):
        miss = dragged(Z)
        aims = aims - miss
        Z = retarget(problem_j, board_j, aims, Z).z
    ev = retarget(problem_j, board_j, aims, Z)
    progress(f"drag aim-off: predicted misses {np.round(np.linalg.norm(np.asarray(dragged(Z)), axis=1) * 1e3, 2)} mm")

    # 3. Ramps for every candidate, then all simulated in one batch (common horizon). With `shape`, the
    #    whole throw (release state and ramp durations) is moved until the planned ramp keeps the joint
    #    range, the speeds and the inverse-dynamics torques, with its hit on the aim point.
    widen = lambda tree: jax.tree.map(lambda x: jnp.broadcast_to(x, (k,) + jnp.shape(x)), tree)  # noqa: E731
    boards = widen(board_j)
    fit = None
    if options.shape:
        scfg = shaping.ShapingConfig(kind=options.kind, t_coast=options.coast())
        shaper = _cached(("shaper", str(scene.path), scfg), lambda: shaping.make_shaper(scene, chain, body, scfg))
        slim = shaping.ShapingLimits.from_problem(problem, limits.torque)
        params_k = shaping.start_params(Z, problem.a_max, scfg)
        for _ in range(2):  # shaping moves the release state: re-aim against the drag predictor
            shaped = shaper(params_k, slim, boards, aims)
            params_k = shaped.params
            miss = dragged(jnp.concatenate([params_k.q_release, params_k.v_release], axis=1))
            aims = aims - miss
        progress(
            f"shaping: {int(np.sum(np.asarray(shaped.feasible)))}/{k} within every limit; worst torque "
            f"{np.round(np.asarray(shaped.worst['torque']), 1)} %, joint range {np.round(np.asarray(shaped.worst['position']), 1)} cm-rad over"
        )
        lanes = [_lane(params_k, j) for j in range(k)]
        plans = [(p, rollout.ramp_limit_report(scene, p, plan_limits, options.kind)) for p in lanes]
    else:
        fit = tuple(float(x) for x in limits.position) if options.kind == "smooth" else None
        # The ramps start from the accelerations the NLP's ramp-room rows assumed for each state.
        ramp_steps = dict(start=1.0, growth=1.05, tries=8) if options.ramp_torque is not None else {}
        accel_fn = _cached(("ramp_accel", str(scene.path)), lambda: jax.jit(jax.vmap(
            lambda p, z: release.ramp_accel(p, chain, z[:7], z[7:]), in_axes=(None, 0))))  # fmt: skip
        accel = accel_fn(problem_j, Z)
        plans = [rollout.plan_ramp_times(scene, np.asarray(Z[j, :7]), np.asarray(Z[j, 7:]), plan_limits, options.kind,
                                         t_coast=options.coast(), a_max=np.asarray(accel[j]), position_limit=fit,
                                         **ramp_steps)
                 for j in range(k)]  # fmt: skip
        params_k = jax.tree.map(lambda *xs: jnp.stack(xs), *[p for p, _ in plans])
    Z = jnp.concatenate([params_k.q_release, params_k.v_release], axis=1)
    # The horizon is rounded up to 0.1 s so that new targets mostly reuse the compiled rollout.
    horizon = max(float(trajectory.release_clear_time(p, options.kind)) for p, _ in plans)
    cfg = rollout_config(float(np.ceil(horizon / 0.1) * 0.1), options.kind, scene.timestep, position_limit=fit)
    sim_fn = _cached(("sim", str(scene.path), cfg), lambda: rollout.throw_program(scene, chain, cfg))
    sim = lambda p, b: sim_fn(p, b, drag)  # noqa: E731
    results = sim(params_k, boards)
    stats["rollouts"] += k
    err = np.asarray(results.error)
    clean = np.array([not r.violated for _, r in plans]) & ~np.asarray(results.torque_saturated)
    score = np.where(clean, err, err + 10.0)  # prefer throws that keep every limit
    j = int(np.argmin(score))
    progress(f"{k} candidate throws simulated: errors {np.round(err * 1e3, 1)} mm; limit-clean {clean.astype(int)}; best #{j}")
    rep = plans[j][1]
    params = _lane(params_k, j)
    result = _lane(results, j)
    aim = aims[j]
    z = Z[j]
    feasible_j = bool(np.asarray(ev.max_violation)[j] <= 1e-5)
    best = (float(result.error), params, result, z, rep, aim)

    # 4. Closed loop on the full simulation, every lane at once.
    if options.method == "gauss-newton":
        params_k, results, err = _refine_gauss_newton(options, params_k, results, boards, sim, gn_step, board_j, drag,
                                                      problem_j.v_max, stats, progress)  # fmt: skip
        reps = [rollout.ramp_limit_report(scene, _lane(params_k, i), plan_limits, options.kind, fit) for i in range(k)]
        clean = (np.array([not r.violated for r in reps]) & ~np.asarray(results.torque_saturated)
                 & ~np.asarray(results.contact_after_release))  # fmt: skip
        j = int(np.argmin(np.where(clean, err, err + 10.0)))
        params, result = _lane(params_k, j), _lane(results, j)
        z = jnp.concatenate([params.q_release, params.v_release])
        feasible_j = bool(np.asarray(ev.max_violation)[j] <= 1e-5)  # the lane's NLP start
        best = (float(result.error), params, result, z, reps[j], aims[j])
        progress(f"closed loop: lane errors {np.round(err * 1e3, 1)} mm; clean (limits, no saturation, no "
                 f"recontact) {clean.astype(int)}; best #{j}")
    for it in range(options.refine_iterations if options.method == "aim-off" else 0):
        if not bool(result.valid) or float(result.error) < options.tol:
            break
        aim = aim - result.hit_board.astype(aim.dtype)
        if options.shape:
            one = _lane(shaper(widen(params), slim, boards, widen(aim)), 0)
            params = one.params
            z = jnp.concatenate([params.q_release, params.v_release])
        else:
            one = _lane(retarget(problem_j, board_j, widen(aim), widen(z)), 0)
            if float(one.max_violation) > 1e-4:
                progress(f"refine {it + 1}: the NLP cannot move the aim point (violation {float(one.max_violation):.2g})")
                break
            z = one.z
            params = params.replace(q_release=z[:7], v_release=z[7:])
        result = _lane(sim(widen(params), boards), 0)
        stats["rollouts"] += 1
        progress(f"refine {it + 1}: error {float(result.error) * 1e3:.1f} mm")
        if float(result.error) < best[0]:
            best = (float(result.error), params, result, z, rollout.ramp_limit_report(scene, params, plan_limits,
                                                                                      options.kind, fit), aim)  # fmt: skip
    _, params, result, z, rep, aim = best
    hit_pred = dragged(jnp.broadcast_to(z, (k, 14)))[0]
    sol = release.ReleaseSolution(
        status="feasible" if feasible_j else "infeasible",
        q=np.asarray(z[:7], float),
        v=np.asarray(z[7:], float),
        cost=float(jnp.sum(z[7:] ** 2)),
        violations={},
        binding=(),
        hit_board=np.asarray(hit_pred),
        time=0.0,
        drag_hit_board=np.asarray(hit_pred),
        aim=np.asarray(aim),
        feasible_fraction=len(feasible) / options.n_starts,
        n_starts=options.n_starts,
        message="",
    )
    stats["nlp_status"] = sol.status
    best = (best[0], params, result, sol, rep, aim)
    _, params, result, sol, rep, aim = best
    plan = trajectory.make_plan(params, cfg.trajectory, chain=chain)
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
        position_limit=fit,
        sim_batch=k,
    )
    return throw_plan, result, stats
