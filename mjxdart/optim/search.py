"""From a board pose to a verified throw: release NLP, ramp, full MJX rollout, closed-loop refinement.

`solve_throw` runs the pipeline:
  1. release state by the batched Eq. (2) solver with the drag-aware aim-off (mjxdart.planning.release), or,
     for a board sweep's next target, an earlier target's feasible states retargeted (`warm_states`);
  2. the shortest ramp of the chosen kind that keeps the preset's limits, every candidate at once
     (mjxdart.physics.rollout.plan_ramp_times_batched), starting from the accelerations the NLP's ramp-room
     rows assumed;
  3. the full throw of every candidate in MJX, one batch (grasp, WSG release, drag, board crossing);
  4. refinement against the SIMULATED hit, all candidates at once:
     * 'gauss-newton': each candidate's release joint velocities take the damped
       minimum-norm Gauss-Newton step that cancels its simulated miss, with the Jacobian of the
       differentiable drag flight predictor (forward mode through the RK4 flight; the contact-rich
       MJX rollout itself is not differentiated: its release is where contact breaks gradients), and
       all candidates are re-simulated in one batch; a candidate that got worse returns to its best
       and halves its step; the loop ends at a clean lane within tol, or when the best lane the
       pick would keep (clean, within ACCEPT_ERROR) stops gaining (stall_iterations). It corrects
       what the predictor leaves out (release dynamics, tracking error, drag during the grasp) as
       long as that part changes slowly with the release velocity.
       The steps are limit-aware: a joint whose planned ramp is over a torque or range limit is
       slowed (a trapezoid ramp's torque and travel both grow with its speed) and joints near a
       limit are kept out of the correction, the hit carried by the joints with room (the weighted
       least-change step of make_gauss_newton_step); "worse" counts the limit excess too. Without
       it the loop converges on throws just over a limit, which saturate in C MuJoCo. Lanes farther
       than LIMIT_AWARE_WITHIN take the plain step.
     * 'aim-off': the best candidate alone; the NLP's aim point is moved by the simulated miss and the
       NLP re-solved warm (a fixed-point iteration; slower and it stops when the NLP cannot follow).
     * 'cmaes': CMA-ES (mjxdart.optim.cmaes) over full MJX rollouts, no derivatives at all: the best
       candidates each run their own search over (release joint velocities, gripper-open time), one
       population member per rollout, all populations in one batch of the same width as the
       candidates (so the compiled rollout is reused). Fitness: simulated error plus a penalty for
       servo saturation, finger recontact or a planned ramp beyond a limit (rollout.batched_limit_excess;
       the Gauss-Newton step sees only the last, through the plan, not what the rollout does).
     * 'auto' (default): Gauss-Newton first (fast where the predictor's Jacobian is right), then
       CMA-ES from its lanes when no lane without saturation, recontact or a planned ramp beyond a
       limit reached tol. (The Gauss-Newton loop alone can end on a torque-saturating throw that
       CMA-ES then turns into a clean one; which of the two a board gets can be decided by float
       rounding.)
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from mjxdart.modes import CLOSED_LOOP_METHODS, METHODS, Method, TrajectoryKind
from mjxdart.optim import cmaes
from mjxdart.physics import board as board_mod
from mjxdart.physics import drag as drag_mod
from mjxdart.physics import flight, kinematics, rollout
from mjxdart.physics import scene as scene_mod
from mjxdart.planning import nlp_processes, release, shaping, trajectory
from mjxdart.planning.limits import JointLimits
from mjxdart.runtime.precision import precise

GRID_BUCKET = 1.0  # s: the rollout program's static time grid is a multiple of this; the horizon each
#   target needs is a traced argument (rollout.simulate_throw's n_steps), so new targets reuse the
#   compiled program. (With static horizons rounded to 0.2 s, an H200 run's second target spent
#   ~29 s compiling a new bucket: docs/history-benchmarks-1ms.md.)
CMA_POPSIZE = 8  # population of each CMA-ES lane (rollouts per lane and generation)
CMA_OPEN_LEAD_UNIT = 0.01  # s of gripper-open time per CMA-ES search unit (velocities: 1 rad/s per unit)
ROBUST_LANES = 4  # SearchOptions.lanes_within_tol of a search whose throw is hardened afterwards
STALL_GAIN = 0.1  # the share of its error the best accepted lane must lose within stall_iterations
CMA_PENALTY = 0.05  # m added to the fitness of a throw with servo saturation, recontact or a ramp beyond a limit


@dataclasses.dataclass(frozen=True)
class SearchOptions:
    """Settings of `solve_throw` (host, static).

    Attributes:
      n_starts: release-NLP multi-starts. More starts find more feasible release states (fewer
        searches end on a saturated or violating lane) for a proportionally longer NLP solve
        (benchmarks/release_nlp.csv).
      candidates: lanes: the cheapest feasible release states (then the least violating starts)
        carried through aim-off, ramps, one batched rollout and the closed loop side by side. Which
        starts come out feasible changes with the machine's float rounding, and the closed loop can
        turn a least violating start into a clean throw, so more lanes make a search less fragile;
        each costs one more throw per rollout.
      refine_iterations: closed-loop corrections against the full simulation.
      tol: stop when the simulated radial error is below this, m.
      lanes_within_tol: ... of this many clean lanes (at most `candidates`; 1: the best lane; the Gauss-Newton loop's stall
        test then watches the n-th best accepted lane, and 'auto' goes on to CMA-ES while fewer are
        within tol). Robust hardening asks for ROBUST_LANES (throw/sweep --robust-*): its screen
        (robust.screen) ranks the accurate clean lanes under the noise, and a search that stops at
        its first clean lane within tol leaves it one or two to compare.
      stall_iterations: the Gauss-Newton loop also stops once its best accepted lane (clean, within
        ACCEPT_ERROR: what solve_throw would keep) has not gained STALL_GAIN in this many iterations
        (0: off): such a lane creeps while the lanes that do converge are the ones the pick rejects.
      warm_accept: a warm-started solve (solve_throw's warm_states) whose best simulated error is above
        this, m, is thrown away and the target solved again from the multi-start NLP.
      warm_needs_clean: ... and so is one whose throw is flagged or over a limit (is_clean), so that a
        board warm-started from a saturated neighbour does not keep a saturated throw.
      kind: trajectory kind (mjxdart.planning.trajectory.KINDS; 'unloaded', the default, moves the dart point as a
        free dart while the pads open; 'ballistic' releases without finger recontact).
      method: refinement method (METHODS; see the module docstring).
      cma_generations: CMA-ES generations ('cmaes'; 'auto' after its Gauss-Newton iterations); None:
        refine_iterations. Each generation is one batched rollout of `candidates` throws.
      speed_limit: overrides the preset's joint-speed bound for the NLP (rad/s; None keeps it). The
        paper's Eq. (2) is infeasible at its 5 rad/s for this arm (limits.PRESETS, docs/).
      accel_margin: ramp-room accelerations = margin * torque / M_ii (see torque_limited_acceleration).
      bb_min, bb_max: release box, m (None: the paper's [0.125, -1.5, 0.4]..[0.5, 0, 0.875]). The
        default is open (the whole front workspace): the paper's box plus ramp room is feasible too,
        but for ~3x fewer starts.
      ramp_torque: None, or the share of the preset's torque limits the NLP's ramp-room rows may
        spend after gravity (ReleaseProblem.ramp_torque: per-configuration accelerations, torque left
        after gravity at the release configuration and both ramp ends, over the link inertia plus
        the integrator's implicit servo damping, kinematics.ArmChain.inertia_diag); None uses the
        constant accelerations of accel_margin. The servo feed-forward carries that damping
        (trajectory.servo_torque), so the share left over is for the coupling terms the rows ignore.
      t_coast: constant-velocity segment around the release, s (None: trajectory.DEFAULT_T_COAST of
        the kind); the NLP's ramp-room rows and the ramps use the same value.
      physics_substeps: physics steps per control period in every rollout of the search
        (rollout.RolloutConfig.physics_substeps): the command series keeps the scene's 1 ms control
        period and each row is held over this many steps of 1 ms / physics_substeps. The default, 8
        (1/8 ms) with the 'unloaded' kind, is the search whose plans pass mjxdart.reference.convergence's check
        inside the arm's envelope; 1 searches the 1 ms model, whose loaded release the converged
        physics does not share. The cost of a rollout grows with it.
      check_lanes: after the closed loop, the converged-physics check (mjxdart.reference.convergence, C MuJoCo
        float64, ~1-3 s a lane) runs on up to this many of the clean lanes within ACCEPT_ERROR, most
        accurate first, and the first that passes it is kept (0: off; the kept lane is then the most
        accurate clean one, as the check after the search may flag): a lane clean at the search's
        step can still land far off in the converged physics.
      pad_pick: with check_lanes, every one of those lanes is checked with the pad-sensitivity replay
        too (4 ms pad contacts instead of 2 ms, convergence.check_plan's pad_sensitivity) and the
        converged lane whose worse miss over the two pad models is smallest is kept
        (convergence.worst_pad_miss_m): the throw that a gripper with other pads still lands. False:
        the first converged lane (fewer replays, ~1-3 s a lane on a CPU).
      pad_screen: with pad_pick, the lanes to check are chosen by one more batched MJX rollout of
        every lane with the 4 ms pads (convergence.SOFT_PAD_TIME_CONSTANT_S) at the search's step:
        the check_lanes clean lanes within ACCEPT_ERROR whose worse MJX miss over the two pad
        models is smallest, instead of the most accurate ones. One rollout more per target and one
        more compile per process; the bundled scene only (another scene is not screened).
      verbose: progress lines carry every lane's error (and limit excess) array; without it one
        line per stage gives the best lane and how many lanes are within ACCEPT_ERROR and clean.
      unload_torque: ('unloaded' kind) the share of the torque limits the release NLP lets the unloaded
        coast take at the release instant (ReleaseProblem.coast_unload); None: no such rows.
      shape: move every candidate (release state and ramp durations) by mjxdart.planning.shaping until its
        planned ramp keeps the joint range, speeds and inverse-dynamics torques, hit on the aim; the
        closed loop then re-aims by re-shaping. False: the older fixed ramp lengthening
        (rollout.plan_ramp_times) and NLP retargeting.
    """

    n_starts: int = 512
    candidates: int = 16
    refine_iterations: int = 12
    tol: float = 1e-3
    lanes_within_tol: int = 1
    stall_iterations: int = 3
    warm_accept: float = 5e-3
    warm_needs_clean: bool = True
    kind: TrajectoryKind = "unloaded"
    method: Method = "auto"
    speed_limit: float | None = 6.5
    accel_margin: float = 1.2
    bb_min: tuple | None = (-0.5, -1.5, 0.3)
    bb_max: tuple | None = (1.2, 0.8, 2.0)
    ramp_torque: float | None = 0.95
    t_coast: float | None = None
    shape: bool = False
    cma_generations: int | None = None
    physics_substeps: int = 8
    unload_torque: float | None = 0.9
    check_lanes: int = 4
    pad_pick: bool = True
    pad_screen: bool = False
    verbose: bool = False

    def __post_init__(self):
        def bad(name, allowed):
            raise ValueError(f"SearchOptions.{name}: {getattr(self, name)!r}, allowed {allowed}")

        for name, lo in (("n_starts", 1), ("candidates", 1), ("refine_iterations", 0), ("lanes_within_tol", 1),
                         ("stall_iterations", 0), ("check_lanes", 0)):  # fmt: skip
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < lo:
                bad(name, f"an integer >= {lo}")
        if not isinstance(self.physics_substeps, int) or not 1 <= self.physics_substeps <= 256:
            bad("physics_substeps", "an integer 1 .. 256")
        for name in ("warm_needs_clean", "shape", "pad_pick", "pad_screen", "verbose"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                bad(name, "True or False")
        if self.cma_generations is not None and (not isinstance(self.cma_generations, int) or self.cma_generations < 1):
            bad("cma_generations", "None or an integer >= 1")
        if self.kind not in trajectory.KINDS:
            bad("kind", ", ".join(trajectory.KINDS))
        if self.method not in METHODS:
            bad("method", ", ".join(METHODS))
        for name in ("tol", "warm_accept", "accel_margin"):
            if not float(getattr(self, name)) > 0.0:
                bad(name, "a number > 0")
        for name in ("speed_limit", "ramp_torque", "unload_torque"):
            v = getattr(self, name)
            if v is not None and not float(v) > 0.0:
                bad(name, "None or a number > 0")
        if self.t_coast is not None and not float(self.t_coast) >= 0.0:
            bad("t_coast", "None or a number >= 0 (s)")
        for name in ("bb_min", "bb_max"):
            v = getattr(self, name)
            if v is not None and len(tuple(v)) != 3:
                bad(name, "None or 3 numbers (m)")

    def generations(self) -> int:
        """CMA-ES generations in use."""
        return int(self.refine_iterations if self.cma_generations is None else self.cma_generations)

    def coast(self) -> float:
        """The coast duration in use, s."""
        if self.kind not in trajectory.COAST_KINDS:
            return 0.0
        return float(trajectory.DEFAULT_T_COAST[self.kind] if self.t_coast is None else self.t_coast)


@dataclasses.dataclass(frozen=True)
class ThrowPlan:
    """Everything needed to replay a throw (host values; serialised by mjxdart.io.plan_io)."""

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
    grid_steps: int | None = None  # static grid of that rollout's program when `steps` was its dynamic
    #   horizon (rollout.throw_program(dynamic_horizon=True)); None: a static scan of `steps`
    physics_substeps: int = 1  # physics steps per control period (dt) of the rollout that produced the result


def rollout_config(
    clear_time: float, kind: str, dt: float, record: bool = False, position_limit=None, physics_substeps: int = 1
) -> rollout.RolloutConfig:
    """Full-scene horizon: the ramp up and release segments (`trajectory.release_clear_time`, s), then
    0.04 s (ballistic: the dart has already slid out of the jaws) or 0.12 s for the fingers to clear."""
    tail = 0.04 if kind == "ballistic" else 0.12
    steps = int(np.ceil((0.02 + clear_time + tail) / dt))
    traj = trajectory.TrajectoryConfig(kind=kind, dt=dt, steps=steps, position_limit=position_limit)
    return rollout.RolloutConfig(trajectory=traj, record=record, physics_substeps=physics_substeps)


_COMPILED: dict = {}


def grid_config(cfg: rollout.RolloutConfig) -> rollout.RolloutConfig:
    """cfg with its time grid (trajectory.steps) rounded up to a multiple of GRID_BUCKET s."""
    per = int(round(GRID_BUCKET / cfg.trajectory.dt))
    steps = int(np.ceil(cfg.trajectory.steps / per)) * per
    return dataclasses.replace(cfg, trajectory=dataclasses.replace(cfg.trajectory, steps=steps))


def _lane(tree, i):
    """Lane i of a batched pytree."""
    return jax.tree.map(lambda x: x[i], tree)


def _cached(key, build):
    """Jitted functions live across solve_throw calls, so a new target does not recompile."""
    if key not in _COMPILED:
        _COMPILED[key] = build()
    return _COMPILED[key]


def _take(mask, a, b):
    """Lane-wise choice between two batched pytrees: a where mask (k,) else b."""
    return jax.tree.map(lambda x, y: jnp.where(mask.reshape(mask.shape + (1,) * (x.ndim - 1)), x, y), a, b)


def _cma_sigma(gn_step, Z, board_j, drag, hit_board, v_max) -> np.ndarray:
    """(m,) initial CMA-ES step sizes, rad/s: half the velocity change of the Gauss-Newton step on each
    lane's miss (the scale at which the hit moves by the miss), within [1e-3, 0.2]."""
    dtype = Z.dtype
    miss = jnp.where(jnp.isfinite(hit_board), hit_board, 0.0).astype(dtype)
    Zn = gn_step(Z, board_j, drag, miss, jnp.ones(Z.shape[0], dtype), jnp.asarray(v_max, dtype))
    dv = np.linalg.norm(np.asarray(Zn[:, 7:] - Z[:, 7:]), axis=1)
    return np.clip(0.5 * np.nan_to_num(dv, nan=0.2), 1e-3, 0.2)


def _predicted_hit(chain, body, drag, board, q, v) -> jax.Array:
    """(2,) board-frame hit, m, of the drag flight from the rigid release state (q, v) (one throw)."""
    return flight.simulate_flight(body, drag, board, kinematics.dart_release_state(chain, q, v)).hit_board


LIMIT_USE_TARGET = 0.99  # the closed loop slows a joint whose planned ramp uses more of a limit than this
LIMIT_SHRINK_GAIN = 1.5  # x the first-order speed cut (a ramp's limit use is partly fixed: q_r, gravity)
LIMIT_STIFFNESS = 100.0  # how much less a joint near its limits (use 0.9 -> 1) moves in the miss's step
LIMIT_MERIT = 0.1  # m of error per unit of summed limit excess in the loop's accept rule (1 % ~ 1 mm)
LIMIT_AWARE_WITHIN = 0.05  # m: lanes farther off take the plain step (first the hit, then the limits)


def make_gauss_newton_step(chain: kinematics.ArmChain, body: flight.DartBody):
    """jit(vmap) step (Z (k, 14), board, drag, miss (k, 2) m, scale (k,), v_max (7,), use (k, 7) or
    None) -> Z (k, 14).

    Moves each lane's release joint velocities v_r by the damped minimum-norm Gauss-Newton step that
    cancels its SIMULATED miss, with the Jacobian d hit / d v_r (2, 7) of the drag flight predictor
    (forward mode through mjxdart.physics.flight's RK4 scan: 7 tangents, cheap; the contact-rich MJX rollout
    is not differentiated). The release configuration stays put (its box, range and ramp room), the
    speeds stay within v_max. `scale` shortens the step of lanes whose last step made things worse.

    `use`: each joint's largest limit ratio over its planned ramp (rollout.batched_joint_use). Where
    given, the step is the weighted least-change step that still cancels the miss to first order:
    minimise sum_j w_j (dv_j - d_j)^2 subject to J dv = -miss, where d_j slows a joint above
    LIMIT_USE_TARGET in proportion to its excess (a trapezoid ramp's torque and travel both grow with
    v_j) and w_j = 1 + LIMIT_STIFFNESS (use_j - 0.9) / 0.1 (clipped) keeps joints near a limit out of
    the correction: the speed a limited joint gives up moves to joints with room, keeping the hit.
    With use = 0 it is the plain minimum-norm step.
    """

    def step(z, board, dm, miss, scale, v_max, use):
        q, v = z[:7], z[7:]
        J = jax.jacfwd(lambda v: _predicted_hit(chain, body, dm, board, q, v))(v)  # (2, 7) m per rad/s
        d = -LIMIT_SHRINK_GAIN * v * jnp.maximum(use - LIMIT_USE_TARGET, 0.0) / jnp.maximum(use, 1e-6)
        w_inv = 1.0 / (1.0 + LIMIT_STIFFNESS * jnp.clip((use - 0.9) / 0.1, 0.0, 1.0))
        JW = J * w_inv  # J W^-1
        A = JW @ J.T
        dv = d + JW.T @ jnp.linalg.solve(A + 1e-6 * jnp.trace(A) * jnp.eye(2, dtype=J.dtype), -miss - J @ d)
        return jnp.concatenate([q, jnp.clip(v + scale * dv, -v_max, v_max)])

    batched = jax.jit(jax.vmap(step, in_axes=(0, None, None, 0, 0, None, 0)))

    def gauss_newton_step(Z, board, dm, miss, scale, v_max, use=None):
        use = jnp.zeros(Z.shape[:1] + (7,), Z.dtype) if use is None else jnp.asarray(use, Z.dtype)
        return batched(Z, board, dm, miss, scale, v_max, use)

    return gauss_newton_step


def _limit_excess(use) -> np.ndarray:
    """(k,) summed excess of each lane's joint limit use (k, 7) over 1; 0 = within every limit."""
    return np.sum(np.maximum(np.asarray(use, np.float64) - 1.0, 0.0), axis=1)


def _healthy_batch(params_k, valid: np.ndarray):
    """params_k with every lane not in `valid` (k,) (the closed loop's retired lanes: no valid throw,
    or a trial that did not reach the board) replaced by the first lane in it. Such lanes take no step
    in the closed loop and their re-simulation is discarded, so a live lane's copy costs what a live
    lane costs. (Written for NaN lanes, which kept MJX's vmapped solver at its iteration caps for the
    whole batch: one made an 8-lane call 3.3x slower on the CPU. The rollout now restarts a diverged
    lane itself, rollout.RolloutConfig.restart_diverged; the copy still spares the batch a retired
    lane's finite but far-off trial.)"""
    if valid.all() or not valid.any():
        return params_k
    j = int(np.argmax(valid))
    donor = jax.tree.map(lambda x: jnp.broadcast_to(x[j], x.shape), params_k)
    return _take(jnp.asarray(valid), params_k, donor)


def _loop_clean(results, use) -> np.ndarray:
    """(k,) lanes the closed loop counts as clean: no servo saturation, no recontact, the planned ramp
    within every limit (use: (k, 7) joint limit use)."""
    return ~np.asarray(results.torque_saturated) & ~np.asarray(results.contact_after_release) & (_limit_excess(use) == 0)


def _accepted_error(clean: np.ndarray, err: np.ndarray, n: int = 1) -> float:
    """The n-th smallest error (m) of the clean lanes within ACCEPT_ERROR; inf if there are fewer."""
    return float(np.sort(np.where(clean & (err <= ACCEPT_ERROR), err, np.inf))[n - 1])


def lane_summary(err_m, clean=None, verbose: bool = False, name: str = "lanes") -> str:
    """One progress phrase for k lanes' errors err_m (k,) m and, if given, their clean flags (k,):
    "best 0.4 mm (#3), 5 of 16 lanes within 5 mm and clean"; with `verbose` the per-lane errors in mm
    follow. Non-finite errors (lanes that never reached the board) count as outside."""
    err = np.asarray(err_m, np.float64).reshape(-1) * 1e3
    finite = np.isfinite(err)
    ok = finite & (err <= ACCEPT_ERROR * 1e3)
    if clean is not None:
        ok &= np.asarray(clean, bool).reshape(-1)
    best = f"best {np.min(err[finite]):.1f} mm (#{int(np.flatnonzero(finite)[np.argmin(err[finite])])})" if finite.any() else "no lane reached the board"
    out = f"{best}, {int(ok.sum())} of {len(err)} {name} within {ACCEPT_ERROR * 1e3:g} mm" + (" and clean" if clean is not None else "")
    if verbose:
        out += f"; per lane {np.array2string(np.round(err, 1), max_line_width=1 << 20)} mm"
    return out


def _nth(n: int) -> str:
    """'best ' (n = 1) or 'n-th best ' for progress lines."""
    return "best " if n == 1 else f"{n}-th best "


@dataclasses.dataclass(frozen=True)
class LoopSetup:
    """What a closed loop (_refine_gauss_newton, _refine_cmaes) holds fixed over its iterations.

    options: the SearchOptions in force; boards: the k lanes' boards as `sim` takes them (or None);
    sim: (params_k, boards) -> rollout results of k lanes (hit_board (k, 2) m, error (k,) m, valid,
    torque_saturated, ...); gn_step: make_gauss_newton_step's step (Z, board, drag, miss, scale,
    v_max, use) -> Z'; board_j, drag: the board pose and drag model the step linearises; v_max (7,)
    rad/s: the release speed bound; stats: counters the loop adds to ("rollouts"); progress: a
    callable taking one line."""

    options: SearchOptions
    boards: object
    sim: Callable
    gn_step: Callable
    board_j: object
    drag: object
    v_max: jax.Array | np.ndarray
    stats: dict
    progress: Callable[[str], None] = print


def _refine_gauss_newton(setup: LoopSetup, params_k, results, joint_use=None):
    """Closed loop on the full simulation for all k lanes at once: each lane takes a Gauss-Newton step
    on its simulated miss (make_gauss_newton_step), all lanes are re-simulated in one batch, a lane that
    got worse goes back to its best and halves its step, a lane whose trial does not reach the board
    (diverged, no crossing) is retired (keeps its best, re-simulated as a copy of a live lane). Stops
    when options.lanes_within_tol lanes without servo saturation or recontact are within options.tol (or after
    refine_iterations, when every lane is retired, or when the best accepted lane stalls:
    SearchOptions.stall_iterations).

    joint_use: None, or params_k -> (k, 7) each joint's limit use over its planned ramp
    (rollout.batched_joint_use). Where given, the steps of lanes within LIMIT_AWARE_WITHIN also slow
    the joints over a limit (moving their share of the hit to joints with room), "worse" means a
    larger error + LIMIT_MERIT x the summed limit excess, and the loop stops only at a lane that is
    also within every limit. Returns the best (params_k, results, error (k,))."""
    options, sim, gn_step, board_j, drag = setup.options, setup.sim, setup.gn_step, setup.board_j, setup.drag
    boards, v_max, stats, progress = setup.boards, setup.v_max, setup.stats, setup.progress
    best_p, best_r = params_k, results
    best_err = np.asarray(results.error)
    k = best_err.shape[0]
    best_use = np.zeros((k, 7)) if joint_use is None else np.asarray(joint_use(params_k))
    merit = lambda err, use: err + LIMIT_MERIT * _limit_excess(use)  # noqa: E731
    best_f = merit(best_err, best_use)
    scale = jnp.ones(k, params_k.v_release.dtype)
    # Lanes still stepping: a lane whose trial does not reach the board (diverged, or no crossing) is
    # retired, as are lanes that never had a valid throw. A trial that diverges tends to diverge again
    # (a far lane's step is huge; halving it keeps it far), and one such lane keeps MJX's vmapped
    # solver at its iteration caps for the whole batch (H200, 32 lanes: 0.47 s -> 1.47 s a call).
    alive = np.asarray(results.valid).copy()
    clean = _loop_clean(best_r, best_use)
    n = min(options.lanes_within_tol, k)  # no more lanes than there are
    accepted = [_accepted_error(clean, best_err, n)]  # the n-th best accepted lane's error (inf: none) before each iteration
    for it in range(options.refine_iterations):
        # Done once n lanes the search would pick (no servo saturation, no recontact, within limits) are within tol.
        if not alive.any() or np.sum(clean & (best_err < options.tol)) >= n:
            break  # (a lane alive has a finite best error: it started from a valid throw)
        s = options.stall_iterations
        if s and len(accepted) > s and np.isfinite(accepted[-1 - s]) and accepted[-1] > (1 - STALL_GAIN) * accepted[-1 - s]:
            progress(f"refine: stalled: the {_nth(n)}accepted lane went {accepted[-1 - s] * 1e3:.2f} -> "
                     f"{accepted[-1] * 1e3:.2f} mm in {s} iterations; stopping")  # fmt: skip
            break
        miss = jnp.where(jnp.asarray(alive)[:, None], best_r.hit_board, 0.0).astype(params_k.v_release.dtype)
        Z = jnp.concatenate([best_p.q_release, best_p.v_release], axis=1)
        t_it = time.perf_counter()
        # Far from the target the weights only slow the convergence (CPU warm target 0.3 m from the
        # default board: 670 -> 287 mm in 12 iterations, the plain step 670 -> 21 mm); use 0 (also
        # without joint_use) is the plain step.
        near = np.isfinite(best_err) & (best_err < LIMIT_AWARE_WITHIN)
        use_k = jnp.asarray(np.where(near[:, None], best_use, 0.0), Z.dtype)
        Zn = jax.block_until_ready(gn_step(Z, board_j, drag, miss, scale, jnp.asarray(v_max, Z.dtype), use_k))
        trial = best_p.replace(q_release=Zn[:, :7], v_release=Zn[:, 7:])
        res = sim(_healthy_batch(trial, alive), boards)
        stats["rollouts"] += len(best_err)
        err = np.asarray(res.error)
        t_end = time.perf_counter()
        use = best_use if joint_use is None else np.asarray(joint_use(trial))
        f = merit(err, use)
        better = alive & (f < best_f)
        alive &= np.asarray(res.valid)
        m = jnp.asarray(better)
        best_p, best_r = _take(m, trial, best_p), _take(m, res, best_r)
        best_err = np.where(better, err, best_err)
        best_use = np.where(better[:, None], use, best_use)
        best_f = np.where(better, f, best_f)
        scale = jnp.where(m, jnp.minimum(scale * 1.5, 1.0), scale * 0.5)
        over = ""
        if joint_use is not None and options.verbose:
            over = f"; over limits by {np.array2string(np.round(_limit_excess(best_use) * 100, 1), max_line_width=1 << 20)} %"
        over += f"; {int(np.sum(~alive))} lanes retired" if not alive.all() else ""
        clean = _loop_clean(best_r, best_use)
        accepted.append(_accepted_error(clean, best_err, n))
        over += f"; {_nth(n)}accepted {accepted[-1] * 1e3:.2f} mm"
        progress(f"refine {it + 1}: {lane_summary(best_err, clean, options.verbose)}{over} ({t_end - t_it:.1f} s)")
    return best_p, best_r, best_err


def _fitness(results, limit_excess=None) -> np.ndarray:
    """(k,) CMA-ES fitness, m: simulated error + CMA_PENALTY for saturation or recontact, + CMA_PENALTY
    (1 + excess) for a planned ramp beyond a limit (limit_excess (k,), 0 = within); inf if invalid."""
    err = np.asarray(results.error, np.float64)
    bad = np.asarray(results.torque_saturated) | np.asarray(results.contact_after_release)
    f = err + CMA_PENALTY * bad
    if limit_excess is not None:
        ex = np.asarray(limit_excess, np.float64)
        f = f + np.where(ex > 0, CMA_PENALTY * (1.0 + ex), 0.0)
    return np.where(np.asarray(results.valid) & np.isfinite(err), f, np.inf)


def _cma_program(popsize: int):
    """(config, jit(vmap(ask)), jit(vmap(tell))) over lanes, for the 8-D (v_release, open time) search."""
    cfg = cmaes.CMAConfig.default(8, popsize)
    ask = jax.jit(jax.vmap(lambda st, k: cmaes.ask(cfg, st, k)))
    tell = jax.jit(jax.vmap(lambda st, x, f: cmaes.tell(cfg, st, x, f)))
    return cfg, ask, tell


def _refine_cmaes(setup: LoopSetup, key, params_k, results, limit_excess=None):
    """CMA-ES over full rollouts for the best m = k // P lanes (P = min(CMA_POPSIZE, k)), each its own
    search over x = (v_release (7,) rad/s, (open_lead - open_lead_0) / CMA_OPEN_LEAD_UNIT), all m
    populations simulated in one batch of width k (the compiled rollout of the candidates). The initial
    step size of a lane is _cma_sigma's. Slot s of the returned lanes keeps the
    fittest throw population member s ever produced (the first batch's lane s to begin with); when k
    is not a multiple of P, the last k - m P slots re-simulate their best throw (the batch keeps width
    k). Stops when a throw without any penalty is within options.tol, or after options.generations().
    limit_excess: None, or params_k -> (k,) excess of the planned ramps over the limits (penalised in
    the fitness: rollout.batched_limit_excess). Returns (params_k, results, error (k,)) like
    _refine_gauss_newton."""
    options, sim, gn_step, board_j, drag = setup.options, setup.sim, setup.gn_step, setup.board_j, setup.drag
    boards, v_max, stats, progress = setup.boards, setup.v_max, setup.stats, setup.progress
    k = int(np.asarray(results.error).shape[0])
    P = min(CMA_POPSIZE, k)
    m = k // P
    _, ask, tell = _cached(("cma", P), lambda: _cma_program(P))
    results = jax.tree.map(jnp.asarray, results)
    excess = (lambda p: None) if limit_excess is None else limit_excess  # noqa: E731
    fit = _fitness(results, excess(params_k))
    lanes = np.argsort(fit, kind="stable")[:m]
    dtype = params_k.v_release.dtype
    V0 = params_k.v_release[lanes]
    lead0 = jnp.asarray(params_k.open_lead, dtype)[lanes]
    Z = jnp.concatenate([params_k.q_release, params_k.v_release], axis=1)[lanes]
    sigma = _cma_sigma(gn_step, Z, board_j, drag, results.hit_board[lanes], v_max)
    mean0 = jnp.concatenate([V0, jnp.zeros((m, 1), dtype)], axis=1)
    states = jax.vmap(cmaes.init)(mean0, jnp.asarray(sigma, dtype))
    base = jax.tree.map(lambda x: jnp.repeat(x[lanes], P, axis=0), params_k)  # every leaf has the lane axis
    lead_slots = jnp.repeat(lead0, P)
    best_p, best_r, best_f = params_k, results, fit
    best_err = np.asarray(results.error, np.float64)
    vmax = jnp.asarray(v_max, dtype)
    done = 0
    for g in range(options.generations()):
        if np.sum(best_f < options.tol) >= min(options.lanes_within_tol, k):  # clean throws (no penalty) within tol
            break
        key, sub = jax.random.split(key)
        X = ask(states, jax.random.split(sub, m))  # (m, P, 8)
        X = X.at[..., :7].set(jnp.clip(X[..., :7], -vmax, vmax))
        X = X.at[..., 7].set(jnp.maximum(X[..., 7], -lead0[:, None] / CMA_OPEN_LEAD_UNIT))  # open_lead >= 0
        flat = X.reshape(m * P, 8)
        trial = base.replace(v_release=flat[:, :7], open_lead=lead_slots + CMA_OPEN_LEAD_UNIT * flat[:, 7])
        if m * P < k:  # keep the batch width k: the spare slots re-run their best throw
            trial = jax.tree.map(lambda a, b: jnp.concatenate([a, b[m * P :]]), trial, best_p)
        res = sim(trial, boards)
        stats["rollouts"] += k
        done += 1
        f = _fitness(res, excess(trial))
        states = tell(states, X, jnp.asarray(f[: m * P].reshape(m, P), dtype))
        better = f < best_f
        mk = jnp.asarray(better)
        best_p, best_r = _take(mk, trial, best_p), _take(mk, res, best_r)
        best_f = np.where(better, f, best_f)
        best_err = np.where(better, np.asarray(res.error, np.float64), best_err)
        lane_f = np.min(best_f[: m * P].reshape(m, P), axis=1)
        line = f"cma-es {g + 1}: best fitness {np.min(lane_f) * 1e3:.1f} mm over {m} lanes"
        if options.verbose:
            line += f"; per lane {np.round(lane_f * 1e3, 1)} mm, sigma {np.round(np.asarray(states.sigma), 4)}"
        progress(line)
    stats["cma_generations"] = stats.get("cma_generations", 0) + done
    return best_p, best_r, best_err


def planning_limits(limits: JointLimits, v_max) -> JointLimits:
    """The limits a throw's ramp is planned and checked against: the preset with the release NLP's
    joint-speed bound v_max (7,) rad/s (SearchOptions.speed_limit may raise the preset's)."""
    return limits.replace(velocity=np.asarray(v_max))


def release_problem(scene: scene_mod.Scene, limits: JointLimits, options: SearchOptions) -> release.ReleaseProblem:
    """The release NLP (Eq. 2 with the ramp-room rows) that solve_throw solves for these options."""
    overrides = dict(
        a_max=rollout.torque_limited_acceleration(scene, limits, margin=options.accel_margin),
        ramp_factor=float(trajectory.RAMP_TIME_FACTOR[options.kind]),
        t_coast=options.coast(),
    )
    if options.ramp_torque is not None:
        overrides["ramp_torque"] = float(options.ramp_torque) * np.asarray(limits.torque, float)
    if options.kind == "ballistic":  # release states whose gripper can follow the free dart
        overrides["coast_accel"] = overrides["a_max"]
    if options.kind == "unloaded" and options.unload_torque is not None:  # ... whose arm can take the pad load off
        overrides["coast_unload"] = float(options.unload_torque)
    if options.speed_limit is not None:
        overrides["v_max"] = np.full(7, float(options.speed_limit))
    if options.bb_min is not None:
        overrides["bb_min"] = np.asarray(options.bb_min, float)
    if options.bb_max is not None:
        overrides["bb_max"] = np.asarray(options.bb_max, float)
    return release.ReleaseProblem.from_limits(limits, **overrides)


@dataclasses.dataclass
class Candidates:
    """k candidate throws for one board after their first batched MJX rollout (steps 1-3 of the module
    docstring), with everything the closed loop needs to refine them. Host object; the array fields are
    batched over the k lanes.

    Attributes:
      params_k: ThrowParams with a leading (k,) axis.  results: their ThrowResult (k,).
      reports: k LimitReports of the planned ramps.  aims: (k, 2) NLP aim points, m.
      nlp_violation: (k,) the retargeted NLP's max violation per lane.  feasible_fraction: of the starts.
      boards: the board pose broadcast to (k,).  sim: (params_k, boards) -> ThrowResult, the cached
      compiled rollout of width k.  cfg: its RolloutConfig (time grid of GRID_BUCKET multiples).
      n_steps: the full-scene horizon sim simulates (<= cfg's grid).  position_limit: TrajectoryConfig's.
      stats: counters (rollouts, nlp_solves, method), updated by refine().
    """

    options: SearchOptions
    key: jax.Array
    board: board_mod.BoardPose
    board_j: board_mod.BoardPose
    boards: board_mod.BoardPose
    limits: JointLimits
    plan_limits: JointLimits
    problem: release.ReleaseProblem
    problem_j: release.ReleaseProblem
    scene: scene_mod.Scene
    chain: kinematics.ArmChain
    drag: drag_mod.DragModel
    params_k: trajectory.ThrowParams
    results: rollout.ThrowResult
    reports: list
    aims: jax.Array
    nlp_violation: np.ndarray
    feasible_fraction: float
    cfg: rollout.RolloutConfig
    n_steps: int
    sim: object
    position_limit: tuple | None
    stats: dict
    t0: float
    dragged: object
    retarget: object
    gn_step: object
    shaper: object = None
    shaping_limits: object = None


def first_rollout(
    key: jax.Array,
    board: board_mod.BoardPose,
    limits: JointLimits,
    options: SearchOptions = SearchOptions(),
    drag: drag_mod.DragModel | None = None,
    scene: scene_mod.Scene | None = None,
    progress=print,
    warm_states: np.ndarray | None = None,
) -> Candidates:
    """Steps 1-3: release NLP over options.n_starts starts, drag aim-off and ramps of options.candidates
    lanes, and their first batched full rollout. Every method refines from the same Candidates (the
    experiments compare methods from one first rollout this way).

    warm_states: (m, 14) feasible release states of an earlier target (stats["release_states"] of
      solve_throw). They are moved onto this board's constraints by the Gauss-Newton retargeter (the
      aim-off's, no new compile); if any lands feasible, those replace the multi-start NLP (a board
      sweep's next target then skips its most expensive step); if none does, the NLP runs as usual."""
    if options.method not in METHODS:
        raise ValueError(f"method {options.method!r}: allowed {', '.join(METHODS)}")
    t0 = time.perf_counter()
    scene = scene or scene_mod.load_scene()
    chain, body = kinematics.chain_from_scene(scene), flight.dart_body_from_scene(scene)
    drag = drag if drag is not None else drag_mod.WeathervaneDrag()
    problem = release_problem(scene, limits, options)
    problem_j = jax.tree.map(jnp.asarray, problem)
    plan_limits = planning_limits(limits, problem.v_max)
    board_j = board_mod.as_device(board)  # same avals for every board: no recompiles for a new target
    stats = dict(rollouts=0, nlp_solves=0, method=options.method)

    k = options.candidates
    retarget = _cached(("retarget", str(scene.path)), lambda: release.make_retargeter(chain, body, batched=True))
    res, warm = None, False
    if warm_states is not None and len(warm_states):
        # 1'. Warm start: an earlier target's feasible states moved onto this board (k lanes, one batch);
        #     lanes beyond the m states repeat them with a small jitter (0.02 rad, 0.05 rad/s).
        W = np.asarray(warm_states, np.float32)
        if W.ndim != 2 or W.shape[1] != 14 or not np.all(np.isfinite(W)):
            raise ValueError(f"warm_states: shape {W.shape}, allowed (m, 14) finite release states [q rad; v rad/s]")
        W = W[:k]
        jitter = np.array(jax.random.normal(jax.random.fold_in(key, 7), (k, 14)), np.float32)
        jitter *= np.r_[np.full(7, 0.02), np.full(7, 0.05)].astype(np.float32) * (np.arange(k) >= len(W))[:, None]
        Zw = jnp.asarray(W[np.resize(np.arange(len(W)), k)] + jitter)
        res = retarget(problem_j, board_j, jnp.zeros((k, 2), Zw.dtype), Zw)
        mv = np.nan_to_num(np.asarray(res.max_violation), nan=np.inf)
        n_ok = len(np.unique(np.asarray(res.z)[mv <= 1e-5], axis=0))
        progress(f"warm start: {n_ok} of {k} lanes (from {len(W)} earlier release states) feasible on this board")
        if n_ok == 0:
            res = None
        else:
            warm, n_tried = True, k
    if res is None:
        # 1. Release NLP over many starts (vacuum flight, aim at the bull).
        progress(f"release NLP: solving {options.n_starts} starts (the first target also compiles the solver)")
        solver = _cached(("solver", str(scene.path)), lambda: release.make_solver(chain, body))
        target0 = release.ReleaseTarget(board_j, jnp.zeros(2))
        # On a CPU one process per core (release.cpu_parts): one call keeps ~1.2 of 2 cores busy, and
        # threads of one process deadlocked (mjxdart.planning.nlp_processes). On an accelerator one call.
        Z0 = release.starts(key, problem_j, chain, target0, options.n_starts)
        res = nlp_processes.solve_in_processes(
            chain, body, problem_j, target0, Z0, release.cpu_parts(options.n_starts), solver=solver
        )
        stats["nlp_solves"] += options.n_starts
        mv = np.nan_to_num(np.asarray(res.max_violation), nan=np.inf)
        n_tried = options.n_starts
        progress(f"release NLP: {options.n_starts} starts, {np.mean(mv <= 1e-5):.1%} feasible")
    feasible = np.nonzero(mv <= 1e-5)[0]
    by_cost = feasible[np.argsort(np.asarray(res.cost)[feasible])]  # the feasible states, cheapest first
    stats["warm_start"] = warm
    stats["release_states"] = np.asarray(res.z)[by_cost]
    if len(feasible):
        order = by_cost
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
    progress(f"drag aim-off: predicted misses {lane_summary(np.linalg.norm(np.asarray(dragged(Z)), axis=1), None, options.verbose, 'starts')}")

    # 3. Ramps for every candidate, then all simulated in one batch (common horizon). With `shape`, the
    #    whole throw (release state and ramp durations) is moved until the planned ramp keeps the joint
    #    range, the speeds and the inverse-dynamics torques, with its hit on the aim point.
    widen = lambda tree: rollout.widen(tree, k)  # noqa: E731
    boards = widen(board_j)
    fit = shaper = slim = None
    t_ramps = time.perf_counter()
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
        reports = rollout.batched_limit_reports(scene, params_k, plan_limits, options.kind)
    else:
        fit = tuple(float(x) for x in limits.position) if options.kind in trajectory.FIT_KINDS else None
        # The ramps start from the accelerations the NLP's ramp-room rows assumed for each state.
        ramp_steps = dict(start=1.0, growth=1.05, tries=8) if options.ramp_torque is not None else {}
        accel_fn = _cached(("ramp_accel", str(scene.path)), lambda: jax.jit(jax.vmap(
            lambda p, z: release.ramp_accel(p, chain, z[:7], z[7:]), in_axes=(None, 0))))  # fmt: skip
        accel = accel_fn(problem_j, Z)
        params_k, reports = rollout.plan_ramp_times_batched(scene, np.asarray(Z), plan_limits, options.kind,
                                                            t_coast=options.coast(), a_max=np.asarray(accel),
                                                            position_limit=fit, **ramp_steps)  # fmt: skip
    Z = jnp.concatenate([params_k.q_release, params_k.v_release], axis=1)
    # The horizon this target needs, simulated on a time grid of GRID_BUCKET multiples: one compile for
    # every target whose horizon fits the grid.
    horizon = float(np.max(np.asarray(trajectory.release_clear_time(params_k, options.kind))))
    n_steps = rollout_config(horizon, options.kind, scene.timestep).trajectory.steps
    cfg = grid_config(rollout_config(horizon, options.kind, scene.timestep, position_limit=fit,
                                     physics_substeps=options.physics_substeps))
    sim_fn = rollout.shared_throw_program(scene, chain, cfg, dynamic_horizon=True)
    sim = lambda p, b: sim_fn(p, b, drag, n_steps)  # noqa: E731
    t_sim = time.perf_counter()
    results = sim(params_k, boards)
    stats["rollouts"] += k
    err = np.asarray(results.error)
    t_ramps, t_sim = t_sim - t_ramps, time.perf_counter() - t_sim
    clean = np.array([not r.violated for r in reports]) & ~np.asarray(results.torque_saturated)
    progress(f"{k} candidate throws simulated: {lane_summary(err, clean, options.verbose, 'candidates')} "
             f"(ramps {t_ramps:.1f} s, rollout {t_sim:.1f} s)")  # fmt: skip
    return Candidates(
        options=options, key=key, board=board, board_j=board_j, boards=boards, limits=limits, plan_limits=plan_limits,
        problem=problem, problem_j=problem_j, scene=scene, chain=chain, drag=drag, params_k=params_k, results=results,
        reports=reports, aims=aims, nlp_violation=np.asarray(ev.max_violation),
        feasible_fraction=len(feasible) / n_tried, cfg=cfg, n_steps=n_steps, sim=sim, position_limit=fit, stats=stats, t0=t0,
        dragged=dragged, retarget=retarget, gn_step=gn_step, shaper=shaper, shaping_limits=slim,
    )  # fmt: skip


def refine(c: Candidates, progress=print, method: str | None = None):
    """Closed loop on the full simulation for every lane of `c` (method: CLOSED_LOOP_METHODS, default
    c.options.method). Returns (params_k, results, error (k,) m, reports); c.stats is updated."""
    method = method or c.options.method
    if method not in CLOSED_LOOP_METHODS:
        raise ValueError(f"method {method!r}: closed-loop methods are {', '.join(CLOSED_LOOP_METHODS)}")
    o = c.options
    params_k, results, err = c.params_k, c.results, np.asarray(c.results.error)
    setup = LoopSetup(o, c.boards, c.sim, c.gn_step, c.board_j, c.drag, c.problem_j.v_max, c.stats, progress)
    plan_key = (str(c.scene.path), o.kind, c.position_limit, c.plan_limits.name, tuple(np.asarray(c.plan_limits.velocity).tolist()))
    plan_args = (c.scene, c.plan_limits, o.kind, c.position_limit)
    excess = _cached(("excess",) + plan_key, lambda: rollout.batched_limit_excess(*plan_args))
    if method in ("gauss-newton", "auto"):
        use = _cached(("use",) + plan_key, lambda: rollout.batched_joint_use(*plan_args))
        params_k, results, err = _refine_gauss_newton(setup, params_k, results, joint_use=use)
    # 'auto' goes on with CMA-ES unless o.lanes_within_tol lanes are clean (no saturation, recontact or plan limit) within tol
    fit = _fitness(results, excess(params_k))
    if method == "cmaes" or (method == "auto" and np.sum(fit < o.tol) < min(o.lanes_within_tol, len(fit))):
        params_k, results, err = _refine_cmaes(setup, jax.random.fold_in(c.key, 1), params_k, results, limit_excess=excess)
    reps = rollout.batched_limit_reports(c.scene, params_k, c.plan_limits, o.kind, c.position_limit)
    return params_k, results, err, reps


ACCEPT_ERROR = 5e-3  # m: a throw this close to the target is accurate enough to be ranked by how executable it is


def _best_lane(err, reports, results, recontact: bool):
    """(index, clean (k,)) of the lane solve_throw keeps, by tiers (a lane of a better tier always wins):
    1. clean lanes (on the board plane, plan within every limit, no servo saturation, and with
       `recontact` no pad touch after release), with `recontact` only those within ACCEPT_ERROR:
       the smallest error;
    2. with `recontact`, the other lanes without a pad touch within ACCEPT_ERROR: the smallest worst
       limit ratio of the planned ramp (the most nearly executable throw: a saturated throw slips in
       the grasp, so it replays worse in C MuJoCo and under timing noise). The error bound is the
       hard requirement, the limits a quality: an accurate throw 0.04 % over a torque limit beats a
       clean one 11 mm off (measured: the default board's CPU run at the per-joint trapezoid fit);
    3. with `recontact`, clean lanes beyond ACCEPT_ERROR: the smallest error;
    4. lanes without a pad touch after release (with `recontact`: a recontact is a failed release
       whatever the hit), then all others: the smallest error.
    Without `recontact` (the first rollout's pick) tiers 2 and 3 are empty and the touch rule is off."""
    err = np.asarray(err)
    touch = np.asarray(results.contact_after_release) if recontact else np.zeros(len(err), bool)
    clean = np.array([not r.violated for r in reports]) & ~np.asarray(results.torque_saturated) & ~touch
    clean &= np.isfinite(err)  # a throw that never reached the board is not clean
    worst = np.array([r.worst for r in reports])
    accurate = ~touch & (err <= ACCEPT_ERROR) & recontact
    first = clean & (accurate | (not recontact))
    key = np.where(first, err, np.where(accurate, 1e3 + np.minimum(worst, 1e3), np.where(clean, 2e3 + err, 3e3 + err)))
    key = key + np.where(touch, 1e4, 0.0)  # errors are below 1e3 m or inf
    return int(np.argmin(key)), clean


@precise
def solve_throw(
    key: jax.Array,
    board: board_mod.BoardPose,
    limits: JointLimits,
    options: SearchOptions = SearchOptions(),
    drag: drag_mod.DragModel | None = None,
    scene: scene_mod.Scene | None = None,
    progress=print,
    warm_states: np.ndarray | None = None,
) -> tuple[ThrowPlan, rollout.ThrowResult, dict]:
    """Board pose -> (ThrowPlan, ThrowResult, stats). See the module docstring.

    warm_states: an earlier target's stats["release_states"] (first_rollout: they replace the NLP when
    any stays feasible on this board); if the warm solve's best error is above options.warm_accept,
    or (options.warm_needs_clean) its throw is not is_clean, the target is solved again from the NLP
    (times and rollouts of both counted) and the better of the two is kept (clean first, then the
    error; stats["kept"] "warm" or "cold"). stats: "release_states" this solve's feasible release
    states, cheapest first; "warm_start" True (the NLP was skipped), False, or "rejected" (warm
    tried, then the NLP); with a closed-loop method "lanes": {"params": the k refined lanes'
    ThrowParams (batched), "error": (k,) simulated errors m, "chosen": the kept lane's index,
    "eligible": (k,) bool, the clean lanes within ACCEPT_ERROR (robust.harden_plan screens them)}."""
    if warm_states is not None and len(warm_states):
        plan, result, stats = _solve(key, board, limits, options, drag, scene, progress, warm_states)
        clean = is_clean(plan, result) and stats.get("converged_pick", {}).get("converged", True)
        if not stats["warm_start"] or (float(result.error) <= options.warm_accept and (clean or not options.warm_needs_clean)):
            return plan, result, stats
        why = "is flagged" if float(result.error) <= options.warm_accept else f"is above {options.warm_accept * 1e3:.0f} mm"
        progress(f"warm start: {float(result.error) * 1e3:.1f} mm {why}; solving again from the multi-start NLP")
        warm = (plan, result, stats)
        plan, result, stats = _solve(key, board, limits, options, drag, scene, progress, None)
        stats["wall_s"] += warm[2]["wall_s"]
        stats["rollouts"] += warm[2]["rollouts"]
        stats["warm_start"] = "rejected"
        stats["kept"] = "cold"
        if (not clean, float(warm[1].error)) < (not is_clean(plan, result), float(result.error)):
            plan, result = warm[0], warm[1]  # the cold solve did worse: keep the warm throw
            stats["kept"] = "warm"
            stats["release_states"] = warm[2]["release_states"]
            if "lanes" in warm[2]:
                stats["lanes"] = warm[2]["lanes"]
            else:
                stats.pop("lanes", None)
        return plan, result, stats
    return _solve(key, board, limits, options, drag, scene, progress, None)


def lane_plan_dict(c: Candidates, params: trajectory.ThrowParams, hit_board) -> dict:
    """The fields of a plan dict (plan_io) that mjxdart.reference.convergence.check_plan reads, for one lane of the
    candidates `c` (unbatched params; hit_board (2,) its recorded hit, m): its command series on c's
    grid cut to the simulated horizon, the settled grasp, the board, the drag, the physics step."""
    import dataclasses as dc

    _, ctrl, qpos0 = rollout.shared_commands(c.scene, c.chain, c.cfg.trajectory)(params)
    drag = {"model": type(c.drag).__name__,
            "parameters": {f.name: np.asarray(getattr(c.drag, f.name), float).tolist() for f in dc.fields(c.drag)}}  # fmt: skip
    return {
        "scene": {"timestep": c.scene.timestep, "physics_substeps": int(c.cfg.physics_substeps)},
        "actuator_commands": {"period": c.scene.timestep, "ctrl": np.asarray(ctrl, np.float64)[: c.n_steps]},
        "initial_state": {"qpos": np.asarray(qpos0, np.float64)},
        "board": {"centre": np.asarray(c.board.centre, float).tolist(), "rot": np.asarray(c.board.rot, float).tolist()},
        "drag": drag,
        "simulated": {"hit_board": np.asarray(hit_board, float).tolist()},
    }


_SOFT_SCENES: dict = {}  # (scene path, timestep) -> the bundled scene with the 4 ms pads (process lifetime)


def _soft_pad_scene(scene: scene_mod.Scene):
    """The bundled scene at `scene`'s timestep with the pads' solref time constant at
    convergence.SOFT_PAD_TIME_CONSTANT_S (c_reference.scene_variant, written once per process into a
    temporary directory removed at exit), or None when `scene` is not the bundled one."""
    import atexit
    import pathlib
    import shutil
    import tempfile

    from mjxdart.reference import c_reference, convergence

    bundled = (scene_mod.SCENE_DIR / scene_mod.DEFAULT_SCENE).resolve()
    if pathlib.Path(scene.path).resolve() != bundled:
        return None
    key = (str(bundled), float(scene.timestep))
    if key not in _SOFT_SCENES:
        directory = tempfile.mkdtemp(prefix="mjxdart-soft-pads-")
        atexit.register(shutil.rmtree, directory, True)
        _SOFT_SCENES[key] = c_reference.scene_variant(directory, scene.timestep,
                                                      pad_time_constant=convergence.SOFT_PAD_TIME_CONSTANT_S)  # fmt: skip
    return _SOFT_SCENES[key]


def _pad_screened(c: Candidates, params_k, results, order, stats: dict, progress) -> np.ndarray:
    """SearchOptions.pad_screen: `order` (lane indices) re-ranked by each lane's worse MJX miss over
    the scene's pads and the 4 ms pads, smallest first (ties and lanes that miss under the soft pads
    keep their order, last), from one batched rollout of every lane in the soft-pad scene at the
    search's step. `order` unchanged where the scene is not the bundled one. stats["pad_screen"]:
    {"soft_error_mm": (k,) each lane's soft-pad miss, "order": the new order}."""
    soft_scene = _soft_pad_scene(c.scene)
    if soft_scene is None:
        progress("pad screen: skipped (not the bundled scene)")
        return order
    t = time.perf_counter()
    sim = rollout.shared_throw_program(soft_scene, c.chain, c.cfg, dynamic_horizon=True)
    soft = sim(params_k, c.boards, c.drag, c.n_steps)
    soft_err = np.where(np.asarray(soft.valid), np.asarray(soft.error, np.float64), np.inf)
    worst = np.maximum(np.asarray(results.error, np.float64), soft_err)
    ranked = np.asarray(order)[np.argsort(worst[order], kind="stable")]
    stats["pad_screen"] = {"soft_error_mm": (soft_err * 1e3).tolist(), "order": ranked.tolist()}
    shown = ", ".join(f"#{i} {worst[i] * 1e3:.1f}" for i in ranked[: c.options.check_lanes])
    progress(f"pad screen: {len(order)} lanes with the 4 ms pads in MJX; worse miss over both pads: {shown} mm "
             f"({time.perf_counter() - t:.1f} s)")  # fmt: skip
    return ranked


def _converged_lane(c: Candidates, params_k, results, order, j: int, stats: dict, progress) -> int:
    """SearchOptions.check_lanes: a lane of `order` (indices, best first) whose throw passes the
    converged-physics check, trying at most check_lanes of them: the first that passes, or with
    SearchOptions.pad_pick the one whose worse miss over the two pad models is smallest; `j` if none
    passes (or none is given). stats["converged_pick"]: {"tried", "lane", "converged"} and, with
    pad_pick and a converged lane, "worst_pad_miss_mm" and "pad_sensitivity_mm" of the kept lane."""
    from mjxdart.reference import convergence

    pads = bool(c.options.pad_pick)
    lanes = [int(x) for x in order[: c.options.check_lanes]]
    plans = {i: lane_plan_dict(c, _lane(params_k, i), np.asarray(results.hit_board[i])) for i in lanes}
    if pads:  # every lane is checked: their replays run on the available cores at once
        convergence.prefetch_checks(list(plans.values()))
    tried, kept = 0, None  # kept: (worst miss over the pad models m, lane, its check)
    for i in lanes:
        tried += 1
        check = convergence.check_plan(plans[i], pad_sensitivity=pads)
        progress(f"lane #{i}: {convergence.describe(check)}")
        if not check["converged"]:
            continue
        if not pads:
            stats["converged_pick"] = {"tried": tried, "lane": i, "converged": True}
            return i
        worst = convergence.worst_pad_miss_m(check)
        if kept is None or worst < kept[0]:
            kept = (worst, i, check)
    if kept is None:
        stats["converged_pick"] = {"tried": tried, "lane": j, "converged": False}
        return j
    worst, i, check = kept
    shift = convergence.pad_sensitivity_mm(check)
    stats["converged_pick"] = {"tried": tried, "lane": i, "converged": True,
                               "worst_pad_miss_mm": worst * 1e3 if np.isfinite(worst) else None,
                               "pad_sensitivity_mm": shift}  # fmt: skip
    progress(f"kept lane #{i} of {tried} checked: the smallest worse miss over 2 and 4 ms pads, "
             + ("none within the board" if not np.isfinite(worst) else f"{worst * 1e3:.1f} mm"))  # fmt: skip
    return i


def is_clean(plan: ThrowPlan, result: rollout.ThrowResult) -> bool:
    """The throw hit the board with no flag (saturation, recontact, no release, divergence) and its
    planned ramp keeps every limit of the preset."""
    return bool(result.valid) and not any(bool(getattr(result, f)) for f in rollout.FLAGS) and not plan.limit_report.violated


def _solve(key, board, limits, options, drag, scene, progress, warm_states):
    """solve_throw for one start policy (warm_states or the multi-start NLP)."""
    c = first_rollout(key, board, limits, options, drag, scene, progress, warm_states)
    scene, chain, drag, problem, problem_j = c.scene, c.chain, c.drag, c.problem, c.problem_j
    board_j, boards, plan_limits, stats, cfg = c.board_j, c.boards, c.plan_limits, c.stats, c.cfg
    fit, sim, k = c.position_limit, c.sim, options.candidates
    dragged, retarget, shaper, slim, aims = c.dragged, c.retarget, c.shaper, c.shaping_limits, c.aims
    widen = lambda tree: rollout.widen(tree, k)  # noqa: E731
    err = np.asarray(c.results.error)
    j, _ = _best_lane(err, c.reports, c.results, recontact=False)
    params, result = _lane(c.params_k, j), _lane(c.results, j)
    aim, z = aims[j], jnp.concatenate([params.q_release, params.v_release])
    feasible_j = bool(c.nlp_violation[j] <= 1e-5)
    best = (float(result.error), params, result, z, c.reports[j], aim)

    # 4. Closed loop on the full simulation, every lane at once.
    if options.method in CLOSED_LOOP_METHODS:
        params_k, results, err, reps = refine(c, progress)
        j, clean = _best_lane(err, reps, results, recontact=True)
        params, result = _lane(params_k, j), _lane(results, j)
        z = jnp.concatenate([params.q_release, params.v_release])
        feasible_j = bool(c.nlp_violation[j] <= 1e-5)  # the lane's NLP start
        best = (float(result.error), params, result, z, reps[j], aims[j])
        progress(f"closed loop: {lane_summary(err, clean, options.verbose)} (clean: limits, no saturation, no recontact)")
        if options.check_lanes:
            eligible = np.flatnonzero(clean & (np.asarray(err) <= ACCEPT_ERROR))
            order = eligible[np.argsort(np.asarray(err)[eligible])]
            if options.pad_pick and options.pad_screen and len(order) > options.check_lanes:
                order = _pad_screened(c, params_k, results, order, stats, progress)
            j = _converged_lane(c, params_k, results, order, j, stats, progress)
            params, result = _lane(params_k, j), _lane(results, j)
            z = jnp.concatenate([params.q_release, params.v_release])
            feasible_j = bool(c.nlp_violation[j] <= 1e-5)
            best = (float(result.error), params, result, z, reps[j], aims[j])
        # every refined lane, for a later pick that ranks the accurate clean ones by more than their error
        stats["lanes"] = {"params": params_k, "error": np.asarray(err, np.float64), "chosen": j,
                          "eligible": clean & (np.asarray(err) <= ACCEPT_ERROR)}  # fmt: skip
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
                progress(f"refine {it + 1}: the NLP cannot move the aim (violation {float(one.max_violation):.2g})")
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
        feasible_fraction=c.feasible_fraction,
        n_starts=options.n_starts,
        message="",
    )
    stats["nlp_status"] = sol.status
    best = (best[0], params, result, sol, rep, aim)
    _, params, result, sol, rep, aim = best
    plan, ctrl, qpos0 = rollout.shared_commands(scene, chain, cfg.trajectory)(params)
    ctrl = ctrl[: c.n_steps]  # the simulated horizon's commands (the grid runs on, unsimulated)
    stats["wall_s"] = time.perf_counter() - c.t0
    stats["device"] = jax.devices()[0].device_kind
    throw_plan = ThrowPlan(
        params=params,
        kind=options.kind,
        steps=c.n_steps,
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
        grid_steps=cfg.trajectory.steps,
        physics_substeps=cfg.physics_substeps,
    )
    return throw_plan, result, stats
