"""Throw trajectories through a release state (q_r, v_r), as pure JAX functions of their parameters.

Four ramp kinds, all sampled on a fixed time grid t_k = k dt and returning q, qd, qdd (N, 7):

* `paper_linear` -- the seed paper's final method (section III-E3): a straight line in configuration
  space along v_r with constant acceleration up to the release (Eq. 3) and constant deceleration
  after it (Eq. 4). Its acceleration jumps from +a to -a exactly at release, which is what dragged
  the paper's darts: the gripper starts braking the instant the fingers are asked to let go.
* `smooth` -- mjxdart's ramp for accuracy: a quintic from rest to (q, v_r, qdd = 0), a constant
  joint-velocity "coast" of duration t_coast centred on the release configuration, and a quintic back
  to rest. Velocity is at its peak and acceleration is zero throughout the coast, so a release
  anywhere in it leaves at ~v_r: a timing error of dt moves the hit by ~|v| dt along the flight path
  instead of by the ramp's acceleration times dt (see the dart-physics facts, 0.8-3.9 cm/ms).
  But a constant joint velocity is a CURVED tool path: the gripper accelerates sideways (~v^2/r)
  while the dart, once let go, flies straight, so the dart drifts onto the slowly opening pads.
* `trapezoid` -- the smooth ramp's layout (ramp up, coast of t_coast centred on the release, ramp
  down) with each ramp's acceleration a trapezoid in time instead of the quintic's bell: jerk phases
  of TRAPEZOID_JERK_FRACTION of the ramp at each end, constant acceleration between. q, qd and qdd
  are continuous (jerk is piecewise constant). Reaching v takes T = v / (a (1 - f)) = 1.25 v / a at
  peak acceleration a (quintic: 1.5 v / a), and both ramps travel v T / 2, so at the same peak
  acceleration the trapezoid needs 17 % less time and joint travel: 0.625 v^2 / a per ramp instead
  of 0.75 v^2 / a. That is what the default board's release states lack (range and torque).
* `ballistic` -- the smooth ramp with its coast replaced by a task-space segment
  (mjxdart.planning.task_space) in which the gripper moves exactly as the free dart would (COM on the
  gravity parabola, orientation turning at the release angular velocity). Pads and dart then have
  no relative motion while the WSG opens: the loss of grip may come at any instant of the coast and
  the dart leaves with the same flight, and the pads part from the barrel instead of sweeping into
  it. The quintics join the coast matching q, qd and qdd. It releases cleanly where the arm can
  afford it (the 2 m/s reference throw: no recontact, 4.3 mm from the rigid prediction), but the
  fast release states of the default board would need ~10x the torque-limited joint accelerations
  to keep the gripper on the dart's parabola (release NLP with ReleaseProblem.coast_accel: no
  feasible start), so `smooth` stays the search default.
* `unloaded` -- trapezoid-like ramps around an UNLOADED coast: through the coast the dart point
  follows the free dart's gravity parabola, at each instant with the joint accelerations that cost
  the least |tau / tau_max|^2 (mjxdart.physics.unloading.coast_nodes; the gripper's orientation is left
  free, which is what keeps it within the torque limits where `ballistic`'s orientation task is not).
  The pads then carry nothing while they open, so the dart leaves on the same flight whenever they
  part and the physics step resolves the release (mjxdart.reference.convergence). Each joint's ramp up ends
  in the coast's start state and its ramp down starts from the coast's end state, velocity AND
  acceleration (trapezoid_ramp_to: the last jerk phase runs to the coast's acceleration instead of
  to zero), so q, qd and qdd are continuous and the ramps carry the coast's acceleration on rather
  than braking it and picking it up again. The coast adds speed and torque the trapezoid did not
  have: the release NLP's coast_unload rows bound them at the coast's ends, the limit reports check
  the whole plan.
* `task_linear` -- the seed paper's first method (section III-E1): the dart point on a straight
  task-space line with constant acceleration to the release velocity and constant deceleration
  after it, by differential IK (mjxdart.planning.task_space). It may leave the joint range or collide: the
  limit report and mjxdart.physics.collision say so.

`ballistic` and `task_linear` need the arm's kinematic chain (argument `chain`).

The gripper schedule is the WSG's: closed (squeezing) until `t_open`, then a minimum-time
trapezoidal profile to the open width at the WSG's relative speed/acceleration limits
(0.42 m/s, 5 m/s^2 between the fingers, i.e. 0.21 m/s and 2.5 m/s^2 per finger).

`actuator_commands` turns a plan into the full command series of the scene's servos:
u = q_des + (kv qd_des + tau_ff) / kp, with tau_ff from inverse dynamics of the welded-dart arm
model (mjx.inverse), so a throw is defined by its command series alone and replays in C MuJoCo.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from mjxdart.modes import COAST_KINDS, FIT_KINDS, KINDS, TRAPEZOID_KINDS, TrajectoryKind  # noqa: F401 (re-exported)
from mjxdart.physics import kinematics
from mjxdart.physics import scene as scene_mod
from mjxdart.planning import task_space

WSG_REL_SPEED = 0.42  # m/s between the fingers
WSG_REL_ACCEL = 5.0  # m/s^2 between the fingers
NEEDS_CHAIN = ("ballistic", "task_linear", "unloaded")
DEFAULT_T_COAST = {"smooth": 0.08, "ballistic": 0.08, "trapezoid": 0.04, "unloaded": 0.06}  # s, the search's coast per kind
TRAPEZOID_JERK_FRACTION = 0.2  # each jerk phase of a trapezoid ramp, as a fraction of the ramp time
# Ramp time from rest to v at peak acceleration a is RAMP_TIME_FACTOR[kind] * v / a.
RAMP_TIME_FACTOR = {
    "smooth": 1.5,
    "ballistic": 1.5,
    "trapezoid": 1.0 / (1.0 - TRAPEZOID_JERK_FRACTION),
    "unloaded": 1.0 / (1.0 - TRAPEZOID_JERK_FRACTION),
    "paper_linear": 1.0,
    "task_linear": 1.0,
}


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ThrowParams:
    """The searched throw parameters (a small pytree; every field may be traced).

    Attributes:
      q_release: (7,) joint angles at release, rad.
      v_release: (7,) joint velocities at release, rad/s.
      t_up: ramp-up duration (rest -> release state), s.
      t_coast: constant-velocity (smooth) or free-dart (ballistic) segment centred on the release, s.
      t_down: ramp-down duration (release -> rest), s.
      open_lead: how long before the release time the gripper opening is commanded, s. The WSG's
        fingers lose the dart ~33 ms after the opening command (measured in this scene: the squeeze
        of GRASP_FORCE / kp has to be undone at 2.5 m/s^2 per finger), so the default
        t_coast / 2 + 0.033 lets go at the start of the coast.
      sep_accel, sep_distance: (ballistic only) after the coast the gripper keeps falling with the dart
        but decelerates along the release velocity, the deceleration ramping linearly from 0 to
        sep_accel (m/s^2; no acceleration step), until the dart has slid sep_distance (m) out of the
        open jaws along its own axis; only then does the joint-space quintic brake to rest. Without it
        the braking quintic's curved path swept a pad into the barrel ~0.1 s after release (C MuJoCo
        replay of the reference throw). Needs a release speed above sep_accel t_sep / 2 (1.1 m/s at
        the defaults; t_sep = sqrt(6 sep_distance / sep_accel) = 0.12 s; 35 mm takes the barrel's
        rear end past the front pads). Following gravity through the separation raises the joint
        speeds of slow throws (the 2 m/s reference throw's elbow saturates in the follow-through).
    """

    q_release: jax.Array
    v_release: jax.Array
    t_up: jax.Array | float = 0.35
    t_coast: jax.Array | float = 0.08
    t_down: jax.Array | float = 0.25
    open_lead: jax.Array | float = 0.073
    sep_accel: jax.Array | float = 15.0
    sep_distance: jax.Array | float = 0.035

    def replace(self, **changes) -> ThrowParams:
        return dataclasses.replace(self, **changes)


@dataclasses.dataclass(frozen=True)
class TrajectoryConfig:
    """Static settings of the time grid and the ramp kind.

    Attributes:
      kind: one of KINDS.
      dt: grid step = scene timestep, s.
      steps: number of grid points N (the rollout horizon of the full scene).
      t_start: idle time at rest before the ramp starts, s.
      nodes: differential-IK integration steps per side of the release (ballistic, task_linear).
      position_limit: (7,) tuple, rad, or None (smooth and trapezoid only). When given, the ramp's
        rest ends are pulled in towards the coast so that they stay LIMIT_MARGIN inside the range:
        the quintic's travel shrinks from v T / 2 to at most 0.8 v T / 2 (below that it would first
        move backwards); the trapezoid's joints ramp over shorter times of their own
        (trapezoid_ramp_times). Either at the price of a higher peak acceleration (the limit report
        checks torque).
    """

    kind: str = "smooth"
    dt: float = 0.001
    steps: int = 600
    t_start: float = 0.02
    nodes: int = 16
    position_limit: tuple | None = None

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"trajectory kind {self.kind!r}: allowed {', '.join(KINDS)}")
        if self.position_limit is not None and self.kind not in FIT_KINDS:
            raise ValueError(f"position_limit: only the 'smooth' and 'trapezoid' kinds shorten their ramps, not {self.kind!r}")


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Plan:
    """A sampled throw plan (N grid points).

    Attributes:
      t: (N,) s.  q, qd, qdd: (N, 7) rad, rad/s, rad/s^2.
      finger: (N, 2) finger servo commands, m.
      release_time: planned release (release state reached), s.
      open_time: gripper opening commanded, s.
      q_start: (7,) configuration at rest at t = 0, rad.
    """

    t: jax.Array
    q: jax.Array
    qd: jax.Array
    qdd: jax.Array
    finger: jax.Array
    release_time: jax.Array
    open_time: jax.Array
    q_start: jax.Array


def _quintic(p0, v0, p1, v1, T, s):
    """Quintic from (p0, v0, a=0) to (p1, v1, a=0) over T, at times s in [0, T]: (p, v, a), vectorised."""
    zero = jnp.zeros_like(v0)
    return task_space.quintic(p0, v0, zero, p1, v1, zero, T, s)


def trapezoid_ramp(v: jax.Array, T: jax.Array, s: jax.Array, f: float = TRAPEZOID_JERK_FRACTION):
    """Ramp from rest (p = 0, qd = 0, qdd = 0) to (qd = v, qdd = 0) over T with a trapezoidal acceleration.

    Jerk +j for f T, constant acceleration a = v / (T (1 - f)) for (1 - 2 f) T, jerk -j for f T
    (j = a / (f T)). The acceleration is symmetric about T / 2, so the velocity is point-symmetric about
    (T / 2, v / 2) and the travel is v T / 2.

    Args:
      v: (..., 7) end velocity, rad/s.  T: ramp time, s (broadcasts).  s: times in [0, T], s,
        broadcasting against v (values outside are clipped).  f: jerk-phase fraction in (0, 0.5].
    Returns:
      (p, pd, pdd) with p the travel from the start, rad; rad/s; rad/s^2.
    """
    s = jnp.clip(s, 0.0, T)
    tj = f * T
    a = v / (T * (1.0 - f))
    j = a / tj

    def rise(x):  # the first jerk phase at time x in [0, tj]: (p, pd, pdd)
        return j * x**3 / 6.0, 0.5 * j * x**2, j * x

    p1, v1, _ = rise(tj)
    m = jnp.clip(s - tj, 0.0, T - 2.0 * tj)
    mid = (p1 + v1 * m + 0.5 * a * m**2, v1 + a * m, a + 0.0 * m)
    r = jnp.clip(T - s, 0.0, tj)  # time to the end, in the last jerk phase
    pr, vr, ar = rise(r)
    end = (0.5 * v * T - v * r + pr, v - vr, ar)
    first = rise(jnp.minimum(s, tj))
    out = tuple(jnp.where(s < tj, a1, jnp.where(s <= T - tj, a2, a3)) for a1, a2, a3 in zip(first, mid, end, strict=True))
    return out


def trapezoid_ramp_to(v: jax.Array, a_end: jax.Array, T: jax.Array, s: jax.Array, f: float = TRAPEZOID_JERK_FRACTION):
    """Ramp from rest (p = 0, qd = 0, qdd = 0) to (qd = v, qdd = a_end) over T: trapezoid_ramp's
    acceleration profile, except that its last jerk phase runs from the plateau to a_end instead of
    to 0 (the plateau then is (v - a_end f T / 2) / (T (1 - f))). With a_end = 0 it is trapezoid_ramp.

    Args:
      v, a_end: (..., 7) end velocity rad/s and end acceleration rad/s^2.  T: ramp time, s
        (broadcasts).  s: times in [0, T], s (clipped).  f: jerk-phase fraction in (0, 0.5].
    Returns:
      (p, pd, pdd): travel from the start, rad; rad/s; rad/s^2.
    """
    tj = f * T
    p, pd, pdd = trapezoid_ramp(v - 0.5 * a_end * tj, T, s, f)
    x = jnp.clip(jnp.clip(s, 0.0, T) - (T - tj), 0.0, tj)  # time into the last jerk phase
    k = a_end / tj
    return p + k * x**3 / 6.0, pd + 0.5 * k * x**2, pdd + k * x


LIMIT_MARGIN = 0.02  # rad kept free at the joint stops by the smooth ramp's rest ends


def smooth_segments(params: ThrowParams, position_limit=None):
    """(q_start, q_coast_begin, q_coast_end, q_end) (7,) of the smooth ramp.

    Quintic ramp-up to velocity v over t_up from rest covers v t_up / 2 (the quintic from rest to v
    with zero end accelerations has mean velocity v/2), and likewise the ramp-down. With a
    position_limit (7,) the travel is shortened (down to 0.8 v T / 2) where the range ends sooner.
    """
    q_r, v_r = params.q_release, params.v_release
    q_cb = q_r - 0.5 * params.t_coast * v_r
    q_ce = q_r + 0.5 * params.t_coast * v_r
    up, down = 0.5 * params.t_up * v_r, 0.5 * params.t_down * v_r
    if position_limit is not None:
        lim = jnp.asarray(position_limit, v_r.dtype) - LIMIT_MARGIN
        sgn = jnp.sign(v_r)
        fit = lambda travel, room: sgn * jnp.clip(room, 0.8 * jnp.abs(travel), jnp.abs(travel))  # noqa: E731
        up = fit(up, lim + sgn * q_cb)
        down = fit(down, lim - sgn * q_ce)
    return q_cb - up, q_cb, q_ce, q_ce + down


TRAPEZOID_MIN_FRACTION = 0.6  # shortest per-joint trapezoid ramp under a position_limit, x t_up (or t_down)


def trapezoid_ramp_times(params: ThrowParams, position_limit=None):
    """Per-joint ramp durations (T_up, T_down), each (7,) s, of the trapezoid kind.

    Without a position_limit every joint ramps over t_up and t_down. With one, a joint whose travel
    v T / 2 would leave the range (less LIMIT_MARGIN) ramps over the shorter 2 room / |v| instead,
    ending at the same release time (it rests until then), down to TRAPEZOID_MIN_FRACTION of the
    ramp: the slowest joint sets t_up, but the others need not travel as far as it does. A shorter
    ramp needs 1 / fraction x the acceleration; the limit report checks the torque.
    """
    v = params.v_release
    t_up = jnp.broadcast_to(jnp.asarray(params.t_up, v.dtype), v.shape)
    t_down = jnp.broadcast_to(jnp.asarray(params.t_down, v.dtype), v.shape)
    if position_limit is None:
        return t_up, t_down
    lim = jnp.asarray(position_limit, v.dtype) - LIMIT_MARGIN
    sgn, speed = jnp.sign(v), jnp.maximum(jnp.abs(v), 1e-6)
    half = 0.5 * params.t_coast * v
    room_up = lim + sgn * (params.q_release - half)  # from the coast's start back to the stop behind it
    room_down = lim - sgn * (params.q_release + half)  # from the coast's end on to the stop ahead
    fit = lambda T, room: jnp.clip(2.0 * room / speed, TRAPEZOID_MIN_FRACTION * T, T)  # noqa: E731
    return fit(t_up, room_up), fit(t_down, room_down)


# The task-space kinds' differential-IK nodes are one jitted program per node count, shared by every
# grid (cfg.dt, cfg.steps) and inlined under an outer jit. Called eagerly, the RK4 scans were compiled
# again at every call (their bodies close over the release frame): 9-10 s per ballistic plan on the
# 2-core CPU; jitted, the first plan takes 19 s (with the plan's other first compiles), later ones
# 0.04 s, and the CLI's persistent compilation cache (mjxdart.runtime.compile_cache) keeps it across runs.
# task_space.two_sided runs both sides and every piece in one scan with the RK4 stages as a loop, so
# the velocity field compiles twice instead of 21 times: the ballistic nodes' compile 25.8 -> 7.0 s
# (Intel 2-core CPU, float32; float64 nodes equal to 3e-12 rad/s^2).
@functools.partial(jax.jit, static_argnames=("nodes",))
def _ballistic_nodes(params: ThrowParams, chain, nodes: int):
    """(tau (M,), q, qd, qdd (M, 7)): the ballistic kind's coast and separation by differential IK."""
    q_r, v_r = params.q_release, params.v_release
    half = 0.5 * params.t_coast
    t_sep = separation_time(params)
    speed = jnp.linalg.norm(task_space.release_frame(chain, q_r, v_r)[2])
    beta = params.sep_accel / jnp.maximum(speed, 1e-6) / t_sep  # 1/s^2: ramp of the arc-rate deceleration

    def arc(tau):
        late = jnp.maximum(tau - half, 0.0)
        return tau - beta * late**3 / 6.0, 1.0 - 0.5 * beta * late**2

    f = task_space.velocity_field(chain, q_r, v_r, arc, 1.0)
    return task_space.two_sided(f, q_r, half, half + t_sep, nodes, tau_breaks=(half,))


