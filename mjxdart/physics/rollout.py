"""One throw in MJX, end to end: arm tracking, contact grasp, gripper release, drag, board hit, score.

`simulate_throw` is a pure function of one throw (unbatched); batch it with `jax.vmap` at the edge
(`batched_throws`). Two phases:
  1. the full scene in MJX for `RolloutConfig.steps` steps: servo commands from the plan's command
     series, drag on the dart (`drag.apply_to_data`) before every step (`newton.step`: `mjx.step`
     with one Hessian factorization fewer), the WSG opening on its schedule, the dart leaving the
     fingers by contact;
  2. from the dart's state at the HANDOFF, the first step at which every pad is `RolloutConfig.clear_distance`
     (`CLEAR_DISTANCE`) away from the released dart, the constraint-free dart-only flight of `mjxdart.physics.flight` (RK4 +
     the same drag) to the board plane, where the TIP's crossing of the plane is the hit (segment
     crossing: no tunnelling at any speed). Phase 1 runs on past the handoff only to catch a late
     recontact (the follow-through swinging into the dart): until every pad is `WATCH_DISTANCE`
     from the dart (`RolloutConfig.stop_after_handoff`, the default), else to its horizon, at one
     physics step per control period (`RolloutConfig.watch_substeps`); if a recontact happens after
     the handoff, the flight starts from phase 1's end state instead, and the throw is flagged
     `contact_after_release` (the search keeps no such lane).
Phase 2 is ~35x cheaper per step than the full scene and more accurate (RK4 vs semi-implicit Euler,
whose O(dt) error drops a dart by g dt t / 2, 1 mm per 0.2 s at dt = 1 ms): handing off at the
clearance, not at the horizon, makes the hit independent of the horizon's length.

Failure is data: a throw whose state goes non-finite is flagged `diverged`, its error is +inf and
its score 0; nothing about it leaks into other throws of the batch (vmap lanes are independent).
Nor does its cost: a NaN state fails every convergence test of MJX's constraint solver, which then
runs to its iteration caps on every step, and a vmapped batch waits for its slowest lane (one NaN
lane of 4 doubled a batch's time on the CPU). A diverged lane is therefore restarted, from the next
step on, from a finite held state with a hold command; it stays flagged `diverged`.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from mjxdart.physics import board as board_mod
from mjxdart.physics import drag as drag_mod
from mjxdart.physics import flight, kinematics, newton
from mjxdart.physics import scene as scene_mod
from mjxdart.planning import trajectory
from mjxdart.runtime import chunking, straggler_loop
from mjxdart.runtime.precision import precise

CLEAR_DISTANCE = 0.002  # m: every pad this far from the released dart hands it to the dart-only flight
#   (1 cm until 2026-12-25: the pads open at ~0.13 mm/ms, so 2 mm hands off 45-91 ms earlier. The dart
#   is free either way, no contact acts at a positive distance, and the flight is RK4: over the 24
#   Euler sweep plans at 1/8 ms the hit moved 0.026-0.056 mm, no flag changed;
#   experiments/handoff_clearance.py)
WATCH_DISTANCE = 0.05  # m: after the handoff, every pad this far from the dart ends the full-scene phase
#   (RolloutConfig.stop_after_handoff; the default plan's pads are 17 mm away 5 ms after its handoff,
#   45 mm after 20 ms, 70 mm after 30 ms, and only move away from there)


@dataclasses.dataclass(frozen=True)
class RolloutConfig:
    """Static rollout settings.

    Attributes:
      trajectory: ramp kind and time grid (its `steps` is the full-scene horizon).
      flight_dt: RK4 step of the dart-only phase, s.
      flight_horizon: longest dart-only flight, s.
      record: also return per-step series (the paper's Figs. 5-7 data).
      scan_unroll: `lax.scan` unroll of the full-scene phase with a static horizon (a latency knob for
        small batches on the GPU, benchmarks/latency.py; same results, longer compile; measured no
        gain). The dynamic-horizon loop (simulate_throw's n_steps) does not unroll.
      restart_diverged: restart a lane whose state went non-finite from a finite held state (module
        docstring; its result is the same: flagged diverged). Off only to measure what it saves
        (benchmarks/diverged_lane.py).
      stop_after_handoff: end a throw's full-scene phase at the first step after its handoff with
        every pad WATCH_DISTANCE from the dart, instead of running on to the horizon (module
        docstring). The hit is the same (the flight starts from the handoff either way); the late
        recontact watch and the torque-saturation flag then cover the throw up to that step. Not
        with `record` (its series have the horizon's length). Off only to measure what it saves
        and that it changes nothing (tests/test_rollout.py).
      lazy_newton: step the full scene with `newton.step` (MJX's Newton solver with each iteration's
        direction formed only when that iteration runs: one Hessian factorization fewer per step,
        the same iterates, and one warm-start context fewer; whole throws +12 % on an H200) instead
        of `mjx.step`. Off only to measure it against MJX's own step.
      flight_stop_at_crossing: with stop_after_handoff (and not record), end the dart-only flight
        once every lane's tip has crossed the board (flight.simulate_flight's stop_at_crossing, a
        while loop) instead of running its whole flight_horizon. The same result; the default
        plan's 0.56-0.62 s lob skips ~38 % of the 1 s horizon's steps. Without stop_after_handoff
        the flight is a scan either way (the no-stop program keeps reverse-mode derivatives). Off
        only to measure what it saves (benchmarks/throughput.py --flight-loop).
      physics_substeps: physics steps per control period. The command series has one row per control
        period (trajectory.dt, the scene's timestep: 1 ms, the iiwa's controller rate); each row is
        held (zero-order hold) over this many steps of trajectory.dt / physics_substeps, with the
        drag applied before each. The release bookkeeping (release, handoff, stop) reads the state at
        the end of each control period; a pad touch or a saturated servo at any physics step counts.
        Neither the command series nor the carried state grows with it: a lane's device memory is the
        same at any count (XLA's bytes per throw, benchmarks/results.csv rows at 1 and 1/8 ms).
      watch_substeps: physics steps per control period once every throw of the batch has handed off
        (None: physics_substeps). From its handoff on a dart flies in the dart-only model; the full
        scene only watches for a late recontact and a saturated servo (module docstring), and no
        contact couples the arm to the dart while every pad is clear of it, so the watch needs no
        finer step than the control period: 1 (the default) steps it at trajectory.dt. The batch
        steps in lockstep, so the coarser step begins with its LAST handoff (one unbatched step
        count and timestep: a per-lane count made every fine step 14 % slower on an H200, and a
        lax.cond between two step bodies compiles both); a single throw's own loop switches at its
        handoff. A clean throw's hit is the same at any count (everything up to
        its handoff is; tests/test_physics_substeps.py); its flags after the handoff are sampled at
        the step its batch ran.
      clear_distance: m, the pad clearance that hands the released dart to the dart-only flight
        (CLEAR_DISTANCE by default; 0 < clear_distance < WATCH_DISTANCE).
      solver_stragglers: how a batch of lanes runs each step's Newton iterations (with lazy_newton;
        `mjxdart.runtime.straggler_loop.StragglerPolicy`). The default: two iterations with the whole
        batch, then the lanes still running in rounds of 1/16 of the batch, each lane through the
        same iterates, in batches of 1024 lanes or more (smaller ones, a search's, run in lockstep).
        On an H200 at 1/8 ms and 32768 lanes whole throws ran 1.11x faster (benchmarks/README.md).
        None: the whole batch until its slowest lane stops (a vmapped while loop).
    """

    trajectory: trajectory.TrajectoryConfig = trajectory.TrajectoryConfig()
    flight_dt: float = 1e-3
    flight_horizon: float = 1.0
    record: bool = False
    scan_unroll: int = 1
    restart_diverged: bool = True
    stop_after_handoff: bool = True
    lazy_newton: bool = True
    flight_stop_at_crossing: bool = True
    physics_substeps: int = 1
    watch_substeps: int | None = 1
    clear_distance: float = CLEAR_DISTANCE
    solver_stragglers: straggler_loop.StragglerPolicy | None = straggler_loop.StragglerPolicy()

    def __post_init__(self):
        if not isinstance(self.physics_substeps, int) or not 1 <= self.physics_substeps <= 256:
            raise ValueError(f"physics_substeps: {self.physics_substeps!r}, allowed an integer 1 .. 256")
        w = self.watch_substeps
        if w is not None and (not isinstance(w, int) or isinstance(w, bool) or not 1 <= w <= self.physics_substeps):
            raise ValueError(f"watch_substeps: {w!r}, allowed None or an integer 1 .. physics_substeps ({self.physics_substeps})")
        if not isinstance(self.clear_distance, (int, float)) or not 0.0 < self.clear_distance < WATCH_DISTANCE:
            raise ValueError(f"clear_distance: {self.clear_distance!r} m, allowed 0 < clear_distance < {WATCH_DISTANCE} m")
        if self.solver_stragglers is not None and not isinstance(self.solver_stragglers, straggler_loop.StragglerPolicy):
            raise ValueError(f"solver_stragglers: {self.solver_stragglers!r}, allowed None or a StragglerPolicy")

    @property
    def watch_steps(self) -> int:
        """Physics steps per control period after the handoff (watch_substeps, None: physics_substeps)."""
        return self.physics_substeps if self.watch_substeps is None else self.watch_substeps

    @property
    def physics_step(self) -> float:
        """The physics step, s: the control period (trajectory.dt) over physics_substeps."""
        return self.trajectory.dt / self.physics_substeps


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ThrowNoise:
    """Standard deviations of the execution noise of a robust evaluation (all >= 0).

    Attributes:
      release_timing: gripper-opening time jitter, s.
      joint_velocity: relative error of the release joint velocities (1 = 100 %).
      gripper_delay: extra (positive, half-normal) opening delay, s.
    """

    release_timing: jax.Array | float = 0.0
    joint_velocity: jax.Array | float = 0.0
    gripper_delay: jax.Array | float = 0.0


# The ThrowResult fields that flag a throw as not clean (the summary's flags, the sweep's journal,
# search.is_clean); saturated_before_release implies torque_saturated.
FLAGS = ("missed_board", "contact_after_release", "not_released", "diverged", "torque_saturated",
         "saturated_before_release")  # fmt: skip


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ThrowResult:
    """Outcome of one throw (add a leading batch axis under vmap).

    Attributes:
      hit_board: (2,) tip crossing in board coordinates (x right, y up), m; NaN where diverged.
      error: radial distance of the hit from the bull, m (+inf where diverged or not crossed).
      points, sector, ring: int32 score (see mjxdart.physics.board.score).
      time_of_flight: from the physical release to the board, s.
      release_time: first step after the opening command with no pad-dart contact, s (NaN: never).
      handoff_time: start of the dart-only flight, s: the first step with every pad CLEAR_DISTANCE
        from the released dart, else (never clear, or a recontact after it) the end of the full-scene phase.
      crossed: bool, the tip reached the board plane.
      missed_board: bool, the hit is off the 451 mm face (or no crossing).
      contact_after_release: bool, a pad touched the dart again after release.
      not_released: bool, the dart was still held at the end of the full-scene phase.
      diverged: bool, non-finite state anywhere.
      torque_saturated: bool, an arm servo reached its torque limit (at any simulated step).
      saturated_before_release: bool, ... before the dart left the fingers (it changed the throw).
      valid: bool, crossed and not diverged.
      release_velocity_error: |dart velocity - planned dart velocity| at the planned release, m/s.
      release_angle: angle between the dart axis and its velocity at release, rad.
      slip_angle: largest rotation of the dart relative to the gripper before release, rad.
      slip_translation: largest translation of the dart relative to the gripper before release, m.
      tracking_error: largest |q - q_plan| over the ramp up to release, rad.
      impact_angle_of_attack: at the board, rad.
      scene_steps: int32, full-scene steps simulated (the horizon, or fewer with
        RolloutConfig.stop_after_handoff).
      release_state: flight.DartState of the dart at the physical release (zeros if never released).
      series: dict of per-step arrays when `record` (t (N,), dart_pos (N, 3), slip_angle (N,),
        slip_translation (N,), pad_dist (N, 4), flight_path (M, 3)), else empty.
    """

    hit_board: jax.Array
    error: jax.Array
    points: jax.Array
    sector: jax.Array
    ring: jax.Array
    time_of_flight: jax.Array
    release_time: jax.Array
    handoff_time: jax.Array
    crossed: jax.Array
    missed_board: jax.Array
    contact_after_release: jax.Array
    not_released: jax.Array
    diverged: jax.Array
    torque_saturated: jax.Array
    saturated_before_release: jax.Array
    valid: jax.Array
    release_velocity_error: jax.Array
    release_angle: jax.Array
    slip_angle: jax.Array
    slip_translation: jax.Array
    tracking_error: jax.Array
    impact_angle_of_attack: jax.Array
    scene_steps: jax.Array
    release_state: flight.DartState
    series: dict


def initial_data(scene: scene_mod.Scene, chain: kinematics.ArmChain, q_start: jax.Array) -> mjx.Data:
    """mjx.Data at rest with the arm at q_start (7,) and the dart held in the settled grasp."""
    ix = scene.index
    rel_pos, rel_rot, finger_q = scene_mod.grasp_reference(scene)
    mx = scene.mjx_model
    d = mjx.make_data(mx)
    dtype = d.qpos.dtype
    pose = kinematics.forward(chain, q_start.astype(dtype))
    dart_pos = pose.link7_pos + pose.link7_rot @ jnp.asarray(rel_pos, dtype)
    dart_quat = flight.mat_to_quat(pose.link7_rot @ jnp.asarray(rel_rot, dtype))
    qpos = d.qpos.at[ix.arm_qpos].set(q_start.astype(dtype)).at[ix.finger_qpos].set(jnp.asarray(finger_q, dtype))
    qpos = qpos.at[ix.dart_qpos : ix.dart_qpos + 3].set(dart_pos).at[ix.dart_qpos + 3 : ix.dart_qpos + 7].set(dart_quat)
    return d.replace(qpos=qpos)


def _restart_state(scene: scene_mod.Scene, chain: kinematics.ArmChain, d0: mjx.Data, u0: jax.Array):
    """(qpos, qvel, qacc_warmstart, ctrl) a diverged lane restarts from: its own start state and first
    command where finite, else the held dart at scene.REFERENCE_ARM_Q with the arm servoed there."""
    ix = scene.index
    safe = mjx.kinematics(scene.mjx_model, initial_data(scene, chain, jnp.asarray(scene_mod.REFERENCE_ARM_Q, d0.qpos.dtype)))
    ok = jnp.all(jnp.isfinite(d0.qpos)) & jnp.all(jnp.isfinite(d0.qvel)) & jnp.all(jnp.isfinite(u0))
    closed, _ = scene_mod.finger_commands()
    u_safe = jnp.zeros_like(u0).at[jnp.asarray(ix.arm_actuators)].set(jnp.asarray(scene_mod.REFERENCE_ARM_Q, u0.dtype))
    u_safe = u_safe.at[jnp.asarray(ix.finger_actuators)].set(jnp.asarray(closed, u0.dtype))
    pick = lambda a, b: jnp.where(ok, a, b)  # noqa: E731
    return (pick(d0.qpos, safe.qpos), jnp.zeros_like(d0.qvel), jnp.zeros_like(d0.qacc_warmstart), pick(u0, u_safe))


# The mjx.Data fields one step reads from the step before: the loops carry only these, and each step
# rebuilds its Data from the model's blank one. Every other field (kinematics, contacts, constraint
# rows, solver state) is recomputed by mjx.step from them, so carrying it would only make every
# iteration write the whole Data (84 arrays) back into the loop state; with the state alone XLA
# can keep a step's intermediates inside the step (tests/test_rollout.py: the same results).
STATE_FIELDS = ("qpos", "qvel", "act", "qacc_warmstart", "time")


def _carried(d: mjx.Data) -> dict[str, jax.Array]:
    """What the loops carry of a step's Data: its STATE_FIELDS."""
    return {f: getattr(d, f) for f in STATE_FIELDS}


def _resumed(scene: scene_mod.Scene, carried: dict[str, jax.Array]) -> mjx.Data:
    """The mjx.Data the next step starts from: the model's blank Data with the carried state."""
    return mjx.make_data(scene.mjx_model).replace(**carried)


def _rel_pose(d: mjx.Data, ix: scene_mod.SceneIndex):
    """Dart pose in the link 7 frame (the frame of scene.grasp_reference)."""
    R7 = d.xmat[ix.link7_body]
    return R7.T @ (d.xpos[ix.dart_body] - d.xpos[ix.link7_body]), R7.T @ d.xmat[ix.dart_body]


def _angle_between(Ra: jax.Array, Rb: jax.Array) -> jax.Array:
    c = 0.5 * (jnp.trace(Ra.T @ Rb) - 1.0)
    return jnp.arccos(jnp.clip(c, -1.0, 1.0))


def _pad_distances(d: mjx.Data, ix: scene_mod.SceneIndex) -> jax.Array:
    """(4,) signed distances of the four pad-dart pairs (their contacts are the first ones: pairs only)."""
    return d._impl.contact.dist[: len(ix.pad_pairs)]


def _throw_setup(scene, chain, cfg: RolloutConfig, params: trajectory.ThrowParams, board: board_mod.BoardPose,
                 noise_key: jax.Array | None, noise: ThrowNoise | None):  # fmt: skip
    """(carry0, ctx) of one throw: the loop state at step 0 and the per-throw constants the steps read
    (command series, planned path, release bookkeeping, restart state, board)."""
    mx = scene.mjx_model
    if noise_key is not None and noise is not None:
        k_t, k_v, k_g = jax.random.split(noise_key, 3)
        params = params.replace(
            open_lead=params.open_lead
            - noise.release_timing * jax.random.normal(k_t)
            - noise.gripper_delay * jnp.abs(jax.random.normal(k_g)),
            v_release=params.v_release * (1.0 + noise.joint_velocity * jax.random.normal(k_v, (7,))),
        )
    plan = trajectory.make_plan(params, cfg.trajectory, chain=chain)
    ctrl, _ = trajectory.actuator_commands(scene, plan)
    d0 = initial_data(scene, chain, plan.q_start)
    dt = cfg.trajectory.dt
    dtype = d0.qpos.dtype
    ctrl = ctrl.astype(dtype)
    # Planned dart velocity at release (rigid grasp), for the release diagnostics.
    planned = kinematics.dart_release_state(chain, params.q_release, params.v_release)
    # mj_kinematics of the start state, so the first rel-pose reading is the grasp's.
    d0 = mjx.kinematics(mx, d0)
    reset_qpos, reset_qvel, reset_warm, reset_u = _restart_state(scene, chain, d0, ctrl[0])
    ctx = dict(
        ctrl=ctrl,
        plan_q=plan.q.astype(dtype),
        release_step_plan=jnp.round(plan.release_time / dt).astype(jnp.int32),
        open_step=jnp.ceil(plan.open_time / dt).astype(jnp.int32),
        planned_vel=planned.vel.astype(dtype),
        reset_qpos=reset_qpos,
        reset_qvel=reset_qvel,
        reset_warm=reset_warm,
        reset_u=reset_u,
        board=jax.tree.map(lambda x: jnp.asarray(x, dtype), board),
    )
    carry0 = dict(
        state=_carried(d0),
        released=jnp.zeros((), bool),
        release_step=jnp.full((), -1, jnp.int32),
        recontact=jnp.zeros((), bool),
        slip_angle=jnp.zeros((), dtype),
        slip_translation=jnp.zeros((), dtype),
        saturated=jnp.zeros((), bool),
        saturated_early=jnp.zeros((), bool),
        tracking=jnp.zeros((), dtype),
        vel_err=jnp.zeros((), dtype),
        rel_angle=jnp.zeros((), dtype),
        finite=jnp.ones((), bool),
        rel_qpos=jnp.zeros(7, dtype),
        rel_qvel=jnp.zeros(6, dtype),
        hand_step=jnp.full((), -1, jnp.int32),
        hand_qpos=jnp.zeros(7, dtype),
        hand_qvel=jnp.zeros(6, dtype),
        late_contact=jnp.zeros((), bool),
        done=jnp.zeros((), bool),
        stop_step=jnp.full((), -1, jnp.int32),
        stop_qpos=jnp.zeros(7, dtype),
        stop_qvel=jnp.zeros(6, dtype),
    )
    return carry0, ctx


def full_scene_step(cfg: RolloutConfig):
    """The step function (mjx.Model, mjx.Data) -> mjx.Data that the throw's full-scene phase runs:
    `newton.step` with cfg.solver_stragglers, or `mjx.step` with cfg.lazy_newton off."""
    return functools.partial(newton.step, stragglers=cfg.solver_stragglers) if cfg.lazy_newton else mjx.step


def _throw_step(scene, cfg: RolloutConfig, drag: drag_mod.DragModel, ctx: dict, c: dict, k: jax.Array,
                watch: bool | jax.Array = False):  # fmt: skip
    """One full-scene step k of one throw: (carry, record or None). A throw that is `done` (stopped
    after its handoff) keeps every output of its carry; only its mjx.Data moves on (a batch of
    throws steps in lockstep until all are done, and nothing of a done throw's result reads it).
    watch: a scalar bool, UNBATCHED under vmap (every lane of the batch has handed off): step this
    control period at the watch's cfg.watch_steps instead of cfg.physics_substeps (a batched one
    would mask every lane's carry at every physics step). False: the physics step."""
    ix = scene.index
    d = _resumed(scene, c["state"])
    dtype = d.qpos.dtype
    rel0_pos, rel0_rot = scene_mod.grasp_reference(scene)[:2]
    dead = ~c["finite"] & cfg.restart_diverged  # restarted (module docstring): still flagged diverged
    d = d.replace(
        qpos=jnp.where(dead, ctx["reset_qpos"], d.qpos),
        qvel=jnp.where(dead, ctx["reset_qvel"], d.qvel),
        qacc_warmstart=jnp.where(dead, ctx["reset_warm"], d.qacc_warmstart),
        ctrl=jnp.where(dead, ctx["reset_u"], ctx["ctrl"][k]),
    )
    torque_lim = jnp.asarray(ix.arm_torque_limit, dtype)
    mx = scene.physics_model(cfg.physics_substeps)

    def physics_step(d, m=mx):
        d = drag_mod.apply_to_data(drag, d, ix.dart_body, ix.dart_qpos, ix.dart_dof)
        return full_scene_step(cfg)(m, d)

    def saturated(force):
        return jnp.any(jnp.abs(force[ix.arm_actuators]) >= torque_lim * (1 - 1e-6))

    if cfg.physics_substeps == 1:
        d = physics_step(d)
        pad = _pad_distances(d, ix)
        touch_mid = sat_mid = jnp.zeros((), bool)
    else:  # the command held over every physics step of the control period (one compiled step body)
        u = d.ctrl

        def period(m, n):  # n physics steps of model m, the command held
            def sub(_, sc):
                di = physics_step(_resumed(scene, sc["state"]).replace(ctrl=u), m)
                pad_i = _pad_distances(di, ix)
                return dict(state=_carried(di), touch=sc["touch"] | jnp.any(pad_i < 0),
                            sat=sc["sat"] | saturated(di.actuator_force), pad=pad_i, xpos=di.xpos, xmat=di.xmat,
                            force=di.actuator_force)  # fmt: skip

            sc0 = dict(state=_carried(d), touch=jnp.zeros((), bool), sat=jnp.zeros((), bool),
                       pad=jnp.zeros(len(ix.pad_pairs), dtype), xpos=d.xpos, xmat=d.xmat, force=d.actuator_force)  # fmt: skip
            return jax.lax.fori_loop(0, n, sub, sc0)

        if watch is False or cfg.watch_steps == cfg.physics_substeps:
            sc = period(mx, cfg.physics_substeps)
        else:  # after the batch's handoffs: the watch's coarser step (RolloutConfig.watch_substeps), the
            # same compiled step body with the step count and the timestep as (unbatched) values
            h = jnp.where(watch, cfg.trajectory.dt / cfg.watch_steps, cfg.physics_step).astype(mx.opt.timestep.dtype)
            sc = period(mx.tree_replace({"opt.timestep": h}), jnp.where(watch, cfg.watch_steps, cfg.physics_substeps))
        # the end state of the control period, with the observables of its last physics step (the
        # poses, pad distances and forces mjx.step leaves: those of the state before that step)
        d = _resumed(scene, sc["state"]).replace(ctrl=u, xpos=sc["xpos"], xmat=sc["xmat"], actuator_force=sc["force"])
        pad, touch_mid, sat_mid = sc["pad"], sc["touch"], sc["sat"]
    touching = jnp.any(pad < 0)
    touched = touching | touch_mid  # at any physics step of this control period
    after_open = k >= ctx["open_step"]
    newly = jnp.logical_and(jnp.logical_and(after_open, ~touching), ~c["released"])
    released = jnp.logical_or(c["released"], newly)
    rel_p, rel_R = _rel_pose(d, ix)
    holding = ~released
    slip_a = jnp.where(holding, _angle_between(jnp.asarray(rel0_rot, dtype), rel_R), 0.0)
    slip_t = jnp.where(holding, jnp.linalg.norm(rel_p - jnp.asarray(rel0_pos, dtype)), 0.0)
    dart_qpos = d.qpos[ix.dart_qpos : ix.dart_qpos + 7]
    qv = d.qvel[ix.dart_dof : ix.dart_dof + 6]
    hand = released & (c["hand_step"] < 0) & jnp.all(pad > cfg.clear_distance)
    handed = (c["hand_step"] >= 0) | hand
    stop = _stops(cfg) & handed & jnp.all(pad > WATCH_DISTANCE)
    at_release = k == ctx["release_step_plan"]
    axis = d.xmat[ix.dart_body][:, 2]
    ang = jnp.arccos(jnp.clip(jnp.dot(axis, qv[:3]) / (jnp.linalg.norm(qv[:3]) + 1e-9), -1.0, 1.0))
    sat = sat_mid | saturated(d.actuator_force)
    before_release = k <= ctx["release_step_plan"]
    track = jnp.where(before_release, jnp.max(jnp.abs(d.qpos[ix.arm_qpos] - ctx["plan_q"][k])), 0.0)
    finite = jnp.logical_and(c["finite"], jnp.all(jnp.isfinite(d.qpos)) & jnp.all(jnp.isfinite(d.qvel)))
    out = dict(
        released=released,
        release_step=jnp.where(newly, k, c["release_step"]),
        recontact=jnp.logical_or(c["recontact"], jnp.logical_and(c["released"], touched)),
        slip_angle=jnp.maximum(c["slip_angle"], slip_a),
        slip_translation=jnp.maximum(c["slip_translation"], slip_t),
        saturated=jnp.logical_or(c["saturated"], sat),
        saturated_early=jnp.logical_or(c["saturated_early"], sat & ~c["released"]),
        tracking=jnp.maximum(c["tracking"], track),
        vel_err=jnp.where(at_release, jnp.linalg.norm(qv[:3] - ctx["planned_vel"]), c["vel_err"]),
        rel_angle=jnp.where(at_release, ang, c["rel_angle"]),
        finite=finite,
        rel_qpos=jnp.where(newly, dart_qpos, c["rel_qpos"]),
        rel_qvel=jnp.where(newly, qv, c["rel_qvel"]),
        hand_step=jnp.where(hand, k, c["hand_step"]),
        hand_qpos=jnp.where(hand, dart_qpos, c["hand_qpos"]),
        hand_qvel=jnp.where(hand, qv, c["hand_qvel"]),
        late_contact=jnp.logical_or(c["late_contact"], jnp.logical_and(c["hand_step"] >= 0, touched)),
        done=stop,
        stop_step=jnp.where(stop, k, -1),
        stop_qpos=dart_qpos,
        stop_qvel=qv,
    )
    out = {key: jnp.where(c["done"], c[key], v) for key, v in out.items()}
    out["state"] = _carried(d)
    rec = None
    if cfg.record:
        rec = dict(dart_pos=dart_qpos[:3], slip_angle=slip_a, slip_translation=slip_t, pad_dist=pad)
    return out, rec


def _throw_finish(scene, cfg: RolloutConfig, drag: drag_mod.DragModel, ctx: dict, c: dict, horizon, rec) -> ThrowResult:
    """The ThrowResult of one throw from its final carry: the dart-only flight from the handoff (or from
    where the full-scene phase ended), the hit, the score and the flags."""
    ix = scene.index
    dt = cfg.trajectory.dt
    qpos, qvel = c["state"]["qpos"], c["state"]["qvel"]
    simulated = jnp.where(c["done"], c["stop_step"] + 1, jnp.asarray(horizon, jnp.int32))
    # The flight starts at the handoff, or where phase 1 ended (no handoff, or a recontact after it).
    use_hand = (c["hand_step"] >= 0) & ~c["late_contact"]
    end_qpos = jnp.where(c["done"], c["stop_qpos"], qpos[ix.dart_qpos : ix.dart_qpos + 7])
    end_qvel = jnp.where(c["done"], c["stop_qvel"], qvel[ix.dart_dof : ix.dart_dof + 6])
    dart_qpos = jnp.where(use_hand, c["hand_qpos"], end_qpos)
    qv = jnp.where(use_hand, c["hand_qvel"], end_qvel)
    q = dart_qpos[3:]
    state = flight.DartState(pos=dart_qpos[:3], quat=q / jnp.linalg.norm(q), vel=qv[:3], omega=qv[3:])
    body = flight.dart_body_from_scene(scene)
    fl = flight.simulate_flight(body, drag, ctx["board"], state, cfg.flight_dt, cfg.flight_horizon, record_path=cfg.record,
                                stop_at_crossing=_flight_stops(cfg))  # fmt: skip
    finite = c["finite"] & jnp.all(jnp.isfinite(fl.hit_board))
    valid = finite & fl.crossed
    hit = jnp.where(finite, fl.hit_board, jnp.nan)
    error = jnp.where(valid, jnp.linalg.norm(fl.hit_board), jnp.inf)
    points, sector, ring = board_mod.score(jnp.where(valid, fl.hit_board, jnp.inf))
    release_time = jnp.where(c["release_step"] >= 0, (c["release_step"] + 1) * dt, jnp.nan)
    t_flight = jnp.where(use_hand, (c["hand_step"] + 1) * dt, simulated * dt)  # flight start, s
    series = {}
    if cfg.record:
        series = dict(t=(jnp.arange(cfg.trajectory.steps) + 1) * dt, flight_path=fl.path, **rec)
    return ThrowResult(
        hit_board=hit,
        error=error,
        points=points,
        sector=sector,
        ring=ring,
        time_of_flight=fl.time + t_flight - jnp.where(jnp.isfinite(release_time), release_time, t_flight),
        release_time=release_time,
        handoff_time=t_flight,
        crossed=fl.crossed,
        missed_board=~valid | (jnp.linalg.norm(jnp.where(valid, fl.hit_board, 1.0)) > board_mod.BOARD_RADIUS),
        contact_after_release=c["recontact"],
        not_released=~c["released"],
        diverged=~finite,
        torque_saturated=c["saturated"],
        saturated_before_release=c["saturated_early"],
        valid=valid,
        release_velocity_error=c["vel_err"],
        release_angle=c["rel_angle"],
        slip_angle=c["slip_angle"],
        slip_translation=c["slip_translation"],
        tracking_error=c["tracking"],
        impact_angle_of_attack=fl.angle_of_attack,
        scene_steps=simulated,
        release_state=flight.DartState(
            pos=c["rel_qpos"][:3], quat=c["rel_qpos"][3:], vel=c["rel_qvel"][:3], omega=c["rel_qvel"][3:]
        ),
        series=series,
    )


def _stops(cfg: RolloutConfig) -> bool:
    """Whether a throw's full-scene phase ends after its handoff (not with `record`: its series have the
    horizon's length)."""
    return cfg.stop_after_handoff and not cfg.record


def _flight_stops(cfg: RolloutConfig) -> bool:
    """Whether a throw's dart-only flight ends at the board crossing (RolloutConfig.flight_stop_at_crossing)."""
    return _stops(cfg) and cfg.flight_stop_at_crossing


def _horizon(cfg: RolloutConfig, n_steps):
    if n_steps is not None and cfg.record:
        raise ValueError("simulate_throw: n_steps (a dynamic horizon) cannot be combined with RolloutConfig.record")
    return cfg.trajectory.steps if n_steps is None else jnp.clip(jnp.asarray(n_steps, jnp.int32), 1, cfg.trajectory.steps)


def simulate_throw(
    scene: scene_mod.Scene,
    chain: kinematics.ArmChain,
    cfg: RolloutConfig,
    params: trajectory.ThrowParams,
    board: board_mod.BoardPose,
    drag: drag_mod.DragModel,
    noise_key: jax.Array | None = None,
    noise: ThrowNoise | None = None,
    n_steps: jax.Array | int | None = None,
) -> ThrowResult:
    """Simulates one throw. Args are one throw's (no batch axes); see the module docstring. For a batch
    use `simulate_throws`: a vmap of this function turns its stopping loop into a lane-masked one
    that selects every throw's whole mjx.Data each step (as fast on the CPU, batch 24: 0.449 vs
    0.444 s; not measured on a GPU, where that select is memory traffic) and rounds differently.

    n_steps: full-scene steps to simulate, a TRACED int <= cfg.trajectory.steps (the static length of
      the plan's time grid and command series); None: all of them. With it the phase is a loop with a
      dynamic trip count, so throws of different horizons share one compiled program (the search: a
      new target needs no new compile). Not with cfg.record (static series).
    """
    horizon = _horizon(cfg, n_steps)
    carry0, ctx = _throw_setup(scene, chain, cfg, params, board, noise_key, noise)
    # the watch's coarser step after the handoff only in the stopping loop (a cond on this throw's
    # own handoff, so a vmap of this function runs both branches: simulate_throws' loop does not)
    watch = (lambda c: c["hand_step"] >= 0) if _stops(cfg) else (lambda c: False)
    step = lambda c, k: _throw_step(scene, cfg, drag, ctx, c, k, watch(c))  # noqa: E731
    rec = None
    if cfg.record or (n_steps is None and not _stops(cfg)):
        c, rec = jax.lax.scan(step, carry0, jnp.arange(cfg.trajectory.steps), unroll=cfg.scan_unroll)
    elif _stops(cfg):
        _, c = jax.lax.while_loop(lambda kc: (kc[0] < horizon) & ~kc[1]["done"],
                                  lambda kc: (kc[0] + 1, step(kc[1], kc[0])[0]), (jnp.zeros((), jnp.int32), carry0))  # fmt: skip
    else:
        c = jax.lax.fori_loop(0, horizon, lambda k, c: step(c, k)[0], carry0)
    return _throw_finish(scene, cfg, drag, ctx, c, horizon, rec)


def widen(tree, n: int):
    """`tree` (a pytree of one throw's arrays) with a leading batch axis of n identical copies."""
    return jax.tree.map(lambda x: jnp.broadcast_to(x, (n,) + jnp.shape(x)), tree)


def simulate_throws(
    scene: scene_mod.Scene,
    chain: kinematics.ArmChain,
    cfg: RolloutConfig,
    params: trajectory.ThrowParams,
    boards: board_mod.BoardPose,
    drag: drag_mod.DragModel,
    noise_keys: jax.Array | None = None,
    noise: ThrowNoise | None = None,
    n_steps: jax.Array | int | None = None,
) -> ThrowResult:
    """A batch of throws: params and boards (and noise_keys, if given) with a leading batch axis B;
    drag, noise and n_steps shared. Returns a ThrowResult with the batch axis. Each throw's result is
    `simulate_throw`'s: the batch steps in lockstep (one vmapped mjx.step per step) and, with
    cfg.stop_after_handoff, ends its full-scene phase when every throw is done or at the horizon
    (a done throw keeps its outputs while the others finish).

    On a backend where one MJX call must stay narrow (chunking.lane_cap: jaxlib 0.10's CPU LAPACK
    hangs on wide batches), a wider batch runs as a lax.map over chunks of the cap inside the same
    program, each chunk with its own stopping loop."""
    lanes = lambda p, b, k: _simulate_lanes(scene, chain, cfg, p, b, drag, k, noise, n_steps)  # noqa: E731
    return chunking.map_lanes(lanes, chunking.lane_cap(), params, boards, noise_keys)  # None: a leafless pytree


def _simulate_lanes(scene, chain, cfg: RolloutConfig, params, boards, drag, noise_keys, noise, n_steps) -> ThrowResult:
    """simulate_throws for one batch, all lanes in one vmapped program."""
    if not _stops(cfg):  # every throw runs to the horizon: a vmap of simulate_throw is the same program
        if noise_keys is None:
            return jax.vmap(lambda p, b: simulate_throw(scene, chain, cfg, p, b, drag, n_steps=n_steps))(params, boards)
        one = lambda p, b, k: simulate_throw(scene, chain, cfg, p, b, drag, k, noise, n_steps)  # noqa: E731
        return jax.vmap(one)(params, boards, noise_keys)
    horizon = _horizon(cfg, n_steps)
    keys = noise_keys if noise_keys is not None else jnp.zeros(jax.tree.leaves(params)[0].shape[:1])
    setup = lambda p, b, k: _throw_setup(scene, chain, cfg, p, b, None if noise_keys is None else k, noise)  # noqa: E731
    carry0, ctx = jax.vmap(setup)(params, boards, keys)
    step = jax.vmap(lambda x, c, k, w: _throw_step(scene, cfg, drag, x, c, k, w)[0], in_axes=(0, 0, None, None))
    watch = lambda c: jnp.all(c["hand_step"] >= 0)  # noqa: E731  (unbatched: every lane has handed off)
    _, c = jax.lax.while_loop(lambda kc: (kc[0] < horizon) & ~jnp.all(kc[1]["done"]),
                              lambda kc: (kc[0] + 1, step(ctx, kc[1], kc[0], watch(kc[1]))), (jnp.zeros((), jnp.int32), carry0))  # fmt: skip
    return jax.vmap(lambda x, ci: _throw_finish(scene, cfg, drag, x, ci, horizon, None))(ctx, c)


def batched_throws(scene, chain, cfg: RolloutConfig, drag: drag_mod.DragModel):
    """jit(simulate_throws) over (params, board): a batch of throws, each with its own board."""
    return jax.jit(lambda params, boards: simulate_throws(scene, chain, cfg, params, boards, drag))


def plan_horizon(d: dict) -> int | None:
    """The dynamic horizon (simulate_throw's n_steps) a validated plan dict was simulated with: its
    trajectory.steps when the program ran on a longer grid (trajectory.grid_steps), else None."""
    return int(d["trajectory"]["steps"]) if d["trajectory"].get("grid_steps") is not None else None


def throw_from_plan(d: dict, record: bool = False):
    """A validated plan dict (mjxdart.io.plan_io.read_plan) -> (ThrowParams, RolloutConfig, BoardPose): the
    inputs that re-simulate it (`mjxdart simulate`, the paper-figure script). The config's time grid is
    that of the program which produced the plan's result (trajectory.grid_steps, if any: pass
    plan_horizon(d) as n_steps to replay it exactly), or with `record` the simulated horizon itself
    (a static scan that records per-step series)."""
    tp = d["trajectory"]["params"]
    params = trajectory.ThrowParams(
        q_release=jnp.asarray(tp["q_release"], jnp.float32),
        v_release=jnp.asarray(tp["v_release"], jnp.float32),
        t_up=float(tp["t_up"]),
        t_coast=float(tp["t_coast"]),
        t_down=float(tp["t_down"]),
        open_lead=float(tp["open_lead"]),
        **{k: float(tp[k]) for k in ("sep_accel", "sep_distance") if k in tp},
    )
    pos_lim = d["trajectory"].get("position_limit")
    cfg = RolloutConfig(
        trajectory=trajectory.TrajectoryConfig(
            kind=d["trajectory"]["kind"], dt=float(d["scene"]["timestep"]),
            steps=int(d["trajectory"]["steps"] if record else d["trajectory"].get("grid_steps") or d["trajectory"]["steps"]),
            position_limit=None if pos_lim is None else tuple(float(x) for x in pos_lim),
        ),
        record=record,
        physics_substeps=int(d["scene"].get("physics_substeps", 1)),
    )  # fmt: skip
    board = board_mod.BoardPose(centre=jnp.asarray(d["board"]["centre"]), rot=jnp.asarray(d["board"]["rot"]))
    return params, cfg, board


COMMANDS_TOL = 5e-4  # rad: a stored and a re-derived command series of the same version differ by float32
#   rounding only (jitted vs eager derivation: up to 8.3e-5 on the ballistic reference throw, 5e-7 on the
#   default plan); the servo feed-forward change moved the default plan's commands by 3e-3


def shared_commands(scene, chain, traj: trajectory.TrajectoryConfig):
    """jit(params -> (trajectory.Plan on traj's grid, ctrl (N, nu) servo and finger commands, qpos0
    (nq,) the settled grasp at rest it starts from)), built once per (scene, chain, traj) in a process:
    the throw program's own first stage (make_plan, actuator_commands, initial_data). Run eagerly, as
    it was, its few hundred small ops each compiled and dispatched on their own and, being small, never
    reached the persistent compile cache; one program does."""

    def derive(params: trajectory.ThrowParams):
        plan = trajectory.make_plan(params, traj, chain=chain)
        return plan, trajectory.actuator_commands(scene, plan)[0], initial_data(scene, chain, plan.q_start).qpos

    return _shared(scene, chain, ("commands", traj), lambda: jax.jit(derive))


def stored_commands_error(d: dict, scene, chain, cfg: RolloutConfig, params: trajectory.ThrowParams) -> float:
    """Largest difference between what a validated plan dict stores and what this mjxdart derives from
    its parameters on cfg's grid (throw_from_plan's): |u_stored - u_derived| over the command series
    (rad of servo command) and |qpos_stored - qpos_derived| over the initial state (rad, m). Above
    COMMANDS_TOL the plan is not the throw its parameters give: written by another version (e.g.
    before the servo feed-forward carried the integrator's implicit damping) or edited. A
    re-simulation then runs this version's commands, so it cannot reproduce the recorded hit."""
    stored = np.asarray(d["actuator_commands"]["ctrl"], np.float64)
    _, derived, qpos0 = shared_commands(scene, chain, cfg.trajectory)(params)
    derived = np.asarray(derived, np.float64)
    n = min(len(stored), len(derived))
    if n == 0 or stored.shape[1] != derived.shape[1]:
        return float("inf")
    q_stored = np.asarray(d["initial_state"]["qpos"], np.float64)
    q_derived = np.asarray(qpos0, np.float64)
    dq = float(np.max(np.abs(q_stored - q_derived))) if q_stored.shape == q_derived.shape else float("inf")
    return max(float(np.max(np.abs(stored[:n] - derived[:n]))), dq)


def throw_program(scene, chain, cfg: RolloutConfig, dynamic_horizon: bool = False):
    """jit(simulate_throws) over (params, boards) with the drag model as an unbatched ARGUMENT:
    the one program that both the search and `mjxdart simulate` run, so that a replay at the same
    batch width is bit-identical (a constant-folded drag, or another width, rounds differently) on a
    CPU. On a GPU two runs of one executable differ: 28 % of 32768 perturbed default-plan throws moved
    more than 1 mm, median 0.011 mm (H200, docs/sharp-bits.md). The run-to-run
    difference is not there with XLA_FLAGS=--xla_gpu_deterministic_ops=true, which runs 32 % slower.
    With `dynamic_horizon` it takes a 4th unbatched argument, the full-scene steps n_steps <=
    cfg.trajectory.steps (simulate_throw's), so one compile serves every horizon up to the grid's."""
    if dynamic_horizon:
        return jax.jit(lambda p, b, dm, n: simulate_throws(scene, chain, cfg, p, b, dm, n_steps=n))
    return jax.jit(lambda p, b, dm: simulate_throws(scene, chain, cfg, p, b, dm))


_SHARED: dict = {}


def _shared(scene, chain, key, build):
    """One jitted function per (scene object, chain contents, key) in a process. The scene is kept in
    the entry, so its id is not reused while the entry lives (load_scene returns one object per file)."""
    chain_bytes = tuple(np.asarray(x).tobytes() for x in jax.tree.leaves(chain))
    full = (id(scene), chain_bytes, key)
    if full not in _SHARED:
        _SHARED[full] = (scene, build())
    return _SHARED[full][1]


def shared_throw_program(scene, chain, cfg: RolloutConfig, dynamic_horizon: bool = False):
    """throw_program, built once per (scene, chain, cfg, dynamic_horizon) in a process: the search's
    lanes, `mjxdart simulate`'s replay and the tests then share one compile (a full-length MJX throw
    compiles in 30-90 s on a 2-core CPU) and, at one width, one program (bit-identical runs on a CPU;
    on a GPU see throw_program). Benchmarks that time compilation call throw_program itself."""
    return _shared(scene, chain, ("throw", cfg, dynamic_horizon), lambda: throw_program(scene, chain, cfg, dynamic_horizon))


@precise
def simulate_plan(d: dict, scene=None, drag=None, **config) -> ThrowResult:
    """A validated plan dict (mjxdart.io.plan_io.read_plan) re-simulated in MJX as its search ran it: its
    parameters on its time grid and horizon, at its physics step (scene.physics_substeps), with its
    drag model (drag.from_plan, unless `drag` is given), through the search's own program at the
    recorded batch width, so that on a CPU the recorded hit comes back exactly. One unbatched
    ThrowResult (hit_board (2,) m, error m, flags). The command series is this version's derivation
    from the parameters (stored_commands_error says whether it matches the stored one); the
    converged verdict is convergence.check_plan's (C MuJoCo float64, the stored commands). config:
    RolloutConfig fields to run with instead of the plan's (e.g. clear_distance=0.01, to replay it
    as another program would)."""
    scene = scene_mod.load_scene() if scene is None else scene
    chain = kinematics.chain_from_scene(scene)
    params, cfg, board = throw_from_plan(d)
    cfg = dataclasses.replace(cfg, **config) if config else cfg
    drag = drag_mod.from_plan(d) if drag is None else drag
    width = int(d["trajectory"].get("sim_batch", 1))
    horizon = plan_horizon(d)
    program = shared_throw_program(scene, chain, cfg, dynamic_horizon=horizon is not None)
    out = program(widen(params, width), widen(board, width), drag, *(() if horizon is None else (horizon,)))
    return jax.tree.map(lambda x: x[0], out)


BYTES_PER_THROW = 1.6e6  # device memory per throw at batch >= 8192 (H100, docs/history-benchmarks-1ms.md: 1.45-1.54 MB)


def chunked_throws(scene, chain, cfg: RolloutConfig, drag: drag_mod.DragModel, chunk: int | None = None, progress=None):
    """Like batched_throws, for batches of any size: (params, boards) -> ThrowResult, run in chunks that
    fit the device (mjxdart.runtime.chunking; `chunk` overrides the automatic size). Same results as one batch up
    to float rounding of the program width (see mjxdart.runtime.chunking); its program is
    shared_throw_program's, so a chunk as wide as an earlier batch of that program is not compiled again."""
    program = shared_throw_program(scene, chain, cfg)

    def run(params, boards):
        n = int(jax.tree.leaves(params)[0].shape[0])
        size = chunk or chunking.chunk_size(n, BYTES_PER_THROW)
        return chunking.map_in_chunks(lambda p, b: program(p, b, drag), size, params, boards, progress=progress)

    return run


_REPORT_SAMPLES = 400


_EVALUATORS: dict = {}


def _plan_evaluator(scene, kind: str, position_limit=None):
    """jit: params -> (q, qd, qdd, tau) sampled at _REPORT_SAMPLES points over the whole ramp."""

    chain = kinematics.chain_from_scene(scene)

    def run(params):
        total = 0.02 + trajectory.duration(params, kind) + 0.02
        t = jnp.linspace(0.0, 1.0, _REPORT_SAMPLES) * total
        cfg = trajectory.TrajectoryConfig(kind=kind, steps=_REPORT_SAMPLES, position_limit=position_limit)
        (q, qd, qdd), _, _ = trajectory.joint_trajectory(params, cfg, t, chain)
        return q, qd, qdd, trajectory.servo_torque(scene, q, qd, qdd)

    key = (str(scene.path), kind, position_limit)
    if key not in _EVALUATORS:
        _EVALUATORS[key] = jax.jit(run)
    return _EVALUATORS[key]


def ramp_limit_report(
    scene, params: trajectory.ThrowParams, limits, kind: str = "smooth", position_limit=None
) -> trajectory.LimitReport:
    """Limit use of the whole ramp (up, coast, down), sampled densely; one compile per (scene, kind,
    position_limit: TrajectoryConfig.position_limit)."""
    q, qd, qdd, tau = _plan_evaluator(scene, kind, position_limit)(params)
    return trajectory.limit_report(trajectory.Plan(t=None, q=q, qd=qd, qdd=qdd, finger=None, release_time=None,
                                                   open_time=None, q_start=None), tau, limits)  # fmt: skip


def _joint_peaks(scene, kind: str, position_limit=None):
    """params -> (4, 7): each joint's largest |q|, |qd|, |qdd| and |servo torque| over its ramp (rows in
    trajectory.LIMIT_FIELDS order), on the same samples as ramp_limit_report (traceable)."""
    run = _plan_evaluator(scene, kind, position_limit)
    return lambda params: jnp.stack([jnp.max(jnp.abs(x), axis=0) for x in run(params)])


def _peak_evaluator(scene, kind: str, position_limit=None):
    """jit(vmap(_joint_peaks)): params batched over n -> (n, 4, 7)."""
    key = ("peaks", str(scene.path), kind, position_limit)
    if key not in _EVALUATORS:
        _EVALUATORS[key] = jax.jit(jax.vmap(_joint_peaks(scene, kind, position_limit)))
    return _EVALUATORS[key]


def batched_limit_reports(
    scene, params: trajectory.ThrowParams, limits, kind: str = "smooth", position_limit=None
) -> list[trajectory.LimitReport]:
    """ramp_limit_report for every lane of params (batched over n) in one device call: n LimitReports.
    One compile per (scene, kind, position_limit, n). The closed loop's k reports took 32 calls (0.5 s
    on an H100) one lane at a time."""
    peaks = np.asarray(_peak_evaluator(scene, kind, position_limit)(params))
    return [trajectory.limit_report_from_peaks(p, limits) for p in peaks]


def _joint_ratios(scene, limits, kind: str, position_limit=None):
    """params -> (4, 7): _joint_peaks over the limits (traceable). max(|x|) / l is max(|x| / l) exactly:
    a correctly rounded division by a positive constant keeps the order."""
    peaks = _joint_peaks(scene, kind, position_limit)
    lim = jnp.asarray(np.stack([np.asarray(getattr(limits, f), np.float32) for f in trajectory.LIMIT_FIELDS]))
    return lambda params: peaks(params) / lim


def batched_limit_excess(scene, limits, kind: str, position_limit=None):
    """jit: params (batched over k) -> (k,) summed excess of the ramp's limit ratios over 1 (position,
    velocity, acceleration, inverse-dynamics torque; 0 = within every limit), on the same samples as
    ramp_limit_report. For the derivative-free search's fitness."""
    ratios = _joint_ratios(scene, limits, kind, position_limit)
    return jax.jit(jax.vmap(lambda params: jnp.sum(jnp.maximum(jnp.max(ratios(params), axis=1) - 1.0, 0.0))))


def batched_joint_use(scene, limits, kind: str, position_limit=None):
    """jit: params (batched over k) -> (k, 7) each joint's largest limit ratio over its ramp (|q|,
    |qd|, |qdd|, servo torque over the limits; 1 = at a limit), on the same samples as
    ramp_limit_report. For the closed loop's limit-aware steps (search.make_gauss_newton_step)."""
    ratios = _joint_ratios(scene, limits, kind, position_limit)
    return jax.jit(jax.vmap(lambda params: jnp.max(ratios(params), axis=0)))


# The arm stretched out horizontally: the largest gravity torque each joint can carry.
STRETCHED_Q = np.array([0.0, np.pi / 2, 0.0, 0.0, 0.0, 0.0, 0.0])


def torque_limited_acceleration(scene, limits, margin: float = 0.6, gravity: bool = False) -> np.ndarray:
    """(7,) rad/s^2 each joint can reach on its own: margin * (torque limit - worst gravity torque) /
    (M_ii + scene.index.arm_implicit_inertia) at the reference pose (M includes the armature: the
    reflected rotor inertia dominates J1-J4 and the wrist; the second term is the integrator's
    implicit servo damping, which the clamped servo force also drives), capped by the preset's
    acceleration. The worst gravity torque is that of the arm
    stretched horizontally (STRETCHED_Q), if `gravity`: without it the shoulder (J2), which holds the
    arm up, is planned past its 320 N m (default board, 'paper' preset); with it the release NLP
    found 1 feasible start of 256 instead of 7 on the CPU, so it is off by default for now. The
    margin leaves torque for the coupling terms."""
    import mujoco

    m = scene.arm_model
    g = np.zeros(7)
    if gravity:
        dg = mujoco.MjData(m)
        dg.qpos[:7] = STRETCHED_Q
        mujoco.mj_forward(m, dg)
        g = np.abs(dg.qfrc_bias[:7])
    inertia = kinematics.chain_from_scene(scene).inertia_diag  # M_ii at REFERENCE_ARM_Q + the implicit term
    a = margin * np.maximum(np.asarray(limits.torque) - g, 0.0) / inertia
    return np.minimum(a, np.asarray(limits.acceleration))


COAST_KINDS = trajectory.COAST_KINDS
RELEASE_DELAY = 0.033  # s from the opening command to the loss of grip (measured, see ThrowParams)
RELEASE_MARGIN = 0.01  # s: the grip is lost this far inside the coast, not at its junction with the ramp
# Trapezoid kind: the dart is let go AT the planned release (mid-coast), so the flight starts from the
# state the NLP predicted from. Under the default board's ~50 m/s^2 tool accelerations the grip goes
# sooner than RELEASE_DELAY: a 0.023 s lead lost it 7 ms before to 5 ms after the planned release on
# three shaped default-board throws (C MuJoCo, 10 solver iterations); the default 0.043 s lead (start
# of the coast) left at 12-20 ms before, 0.5-1.3 m/s off the planned dart velocity.
TRAPEZOID_OPEN_LEAD = 0.023


def default_open_lead(t_coast: float, kind: str) -> float:
    """Opening-command lead (s before the planned release) so that the grip is lost RELEASE_MARGIN into
    the coast (smooth, ballistic), at the planned release (trapezoid), or at the release (paper kinds)."""
    if kind == "trapezoid":
        return TRAPEZOID_OPEN_LEAD
    if kind == "unloaded":  # the grip goes RELEASE_DELAY after the command, at the unloaded coast's middle
        return RELEASE_DELAY
    if kind in COAST_KINDS:
        return 0.5 * t_coast + RELEASE_DELAY - RELEASE_MARGIN
    return RELEASE_DELAY


def plan_ramp_times(scene, q_r, v_r, limits, kind: str = "smooth", t_coast: float = 0.08, a_max=None, position_limit=None,
                    start: float = 1.1, growth: float = 1.25, tries: int = 7):  # fmt: skip
    """ThrowParams for a release state: t_up = t_down = `start` x trajectory.min_ramp_time (>= 0.1 s),
    lengthened by `growth` steps (`tries` ramps in all) until the plan respects every limit of the
    preset; if none does, the one whose worst limit ratio is smallest. Longer ramps lower the torque
    but travel further (v T / 2), so with ramp-room rows from the torque left after gravity
    (ReleaseProblem.ramp_torque) the search starts at exactly the rows' ramp (start 1.0) and grows
    in small steps. `position_limit` as TrajectoryConfig's (the rollout must use the same).
    Returns (params, LimitReport). One release state of plan_ramp_times_batched."""
    Z = np.concatenate([np.asarray(q_r, np.float32), np.asarray(v_r, np.float32)])[None]
    a_max = None if a_max is None else np.asarray(a_max)[None]
    params, reports = plan_ramp_times_batched(scene, Z, limits, kind, t_coast, a_max, position_limit, start, growth, tries)
    return jax.tree.map(lambda x: x[0], params), reports[0]


def _ramp_params(Z: np.ndarray, t_up: np.ndarray, t_coast: float, kind: str) -> trajectory.ThrowParams:
    """ThrowParams batched over k: release states Z (k, 14) [q rad; v rad/s], symmetric ramps t_up (k,) s."""
    k = len(Z)
    full = lambda x: jnp.full((k,), x, jnp.float32)  # noqa: E731
    return trajectory.ThrowParams(
        q_release=jnp.asarray(Z[:, :7], jnp.float32),
        v_release=jnp.asarray(Z[:, 7:], jnp.float32),
        t_up=jnp.asarray(t_up, jnp.float32),
        t_coast=full(t_coast if kind in COAST_KINDS else 0.0),
        t_down=jnp.asarray(t_up, jnp.float32),
        open_lead=full(default_open_lead(t_coast, kind)),
        sep_accel=full(trajectory.ThrowParams.sep_accel),  # the dataclass defaults, batched like every field
        sep_distance=full(trajectory.ThrowParams.sep_distance),
    )


def plan_ramp_times_batched(scene, Z, limits, kind: str = "smooth", t_coast: float = 0.08, a_max=None,
                            position_limit=None, start: float = 1.1, growth: float = 1.25, tries: int = 7,
                            at_once: bool | None = None):  # fmt: skip
    """plan_ramp_times for k release states Z (k, 14) [q rad; v rad/s] at once: each round checks one
    ramp length of every lane still over a limit in one device call (batched_limit_reports), so k
    lanes take at most `tries` calls instead of up to k x tries (the search's 32 lanes: 3.0 s on an
    H100 one lane at a time). a_max: None (torque_limited_acceleration), (7,) or (k, 7) rad/s^2.
    at_once: check all `tries` lengths of every lane in ONE call of k x tries lanes instead (the same
    choice: the lengths are the same float64 sequence); None: where the default backend is a GPU,
    whose calls of this size cost a launch-bound ~0.3 s whatever their width (a warm target's ramps
    took 2-3 s there, a few calls in a row), not on a CPU, where width is compute.
    Returns (params batched over k, k LimitReports); lane j is exactly plan_ramp_times' choice for
    Z[j], up to the float rounding of the batched evaluation."""
    Z = np.asarray(Z, np.float32)
    k = len(Z)
    a_max = torque_limited_acceleration(scene, limits) if a_max is None else np.asarray(a_max)
    a_max = np.broadcast_to(a_max, (k, 7))
    # python max, as one lane at a time: a NaN release speed gives the 0.1 s floor, not a NaN ramp
    t_up = np.array([max(0.1, start * trajectory.min_ramp_time(Z[j, 7:], a_max[j], kind)) for j in range(k)])
    lengths = [t_up]  # the lengths each lane tries, in order (one growth step each, as the rounds take them)
    for _ in range(tries - 1):
        lengths.append(lengths[-1] * growth)
    if at_once is None:
        at_once = jax.default_backend() == "gpu"
    best_t, best_worst, reports = t_up.copy(), np.full(k, np.inf), [None] * k
    done = np.zeros(k, bool)
    if at_once:
        T = np.stack(lengths, axis=1)  # (k, tries)
        flat = batched_limit_reports(scene, _ramp_params(np.repeat(Z, tries, axis=0), T.reshape(-1), t_coast, kind),
                                     limits, kind, position_limit)  # fmt: skip

        def round_reports(i):  # round i's k reports, from the one call
            return [flat[j * tries + i] for j in range(k)]
    else:

        def round_reports(i):  # one call per round; lanes already done re-run at their kept length
            params = _ramp_params(Z, np.where(done, best_t, lengths[i]), t_coast, kind)
            return batched_limit_reports(scene, params, limits, kind, position_limit)

    for i in range(tries):
        t_i = lengths[i]
        reps = round_reports(i)
        for j in np.nonzero(~done)[0]:
            worst = reps[j].worst
            if reports[j] is None or worst < best_worst[j] or not reps[j].violated:
                best_t[j], best_worst[j], reports[j] = t_i[j], worst, reps[j]
            done[j] = not reps[j].violated
        if done.all():
            break
    return _ramp_params(Z, best_t, t_coast, kind), reports


# A configuration whose tool points 18 deg up and forward, 1.13 m high, with a well-conditioned
# Jacobian for that direction (found by a random search minimising the joint speeds of the throw).
REFERENCE_THROW_Q = np.array([-0.737, -0.706, -0.247, -1.09, 1.022, 1.149, 1.569])


def reference_throw(scene, chain, tool_speed: float = 2.0, distance: float = 0.8):
    """A fixed, limit-respecting throw for tests and benchmarks (no NLP involved).

    The arm at REFERENCE_THROW_Q moves its tool in pure translation along the dart axis at
    `tool_speed` (v = J^+ [s a; 0]); smooth ramps of 0.3 s. The board is placed where the vacuum
    predictor says this dart lands, `distance` metres ahead, facing back along the throw.
    Returns (ThrowParams, BoardPose).
    """
    q_r = jnp.asarray(REFERENCE_THROW_Q, jnp.float32)
    pose = kinematics.forward(chain, q_r)
    a = pose.tool_rot[:, 1]
    J_p, J_r = kinematics.point_jacobian(pose, pose.tool_pos)
    J = jnp.concatenate([J_p, J_r])
    v_r = J.T @ jnp.linalg.solve(J @ J.T, jnp.concatenate([tool_speed * a, jnp.zeros(3)]))
    params = trajectory.ThrowParams(
        q_release=q_r, v_release=v_r, t_up=0.3, t_coast=0.08, t_down=0.3, open_lead=default_open_lead(0.08, "ballistic")
    )
    body = flight.dart_body_from_scene(scene)
    state = kinematics.dart_release_state(chain, q_r, v_r)
    x0 = float(pose.tool_pos[0])
    probe = board_mod.facing_robot([x0 + distance, 0.0, 1.0], base=(x0 - 1.0, 0.0))
    hit = flight.vacuum_hit(body, jax.tree.map(jnp.asarray, probe), state)
    return params, board_mod.facing_robot(np.asarray(hit.hit_world), base=(x0 - 1.0, 0.0))
