"""Throw trajectories through a release state (q_r, v_r), as pure JAX functions of their parameters.

Two ramps, both sampled on a fixed time grid t_k = k dt and returning q, qd, qdd (N, 7):

* `paper_linear` -- the seed paper's final method (section III-E3): a straight line in configuration
  space along v_r with constant acceleration up to the release (Eq. 3) and constant deceleration
  after it (Eq. 4). Its acceleration jumps from +a to -a exactly at release, which is what dragged
  the paper's darts: the gripper starts braking the instant the fingers are asked to let go.
* `smooth` -- mjxdart's ramp for accuracy: a quintic from rest to (q, v_r, qdd = 0), a constant
  joint-velocity "coast" of duration t_coast centred on the release configuration, and a quintic back
  to rest. Velocity is at its peak and acceleration is zero throughout the coast, so a release
  anywhere in it leaves at ~v_r: a timing error of dt moves the hit by ~|v| dt along the flight path
  instead of by the ramp's acceleration times dt (see the dart-physics facts, 0.8-3.9 cm/ms).

The gripper schedule is the WSG's: closed (squeezing) until `t_open`, then a minimum-time
trapezoidal profile to the open width at the WSG's relative speed/acceleration limits
(0.42 m/s, 5 m/s^2 between the fingers, i.e. 0.21 m/s and 2.5 m/s^2 per finger).

`actuator_commands` turns a plan into the full command series of the scene's servos:
u = q_des + (kv qd_des + tau_ff) / kp, with tau_ff from inverse dynamics of the welded-dart arm
model (mjx.inverse), so a throw is defined by its command series alone and replays in C MuJoCo.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from mjxdart import scene as scene_mod

WSG_REL_SPEED = 0.42  # m/s between the fingers
WSG_REL_ACCEL = 5.0  # m/s^2 between the fingers
KINDS = ("smooth", "paper_linear")


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ThrowParams:
    """The searched throw parameters (a small pytree; every field may be traced).

    Attributes:
      q_release: (7,) joint angles at release, rad.
      v_release: (7,) joint velocities at release, rad/s.
      t_up: ramp-up duration (rest -> release state), s.
      t_coast: constant-velocity segment centred on the release configuration, s (smooth only).
      t_down: ramp-down duration (release -> rest), s.
      open_lead: how long before the release time the gripper opening is commanded, s. The WSG's
        fingers lose the dart ~33 ms after the opening command (measured in this scene: the squeeze
        of GRASP_FORCE / kp has to be undone at 2.5 m/s^2 per finger), so the default
        t_coast / 2 + 0.033 lets go at the start of the coast.
    """

    q_release: jax.Array
    v_release: jax.Array
    t_up: jax.Array | float = 0.35
    t_coast: jax.Array | float = 0.08
    t_down: jax.Array | float = 0.25
    open_lead: jax.Array | float = 0.073

    def replace(self, **changes) -> ThrowParams:
        return dataclasses.replace(self, **changes)


@dataclasses.dataclass(frozen=True)
class TrajectoryConfig:
    """Static settings of the time grid and the ramp kind.

    Attributes:
      kind: 'smooth' or 'paper_linear'.
      dt: grid step = scene timestep, s.
      steps: number of grid points N (the rollout horizon of the full scene).
      t_start: idle time at rest before the ramp starts, s.
    """

    kind: str = "smooth"
    dt: float = 0.001
    steps: int = 600
    t_start: float = 0.02

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"trajectory kind {self.kind!r}: allowed {', '.join(KINDS)}")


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
    d = p1 - p0 - v0 * T
    e = v1 - v0
    c3 = (10 * d - 4 * e * T) / T**3
    c4 = (-15 * d + 7 * e * T) / T**4
    c5 = (6 * d - 3 * e * T) / T**5
    p = p0 + v0 * s + c3 * s**3 + c4 * s**4 + c5 * s**5
    v = v0 + 3 * c3 * s**2 + 4 * c4 * s**3 + 5 * c5 * s**4
    a = 6 * c3 * s + 12 * c4 * s**2 + 20 * c5 * s**3
    return p, v, a


def smooth_segments(params: ThrowParams):
    """(q_start, q_coast_begin, q_coast_end, q_end) (7,) of the smooth ramp.

    Quintic ramp-up to velocity v over t_up from rest covers v t_up / 2 (the quintic from rest to v
    with zero end accelerations has mean velocity v/2), and likewise the ramp-down.
    """
    q_r, v_r = params.q_release, params.v_release
    q_cb = q_r - 0.5 * params.t_coast * v_r
    q_ce = q_r + 0.5 * params.t_coast * v_r
    return q_cb - 0.5 * params.t_up * v_r, q_cb, q_ce, q_ce + 0.5 * params.t_down * v_r


def joint_trajectory(params: ThrowParams, cfg: TrajectoryConfig, t: jax.Array):
    """(q, qd, qdd) at times t (N,), each (N, 7), and (release_time, q_start)."""
    q_r, v_r = params.q_release, params.v_release
    T = t[:, None] - cfg.t_start
    zero = jnp.zeros_like(v_r)
    if cfg.kind == "paper_linear":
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
        q0, q_cb, q_ce, q_end = smooth_segments(params)
        t1 = params.t_up
        t2 = t1 + params.t_coast
        t3 = t2 + params.t_down
        up = _quintic(q0, zero, q_cb, v_r, params.t_up, jnp.clip(T, 0.0, t1))
        coast = (q_cb + v_r * (T - t1), v_r + 0 * T, zero + 0 * T)
        down = _quintic(q_ce, v_r, q_end, zero, params.t_down, jnp.clip(T - t2, 0.0, params.t_down))
        release_time = cfg.t_start + t1 + 0.5 * params.t_coast
        segs = [
            ((T < 0), (q0 + 0 * T, zero + 0 * T, zero + 0 * T)),
            ((T < t1), up),
            ((T < t2), coast),
            ((T < t3), down),
        ]
        default = (q_end + 0 * T, zero + 0 * T, zero + 0 * T)
    out = default
    for cond, val in reversed(segs):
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


def make_plan(params: ThrowParams, cfg: TrajectoryConfig, open_width: float | None = None) -> Plan:
    """Samples the ramp and the gripper schedule on the grid t_k = k dt, k < cfg.steps."""
    t = jnp.arange(cfg.steps) * cfg.dt
    t = t.astype(jnp.asarray(params.q_release).dtype)
    (q, qd, qdd), release_time, q0 = joint_trajectory(params, cfg, t)
    closed, opened = scene_mod.finger_commands(open_width)
    open_time = release_time - params.open_lead
    finger = finger_schedule(t, open_time, jnp.asarray(closed, t.dtype), jnp.asarray(opened, t.dtype))
    return Plan(t=t, q=q, qd=qd, qdd=qdd, finger=finger, release_time=release_time, open_time=open_time, q_start=q0)


def inverse_dynamics(scene: scene_mod.Scene, q: jax.Array, qd: jax.Array, qdd: jax.Array) -> jax.Array:
    """(N, 7) joint torques, N m, of the arm carrying the (welded) dart, by mjx.inverse; fingers at rest."""
    from mujoco import mjx

    mx = scene.mjx_arm_model
    d0 = mjx.make_data(mx)
    fingers = jnp.asarray(scene.index.finger_contact_q, q.dtype)

    def one(qi, qdi, qddi):
        pad = jnp.zeros(2, q.dtype)
        d = d0.replace(
            qpos=jnp.concatenate([qi, fingers]).astype(d0.qpos.dtype),
            qvel=jnp.concatenate([qdi, pad]).astype(d0.qvel.dtype),
            qacc=jnp.concatenate([qddi, pad]).astype(d0.qacc.dtype),
        )
        return mjx.inverse(mx, d).qfrc_inverse[:7]

    return jax.vmap(one)(q, qd, qdd)


def actuator_commands(scene: scene_mod.Scene, plan: Plan) -> tuple[jax.Array, jax.Array]:
    """(ctrl (N, nu), tau_ff (N, 7)): servo commands u = q + (kv qd + tau_ff) / kp and finger commands."""
    ix = scene.index
    tau = inverse_dynamics(scene, plan.q, plan.qd, plan.qdd)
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


def limit_report(plan: Plan, tau: jax.Array, limits) -> LimitReport:
    """Host-side check of a plan against a limits preset (never silent: every ratio is reported)."""
    ratios = {
        "position": float(np.max(np.abs(np.asarray(plan.q)) / limits.position)),
        "velocity": float(np.max(np.abs(np.asarray(plan.qd)) / limits.velocity)),
        "acceleration": float(np.max(np.abs(np.asarray(plan.qdd)) / limits.acceleration)),
        "torque": float(np.max(np.abs(np.asarray(tau)) / limits.torque)),
    }
    return LimitReport(**ratios, violated=tuple(k for k, v in ratios.items() if not v <= 1.0))


def min_ramp_time(v_release: np.ndarray, accel_limit: np.ndarray, kind: str = "smooth") -> float:
    """Shortest ramp (s) from rest to v_release within the acceleration limits (peak quintic accel = 1.5 v/T)."""
    factor = 1.5 if kind == "smooth" else 1.0
    return float(np.max(factor * np.abs(v_release) / np.asarray(accel_limit)))