@functools.partial(jax.jit, static_argnames=("nodes",))
def _unload_nodes(params: ThrowParams, chain, tau_max, nodes: int):
    """(tau (M,), delta, delta_d, delta_dd (M, 7)): the `unloaded` kind's coast as a correction to the
    constant-velocity coast q_r + v_r tau over tau in [-t_coast/2, t_coast/2]."""
    from mjxdart.physics import unloading

    q_r, v_r = params.q_release, params.v_release
    tau, q, qd, qdd = unloading.coast_nodes(chain, q_r, v_r, 0.5 * params.t_coast, tau_max, nodes)
    return tau, q - q_r - v_r * tau[:, None], qd - v_r, qdd


def _unloaded_segments(params: ThrowParams, cfg: TrajectoryConfig, T: jax.Array, chain):
    """(up, coast, down, q0, q_end) of the `unloaded` kind at T = t - t_start (N, 1): the unloaded coast
    (unloading.coast_nodes) and per-joint trapezoid ramps planned INTO its start state and OUT OF its
    end state (velocity and acceleration, trapezoid_ramp_to), so that the ramps carry the coast's own
    acceleration instead of braking it to zero and picking it up again."""
    tau_max = jnp.asarray(chain.torque_limit, params.v_release.dtype)
    tn, d, dd, ddd = _unload_nodes(params, chain, tau_max, cfg.nodes)
    q_r, v_r = params.q_release, params.v_release
    half = 0.5 * params.t_coast
    t1, t2 = params.t_up, params.t_up + params.t_coast
    q_cb, v_cb, a_cb = q_r - v_r * half + d[0], v_r + dd[0], ddd[0]
    q_ce, v_ce, a_ce = q_r + v_r * half + d[-1], v_r + dd[-1], ddd[-1]
    T_up, T_down = trapezoid_ramp_times(params, cfg.position_limit)
    p_up = trapezoid_ramp_to(v_cb, a_cb, T_up, T_up)[0]
    q0 = q_cb - p_up
    pu, vu, au = trapezoid_ramp_to(v_cb, a_cb, T_up, T - (t1 - T_up))  # joint j rests until t1 - T_up[j]
    up = (q0 + pu, vu, au)
    q_c, v_c, a_c = task_space.hermite(tn, q_r + v_r * tn[:, None] + d, v_r + dd, ddd, T[:, 0] - t1 - half)
    p_dn = trapezoid_ramp_to(v_ce, -a_ce, T_down, T_down)[0]
    r = T_down - jnp.clip(T - t2, 0.0, T_down)  # time left in the ramp down
    pd, vd, ad = trapezoid_ramp_to(v_ce, -a_ce, T_down, r)
    down = (q_ce + p_dn - pd, vd, -ad)
    return up, (q_c, v_c, a_c), down, q0, q_ce + p_dn


