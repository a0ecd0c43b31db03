"""Throw shaping: make a release state executable by the arm, keeping its predicted hit on the aim.

The release NLP (mjxdart.planning.release, the seed paper's Eq. 2) sees the ramp only through per-joint
"ramp room" rows with decoupled, gravity-free accelerations. On the default board its cheapest states
then need ramps that leave the joint range or exceed the torque limits (the shoulder J2 carries the
arm against gravity): the servos saturate, the grasp slips and the throw misses. Shaping closes that
gap. Its unknowns are the whole throw, theta = (q_r (7), v_r (7), t_up, t_down), and its residuals
are those of the plan the rollout will actually execute:

* hit (2): vacuum hit of the rigid release at (q_r, v_r) minus the aim point, per mm (the caller
  moves the aim by the drag and simulation offsets, as for the NLP);
* parallel (3): velocity of the tool along the dart axis (the paper's two det(.) rows), per mrad;
* omega, forward, time of flight (1 each): the NLP's inequality rows;
* over `samples` points of the sampled plan (`trajectory.joint_trajectory`, any kind): joint
  position beyond q_max - position_margin, speed beyond v_max, and servo torque (inverse dynamics
  of the welded-dart arm model plus the integrator's implicit damping, `trajectory.servo_torque`:
  gravity, Coriolis, armature, coupling) beyond torque_margin * tau_max; hinge residuals, each per 1 % of the limit.

Levenberg-Marquardt on the residual vector (Marquardt scaling with a floor, a step cap, fixed iterations in a lax.scan, steps
that do not lower |r|^2 rejected; jittable and vmappable over candidates). A start that is already
feasible is left where it is: the minimum-norm steps move a throw only as far as its limits demand.
t_up and t_down are t_min + exp(s) (no saturation: a sigmoid there stalled the solver at t_min),
with a hinge residual above t_max.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from mjxdart.physics import board as board_mod
from mjxdart.physics import flight, kinematics, rollout
from mjxdart.physics import scene as scene_mod
from mjxdart.planning import release, trajectory

GROUPS = ("hit", "parallel", "omega", "forward", "time", "duration", "position", "velocity", "torque")


@dataclasses.dataclass(frozen=True)
class ShapingConfig:
    """Static settings of the shaper.

    Attributes:
      kind: trajectory kind of the shaped plan (mjxdart.planning.trajectory.KINDS).
      samples: plan samples checked against the limits (uniform over the whole plan duration).
      iterations: Levenberg-Marquardt iterations.
      torque_margin: share of the torque limit the planned inverse dynamics may use; the rest is
        the servos' headroom for tracking errors and the grasp's contact forces.
      position_margin: rad kept free at the joint stops.
      t_min, t_max: bounds of t_up and t_down, s.
      t_coast: coast of the coast kinds, s (fixed; open_lead follows rollout.default_open_lead).
      tol: a throw is `feasible` when every residual is below this (units of the residual scales).
      max_step: largest change of any unknown per iteration (rad, rad/s, log s): without it the
        Gauss-Newton step along weakly determined directions left the region where the hinge rows
        it was built from are valid, and every step was rejected.
    """

    kind: str = "smooth"
    samples: int = 32
    iterations: int = 25
    torque_margin: float = 0.9
    position_margin: float = 0.03
    t_min: float = 0.1
    t_max: float = 1.2
    t_coast: float = 0.08
    tol: float = 0.05
    max_step: float = 0.3


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ShapedThrow:
    """Result of shaping one throw (vmap: leading batch axis on every field).

    Attributes:
      params: trajectory.ThrowParams of the shaped throw.
      worst: dict group -> largest residual of that group (residual units: mm, mrad, 1 % of a limit).
      feasible: () bool, every residual below ShapingConfig.tol.
      cost: () 0.5 |r|^2 at the end.
    """

    params: trajectory.ThrowParams
    worst: dict
    feasible: jax.Array
    cost: jax.Array


def _to_time(s, cfg: ShapingConfig):
    return cfg.t_min + jnp.exp(s)


def _from_time(t, cfg: ShapingConfig):
    return jnp.log(jnp.maximum(t - cfg.t_min, 0.02))


def params_from_theta(theta: jax.Array, cfg: ShapingConfig) -> trajectory.ThrowParams:
    """theta (16,) = [q_r, v_r, log(t_up - t_min), log(t_down - t_min)] -> ThrowParams (coast and opening defaults)."""
    coast = cfg.t_coast if cfg.kind in trajectory.COAST_KINDS else 0.0
    return trajectory.ThrowParams(
        q_release=theta[:7],
        v_release=theta[7:14],
        t_up=_to_time(theta[14], cfg),
        t_coast=jnp.asarray(coast, theta.dtype),
        t_down=_to_time(theta[15], cfg),
        open_lead=jnp.asarray(rollout.default_open_lead(cfg.t_coast, cfg.kind), theta.dtype),
    )


def start_params(Z: jax.Array, a_max, cfg: ShapingConfig) -> trajectory.ThrowParams:
    """Batched starting ThrowParams for release states Z (k, 14): ramps of 1.1 x the shortest smooth
    ramp within the accelerations a_max (7,) rad/s^2 (at least 0.15 s), the coast and opening lead of
    params_from_theta, the other fields at their ThrowParams defaults."""
    Z = jnp.asarray(Z)
    k = Z.shape[0]
    t_ramp = np.array([max(0.15, 1.1 * trajectory.min_ramp_time(np.asarray(z[7:]), np.asarray(a_max), cfg.kind))
                       for z in Z])  # fmt: skip
    one = params_from_theta(jnp.zeros(16, Z.dtype), cfg)
    full = lambda x: jnp.full((k,), x, Z.dtype)  # noqa: E731
    defaults = trajectory.ThrowParams(q_release=None, v_release=None)
    return trajectory.ThrowParams(
        q_release=Z[:, :7], v_release=Z[:, 7:], t_up=jnp.asarray(t_ramp, Z.dtype), t_coast=full(one.t_coast),
        t_down=jnp.asarray(t_ramp, Z.dtype), open_lead=full(one.open_lead),
        sep_accel=full(defaults.sep_accel), sep_distance=full(defaults.sep_distance),
    )  # fmt: skip


def theta_from_params(params: trajectory.ThrowParams, cfg: ShapingConfig) -> jax.Array:
    """Inverse of params_from_theta (t_up, t_down clipped into (t_min, t_max))."""
    q = jnp.asarray(params.q_release)
    return jnp.concatenate(
        [q, jnp.asarray(params.v_release, q.dtype), jnp.stack([_from_time(jnp.asarray(params.t_up, q.dtype), cfg),
                                                               _from_time(jnp.asarray(params.t_down, q.dtype), cfg)])]  # fmt: skip
    )


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ShapingLimits:
    """Limit arrays of the shaper (a pytree: changing a limit does not recompile). All (7,) except omega_max."""

    q_max: jax.Array
    v_max: jax.Array
    tau_max: jax.Array
    omega_max: jax.Array | float
    min_speed: jax.Array | float = 0.5
    min_time: jax.Array | float = 0.02

    @staticmethod
    def from_problem(problem: release.ReleaseProblem, torque: np.ndarray) -> ShapingLimits:
        """The release problem's position, speed and omega bounds with the preset's torques (N m)."""
        return ShapingLimits(
            q_max=jnp.asarray(problem.q_max),
            v_max=jnp.asarray(problem.v_max),
            tau_max=jnp.asarray(torque),
            omega_max=jnp.asarray(problem.omega_max),
            min_speed=jnp.asarray(problem.min_speed),
            min_time=jnp.asarray(problem.min_time),
        )


def make_residuals(scene: scene_mod.Scene, chain: kinematics.ArmChain, body: flight.DartBody, cfg: ShapingConfig):
    """(theta (16,), limits, board, aim (2,)) -> dict group -> residual array (unscaled groups flattened)."""
    tcfg = trajectory.TrajectoryConfig(kind=cfg.kind, steps=cfg.samples)
    u = jnp.linspace(0.0, 1.0, cfg.samples)

    def residuals(theta, lim: ShapingLimits, board: board_mod.BoardPose, aim):
        dt = theta.dtype
        params = params_from_theta(theta, cfg)
        z = theta[:14]
        hit, pose, uvel, w = release.predict(chain, body, release.ReleaseTarget(board, aim), z)
        a = pose.tool_rot[:, 1]
        au = jnp.dot(a, uvel)
        speed = jnp.sqrt(jnp.sum(uvel**2) + 1e-12)
        total = tcfg.t_start + trajectory.duration(params, cfg.kind) + 0.02
        (q, qd, qdd), _, _ = trajectory.joint_trajectory(params, tcfg, (u * total).astype(dt), chain)
        tau = trajectory.servo_torque(scene, q, qd, qdd)
        relu = jax.nn.relu
        q_lim = jnp.asarray(lim.q_max, dt) - cfg.position_margin
        return {
            "hit": (hit.hit_board - aim) / 1e-3,
            "parallel": (uvel - au * a) / jnp.maximum(speed, lim.min_speed) / 1e-3,
            "omega": relu(jnp.sqrt(jnp.sum(w**2) + 1e-12) - lim.omega_max)[None] / 0.01,
            "forward": relu(lim.min_speed - au)[None] / 0.01,
            "time": relu(lim.min_time - jnp.where(hit.crossed, hit.time, -1.0))[None] / 0.01,
            "duration": relu(jnp.stack([params.t_up, params.t_down]) - cfg.t_max) / 0.01,
            "position": (relu(jnp.abs(q) - q_lim) / 0.01).ravel(),
            "velocity": (relu(jnp.abs(qd) - lim.v_max) / (0.01 * jnp.asarray(lim.v_max, dt))).ravel(),
            "torque": (relu(jnp.abs(tau) / jnp.asarray(lim.tau_max, dt) - cfg.torque_margin) / 0.01).ravel(),
        }

    return residuals


def make_shaper(scene: scene_mod.Scene, chain: kinematics.ArmChain, body: flight.DartBody, cfg: ShapingConfig = ShapingConfig()):
    """jit(vmap) of (params (batched ThrowParams), limits, boards (batched), aims (b, 2)) -> ShapedThrow (batched)."""
    residual_groups = make_residuals(scene, chain, body, cfg)

    def flat(theta, lim, board, aim):
        r = residual_groups(theta, lim, board, aim)
        return jnp.concatenate([r[g] for g in GROUPS])

    def one(params, lim, board, aim):
        theta0 = theta_from_params(params, cfg)

        def cost(th):
            r = flat(th, lim, board, aim)
            return 0.5 * jnp.sum(jnp.where(jnp.isfinite(r), r, 1e6) ** 2)

        def step(carry, _):
            th, lam, c = carry
            r = flat(th, lim, board, aim)
            J = jax.jacfwd(flat)(th, lim, board, aim)
            JtJ = J.T @ J
            g = J.T @ r
            diag = jnp.diag(JtJ)
            D = jnp.diag(diag + 1e-3 * jnp.mean(diag) + 1e-9)
            d = -jnp.linalg.solve(JtJ + lam * D, g)
            d = d * jnp.minimum(1.0, cfg.max_step / (jnp.max(jnp.abs(d)) + 1e-12))  # trust region
            trial = th + d
            c_new = cost(trial)
            ok = jnp.isfinite(c_new) & (c_new < c) & jnp.all(jnp.isfinite(trial))
            th = jnp.where(ok, trial, th)
            c = jnp.where(ok, c_new, c)
            lam = jnp.clip(jnp.where(ok, lam * 0.3, lam * 4.0), 1e-7, 1e7)
            return (th, lam, c), None

        c0 = cost(theta0)
        (theta, _, c), _ = jax.lax.scan(step, (theta0, jnp.asarray(1e-2, theta0.dtype), c0), None, length=cfg.iterations)
        groups = residual_groups(theta, lim, board, aim)
        worst = {k: jnp.max(jnp.abs(v)) for k, v in groups.items()}
        feasible = jnp.all(jnp.stack([w <= cfg.tol for w in worst.values()]))
        return ShapedThrow(params=params_from_theta(theta, cfg), worst=worst, feasible=feasible, cost=c)

    return jax.jit(jax.vmap(one, in_axes=(0, None, 0, 0)))