@functools.partial(jax.jit, static_argnames=("nodes",))
def _task_linear_nodes(params: ThrowParams, chain, nodes: int):
    """(tau (M,), q, qd, qdd (M, 7)): the task-space line by differential IK."""
    q_r, v_r = params.q_release, params.v_release
    tu, td = params.t_up, params.t_down

    def arc(tau):
        before = tau < 0
        s = jnp.where(before, tau + tau**2 / (2 * tu), tau - tau**2 / (2 * td))
        ds = jnp.where(before, 1.0 + tau / tu, 1.0 - tau / td)
        return s, ds

    f = task_space.velocity_field(chain, q_r, v_r, arc, 0.0)
    return task_space.two_sided(f, q_r, tu, td, nodes)


def _ballistic(params: ThrowParams, cfg: TrajectoryConfig, T: jax.Array, chain):
    """Quintic up, free-dart coast (task space), quintic down; T = t - t_start (N, 1)."""
    v_r = params.v_release
    half = 0.5 * params.t_coast
    t_sep = separation_time(params)
    tn, qn, qdn, qddn = _ballistic_nodes(params, chain, cfg.nodes)
    t1 = params.t_up
    t2 = t1 + params.t_coast + t_sep
    t3 = t2 + params.t_down
    # Rest ends placed so that a quintic from rest with end (v, a) over T has no overshoot-prone bias:
    # p1 - p0 = v T / 2 - a T^2 / 12 (the cubic-acceleration Hermite split).
    qb, vb, ab = qn[0], qdn[0], qddn[0]
    qe, ve, ae = qn[-1], qdn[-1], qddn[-1]
    q0 = qb - 0.5 * vb * params.t_up + ab * params.t_up**2 / 12.0
    q_end = qe + 0.5 * ve * params.t_down + ae * params.t_down**2 / 12.0
    zero = jnp.zeros_like(v_r)
    up = task_space.quintic(q0, zero, zero, qb, vb, ab, params.t_up, jnp.clip(T, 0.0, t1))
    coast = task_space.hermite(tn, qn, qdn, qddn, T[:, 0] - t1 - half)
    down = task_space.quintic(qe, ve, ae, q_end, zero, zero, params.t_down, jnp.clip(T - t2, 0.0, params.t_down))
    rest0 = (q0 + 0 * T, zero + 0 * T, zero + 0 * T)
    segs = [((T < 0), rest0), ((T < t1), up), ((T < t2), coast), ((T < t3), down)]
    return segs, (q_end + 0 * T, zero + 0 * T, zero + 0 * T), cfg.t_start + t1 + half, q0


def separation_time(params: ThrowParams) -> jax.Array:
    """Duration of the ballistic kind's separation segment, s: sqrt(6 sep_distance / sep_accel) (the
    deceleration ramps linearly to sep_accel, so the dart slides sep_accel t^2 / 6 out of the jaws)."""
    return jnp.sqrt(6.0 * params.sep_distance / params.sep_accel)


def release_clear_time(params: ThrowParams, kind: str):
    """Time from the ramp start to the end of the release segments (coast + separation), s (a scalar
    array; traceable)."""
    extra = separation_time(params) if kind == "ballistic" else 0.0
    coast = params.t_coast if kind in COAST_KINDS else 0.0
    return jnp.asarray(params.t_up) + coast + extra


def duration(params: ThrowParams, kind: str):
    """Time from the ramp start to rest, s (excluding TrajectoryConfig.t_start; traceable)."""
    return release_clear_time(params, kind) + params.t_down


def _task_linear(params: ThrowParams, cfg: TrajectoryConfig, T: jax.Array, chain):
    """The paper's task-space line: constant dart-point acceleration up, constant deceleration after."""
    v_r = params.v_release
    tu, td = params.t_up, params.t_down
    tn, qn, qdn, qddn = _task_linear_nodes(params, chain, 4 * cfg.nodes)
    zero = jnp.zeros_like(v_r)
    path = task_space.hermite(tn, qn, qdn, qddn, T[:, 0] - tu)
    segs = [((T < 0), (qn[0] + 0 * T, zero + 0 * T, zero + 0 * T)), ((T < tu + td), path)]
    return segs, (qn[-1] + 0 * T, zero + 0 * T, zero + 0 * T), cfg.t_start + tu, qn[0]


def joint_trajectory(params: ThrowParams, cfg: TrajectoryConfig, t: jax.Array, chain=None):
    """(q, qd, qdd) at times t (N,), each (N, 7), and (release_time, q_start).

    `chain` (mjxdart.physics.kinematics.ArmChain) is required for the task-space kinds (NEEDS_CHAIN).
    """
    q_r, v_r = params.q_release, params.v_release
    T = t[:, None] - cfg.t_start
    zero = jnp.zeros_like(v_r)
    if cfg.kind in NEEDS_CHAIN and chain is None:
        raise ValueError(f"trajectory kind {cfg.kind!r} needs the arm chain (pass chain=...)")
    if cfg.kind in ("ballistic", "task_linear"):
        build = _ballistic if cfg.kind == "ballistic" else _task_linear
        segs, default, release_time, q0 = build(params, cfg, T, chain)
    elif cfg.kind == "paper_linear":
        # Eq. (3): q_start + a t_up^2 / 2 = q_r, v_r = a t_up;  Eq. (4): decelerate to rest in t_down.
        a_up, a_down = v_r / params.t_up, -v_r / params.t_down
        q0 = q_r - 0.5 * v_r * params.t_up
        tau = T - params.t_up
        up = (q0 + 0.5 * a_up * T**2, a_up * T, a_up + 0 * T)
        down = (q_r + v_r * tau + 0.5 * a_down * tau**2, v_r + a_down * tau, a_down + 0 * T)
        end = (q_r + 0.5 * v_r * params.t_down, zero + 0 * T, zero + 0 * T)
        t_up_end, t_down_end = params.t_up, params.t_up + params.t_down
        release_time = cfg.t_start + params.t_up
        segs = [((T < 0), (q0 + 0 * T, zero + 0 * T, zero + 0 * T)), ((T < t_up_end), up), ((T < t_down_end), down)]
        default = end
    else:
        q0, q_cb, q_ce, q_end = smooth_segments(params, cfg.position_limit)
        t1 = params.t_up
        t2 = t1 + params.t_coast
        t3 = t2 + params.t_down
        coast = (q_cb + v_r * (T - t1), v_r + 0 * T, zero + 0 * T)
        if cfg.kind in TRAPEZOID_KINDS:
            T_up, T_down = trapezoid_ramp_times(params, cfg.position_limit)
            q0, q_end = q_cb - 0.5 * v_r * T_up, q_ce + 0.5 * v_r * T_down
            pu, vu, au = trapezoid_ramp(v_r, T_up, T - (t1 - T_up))  # joint j rests until t1 - T_up[j]
            up = (q0 + pu, vu, au)
            sd = jnp.clip(T - t2, 0.0, T_down)
            pd, vd, ad = trapezoid_ramp(v_r, T_down, sd)
            down = (q_ce + v_r * sd - pd, v_r - vd, -ad)
        else:
            up = _quintic(q0, zero, q_cb, v_r, params.t_up, jnp.clip(T, 0.0, t1))
            down = _quintic(q_ce, v_r, q_end, zero, params.t_down, jnp.clip(T - t2, 0.0, params.t_down))
        release_time = cfg.t_start + t1 + 0.5 * params.t_coast
        if cfg.kind == "unloaded":
            up, coast, down, q0, q_end = _unloaded_segments(params, cfg, T, chain)
        segs = [
            ((T < 0), (q0 + 0 * T, zero + 0 * T, zero + 0 * T)),
            ((T < t1), up),
            ((T < t2), coast),
            ((T < t3), down),
        ]
        default = (q_end + 0 * T, zero + 0 * T, zero + 0 * T)
    out = default
    for cond, val in reversed(segs):
        val = tuple(jnp.broadcast_to(v, T.shape[:1] + v_r.shape) for v in val)
        out = tuple(jnp.where(cond, v, o) for v, o in zip(val, out, strict=True))
    return out, release_time, q0


def finger_schedule(t: jax.Array, open_time: jax.Array, closed: jax.Array, opened: jax.Array) -> jax.Array:
    """(N, 2) finger commands: `closed` until open_time, then a WSG-limited trapezoid to `opened`."""
    a, vmax = 0.5 * WSG_REL_ACCEL, 0.5 * WSG_REL_SPEED  # per finger
    dist = jnp.abs(opened - closed)  # (2,)
    t_acc = vmax / a
    d_acc = 0.5 * a * t_acc**2
    tau = jnp.maximum(t[:, None] - open_time, 0.0)
    # Triangular if the stroke is short, else trapezoidal (symmetric accel/decel).
    tri = dist <= 2 * d_acc
    t_half = jnp.where(tri, jnp.sqrt(dist / a), t_acc)
    t_cruise = jnp.where(tri, 0.0, (dist - 2 * d_acc) / vmax)
    v_peak = a * t_half
    s1 = 0.5 * a * jnp.minimum(tau, t_half) ** 2
    s2 = v_peak * jnp.clip(tau - t_half, 0.0, t_cruise)
    td = jnp.clip(tau - t_half - t_cruise, 0.0, t_half)
    s3 = v_peak * td - 0.5 * a * td**2
    s = jnp.minimum(s1 + s2 + s3, dist)
    return closed + jnp.sign(opened - closed) * s


def make_plan(params: ThrowParams, cfg: TrajectoryConfig, open_width: float | None = None, chain=None) -> Plan:
    """Samples the ramp and the gripper schedule on the grid t_k = k dt, k < cfg.steps."""
    t = jnp.arange(cfg.steps) * cfg.dt
    t = t.astype(jnp.asarray(params.q_release).dtype)
    (q, qd, qdd), release_time, q0 = joint_trajectory(params, cfg, t, chain)
    closed, opened = scene_mod.finger_commands(open_width)
    open_time = release_time - params.open_lead
    finger = finger_schedule(t, open_time, jnp.asarray(closed, t.dtype), jnp.asarray(opened, t.dtype))
    return Plan(t=t, q=q, qd=qd, qdd=qdd, finger=finger, release_time=release_time, open_time=open_time, q_start=q0)


def inverse_dynamics(scene: scene_mod.Scene, q: jax.Array, qd: jax.Array, qdd: jax.Array) -> jax.Array:
    """(N, 7) joint torques, N m, of the arm carrying the (welded) dart for N states (q, qd, qdd each
    (N, 7)); fingers at rest: `kinematics.inverse_dynamics` (recursive Newton-Euler of the lumped
    chain, = mj_inverse of scene.arm_model) at each state.

    One jitted program per input shape; under an outer jit it is inlined. It replaced `mjx.inverse`
    of the welded-dart model (the same numbers; that ran MJX's whole position and velocity stages,
    mass matrix included, for each of a throw's steps: 15-17 % of a batched throw on the CPU)."""
    return _inverse_dynamics(scene.arm_chain, q, qd, qdd)


@jax.jit
def _inverse_dynamics(chain, q: jax.Array, qd: jax.Array, qdd: jax.Array) -> jax.Array:
    return jax.vmap(lambda a, b, c: kinematics.inverse_dynamics(chain, a, b, c))(q, qd, qdd)


def servo_torque(scene: scene_mod.Scene, q: jax.Array, qd: jax.Array, qdd: jax.Array) -> jax.Array:
    """(N, 7) explicit servo forces, N m, that make the scene's step follow (q, qd, qdd): the inverse
    dynamics plus scene.index.arm_implicit_inertia * qdd (the integrator's implicit servo damping and
    joint damping). This is the force the actuators' forcerange clamps, so the limit reports and the
    feed-forward use it."""
    extra = jnp.asarray(scene.index.arm_implicit_inertia, qdd.dtype) * qdd
    return inverse_dynamics(scene, q, qd, qdd) + extra


def actuator_commands(scene: scene_mod.Scene, plan: Plan) -> tuple[jax.Array, jax.Array]:
    """(ctrl (N, nu), tau_ff (N, 7)): servo commands u = q + (kv qd + tau_ff) / kp and finger commands,
    tau_ff = servo_torque (the step then tracks the plan without a lag for the PD terms to make up)."""
    ix = scene.index
    tau = servo_torque(scene, plan.q, plan.qd, plan.qdd)
    kp, kv = jnp.asarray(ix.arm_kp, plan.q.dtype), jnp.asarray(ix.arm_kv, plan.q.dtype)
    arm = plan.q + (kv * plan.qd + tau) / kp
    nu = scene.mj_model.nu
    ctrl = jnp.zeros((plan.q.shape[0], nu), plan.q.dtype)
    ctrl = ctrl.at[:, ix.arm_actuators].set(arm).at[:, ix.finger_actuators].set(plan.finger)
    return ctrl, tau


@dataclasses.dataclass(frozen=True)
class LimitReport:
    """Worst use of each limit over a plan (fractions of the limit; > 1 is a violation).

    Attributes: position, velocity, acceleration, torque: floats; violated: names over 1.
    """

    position: float
    velocity: float
    acceleration: float
    torque: float
    violated: tuple

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)

    @property
    def worst(self) -> float:
        """The largest of the four ratios (LIMIT_FIELDS)."""
        return max(getattr(self, f) for f in LIMIT_FIELDS)


LIMIT_FIELDS = ("position", "velocity", "acceleration", "torque")


def limit_report(plan: Plan, tau: jax.Array, limits) -> LimitReport:
    """Host-side check of a plan against a limits preset (never silent: every ratio is reported)."""
    series = (plan.q, plan.qd, plan.qdd, tau)
    return limit_report_from_peaks(np.stack([np.max(np.abs(np.asarray(x)), axis=0) for x in series]), limits)


def limit_report_from_peaks(peaks: np.ndarray, limits) -> LimitReport:
    """LimitReport from peaks (4, 7): each joint's largest |q| rad, |qd| rad/s, |qdd| rad/s^2 and
    |servo torque| N m over a plan (rows in LIMIT_FIELDS order). The ratios are formed on the host in
    float64, so a peak taken on the device gives the same report as the full series would."""
    peaks = np.asarray(peaks, np.float64)
    ratios = {f: float(np.max(peaks[i] / np.asarray(getattr(limits, f), np.float64))) for i, f in enumerate(LIMIT_FIELDS)}
    return LimitReport(**ratios, violated=tuple(k for k, v in ratios.items() if not v <= 1.0))


def min_ramp_time(v_release: np.ndarray, accel_limit: np.ndarray, kind: str = "smooth") -> float:
    """Shortest ramp (s) from rest to v_release within the acceleration limits: max_i RAMP_TIME_FACTOR[kind]
    |v_i| / a_i (the quintic's peak acceleration is 1.5 v / T, the trapezoid's 1.25 v / T)."""
    return float(np.max(RAMP_TIME_FACTOR[kind] * np.abs(v_release) / np.asarray(accel_limit)))


def linear_endpoints(
    q_r: jax.Array,
    v_r: jax.Array,
    position_limit: jax.Array,
    clearance_fn,
    tool_speed: jax.Array | float = 1.0,
    follow_cap: float | None = 0.3,
    alpha_max: float = 0.5,
    samples: int = 100,
    margin: float = 0.01,
):
    """The seed paper's endpoint search for the configuration-space linear ramp, plus its proposed
    follow-through cap (section III-E3).

    Steps along the line q_r + alpha v_r (alpha in s, backwards for the ramp start, forwards for the
    follow-through end) until a joint limit or a self-collision (clearance_fn(q (S, 7)) -> (S,) m below
    `margin`); the last free alpha gives the durations t_up = 2 alpha_back and t_down = 2 alpha_fwd
    (Eq. 3: q_start = q_r - v_r t_up / 2). The follow-through is also capped so that the tool travels
    at most `follow_cap` m (alpha_fwd <= follow_cap / tool_speed), the paper's fix for the gripper
    swinging into the dart. Jittable; vmap it over release states.

    Returns (t_up, t_down) s; 0 where even the first step leaves the free space.
    """
    alphas = jnp.linspace(0.0, alpha_max, samples + 1)[1:].astype(q_r.dtype)

    def room(sign):
        q = q_r[None, :] + sign * alphas[:, None] * v_r[None, :]
        ok = jnp.all(jnp.abs(q) <= position_limit, axis=1) & (clearance_fn(q) > margin)
        first_bad = jnp.argmin(jnp.concatenate([ok, jnp.zeros(1, bool)]))  # index of the first False
        return jnp.where(first_bad > 0, alphas[jnp.maximum(first_bad - 1, 0)], 0.0)

    back, fwd = room(-1.0), room(1.0)
    if follow_cap is not None:
        fwd = jnp.minimum(fwd, follow_cap / jnp.maximum(tool_speed, 1e-6))
    return 2.0 * back, 2.0 * fwd
