"""Dart flight to the board plane: a vacuum closed form and a drag-integrated 6-DOF model, in JAX.

Both predict where the dart TIP crosses the board's face plane (any plane pose, not only the seed
paper's infinite plane), the time of flight and the attitude at impact. Everything is a pure function
of a `DartState` (one dart; vmap for many), differentiable, float32 or float64.

The drag model integrates the free rigid dart (mass m, diagonal inertia I about its COM) with
fixed-step RK4: pos' = vel, vel' = g + R F_D / m, quat' = q (x) [0, w] / 2,
I w' = tau_D - w x I w, with the wrench of `mjxdart.physics.drag` from the air-relative velocity. The board
crossing is found by the sign change of the tip's signed distance between two steps and located by
linear interpolation inside the step (error ~ g dt^2 / 8, 1e-6 m at dt = 1 ms), so no speed tunnels.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from mjxdart.physics import board as board_mod
from mjxdart.physics import drag as drag_mod

GRAVITY = np.array([0.0, 0.0, -9.81])


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class DartBody:
    """Rigid-body data of the dart (from the scene: `dart_body_from_scene`).

    Attributes:
      mass: kg.
      inertia: (3,) principal moments about the COM in the dart frame, kg m^2.
      tip_offset: distance COM -> tip along dart +z, m.
    """

    mass: jax.Array | float = 0.022
    inertia: jax.Array = dataclasses.field(default_factory=lambda: np.array([1.1e-5, 1.1e-5, 2.0e-7]))
    tip_offset: jax.Array | float = 0.054


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class DartState:
    """Free-flight state of the dart.

    Attributes:
      pos: (3,) COM position in the world, m.
      quat: (4,) w x y z, dart-to-world.
      vel: (3,) COM velocity in the world, m/s.
      omega: (3,) angular velocity in the dart frame, rad/s (MuJoCo's free-joint convention).
    """

    pos: jax.Array
    quat: jax.Array
    vel: jax.Array
    omega: jax.Array


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class FlightResult:
    """Where and when the dart tip crosses the board plane.

    Attributes:
      crossed: bool, the tip reached the plane within the horizon.
      time: time of flight from the initial state, s (the horizon where not crossed).
      hit_world: (3,) tip position at the crossing, m.
      hit_board: (2,) board-frame x (right), y (up) of the crossing, m.
      quat: (4,) dart attitude at the crossing.
      vel: (3,) COM velocity at the crossing, m/s.
      angle_of_attack: angle between the dart axis and its air-relative velocity at impact, rad.
      path: (N+1, 3) COM positions at every step when recorded, else shape (0, 3); m.
    """

    crossed: jax.Array
    time: jax.Array
    hit_world: jax.Array
    hit_board: jax.Array
    quat: jax.Array
    vel: jax.Array
    angle_of_attack: jax.Array
    path: jax.Array


def dart_body_from_scene(scene) -> DartBody:
    """The scene's dart mass, inertia and COM-tip distance."""
    m, ix = scene.mj_model, scene.index
    tip = float(m.site_pos[ix.tip_site][2])
    return DartBody(
        mass=float(m.body_mass[ix.dart_body]), inertia=np.array(m.body_inertia[ix.dart_body]), tip_offset=tip
    )


def quat_to_mat(q: jax.Array) -> jax.Array:
    """(3, 3) rotation of a unit quaternion (w, x, y, z)."""
    return drag_mod._quat_to_mat(q)


def _quat_mul(a: jax.Array, b: jax.Array) -> jax.Array:
    w1, v1, w2, v2 = a[0], a[1:], b[0], b[1:]
    return jnp.concatenate([jnp.array([w1 * w2 - jnp.dot(v1, v2)]), w1 * v2 + w2 * v1 + jnp.cross(v1, v2)])


def tip_position(body: DartBody, state: DartState) -> jax.Array:
    """(3,) world position of the dart tip, m."""
    return state.pos + quat_to_mat(state.quat)[:, 2] * body.tip_offset


def _derivative(body: DartBody, drag: drag_mod.DragModel, s: DartState) -> DartState:
    R = quat_to_mat(s.quat)
    V = drag_mod.dart_spatial_velocity(drag, R, s.vel, s.omega)
    f = drag_mod.wrench(drag, V)
    acc = jnp.asarray(GRAVITY, s.vel.dtype) + R @ f[3:] / body.mass
    I = body.inertia
    domega = (f[:3] - jnp.cross(s.omega, I * s.omega)) / I
    dquat = 0.5 * _quat_mul(s.quat, jnp.concatenate([jnp.zeros(1, s.omega.dtype), s.omega]))
    return DartState(pos=s.vel, quat=dquat, vel=acc, omega=domega)


def _axpy(a, x: DartState, y: DartState) -> DartState:
    return jax.tree.map(lambda xi, yi: yi + a * xi, x, y)


def rk4_step(body: DartBody, drag: drag_mod.DragModel, s: DartState, dt: float) -> DartState:
    """One RK4 step of the free dart; the quaternion is renormalised."""
    k1 = _derivative(body, drag, s)
    k2 = _derivative(body, drag, _axpy(dt / 2, k1, s))
    k3 = _derivative(body, drag, _axpy(dt / 2, k2, s))
    k4 = _derivative(body, drag, _axpy(dt, k3, s))
    inc = jax.tree.map(lambda a, b, c, d: (a + 2 * b + 2 * c + d) * (dt / 6), k1, k2, k3, k4)
    out = jax.tree.map(jnp.add, s, inc)
    return dataclasses.replace(out, quat=out.quat / jnp.linalg.norm(out.quat))


def _angle_of_attack(drag: drag_mod.DragModel, quat: jax.Array, vel: jax.Array) -> jax.Array:
    axis = quat_to_mat(quat)[:, 2]
    v = vel - drag.wind
    c = jnp.dot(axis, v) / jnp.sqrt(jnp.sum(v**2) + 1e-12)
    return jnp.arccos(jnp.clip(c, -1.0, 1.0))


def simulate_flight(
    body: DartBody,
    drag: drag_mod.DragModel,
    board: board_mod.BoardPose,
    state: DartState,
    dt: float = 1e-3,
    horizon: float = 1.0,
    record_path: bool = False,
    stop_at_crossing: bool = False,
) -> FlightResult:
    """Integrates the dart (RK4, fixed dt) until its tip crosses the board plane.

    Args:
      body: dart rigid-body data.
      drag: drag model (use `drag.no_drag()` for vacuum).
      board: board pose.
      state: initial dart state.
      dt: step, s (static).
      horizon: longest flight simulated, s (static).
      record_path: also return the COM path (static).
      stop_at_crossing: integrate in a while loop that ends once the tip has crossed (under vmap:
        once every lane's has) instead of a scan over the whole horizon (static). The same steps and
        the same result; a while loop has no reverse-mode derivative (jax.jvp / jacfwd still work),
        so it is off by default and the throw program, itself a while loop, turns it on. Not with
        record_path (the path has the horizon's length).
    """
    if stop_at_crossing and record_path:
        raise ValueError("simulate_flight: stop_at_crossing cannot be combined with record_path (a fixed-length path)")
    n = int(np.ceil(horizon / dt))
    dtype = state.pos.dtype
    s0 = board_mod.signed_distance(board, tip_position(body, state))

    def step(carry, _):
        s, dist, done, hit = carry
        s_new = rk4_step(body, drag, s, dt)
        tip_new = tip_position(body, s_new)
        dist_new = board_mod.signed_distance(board, tip_new)
        cross_now = jnp.logical_and(~done, jnp.logical_and(dist > 0, dist_new <= 0))
        frac = dist / jnp.where(cross_now, dist - dist_new, 1.0)
        tip_old = tip_position(body, s)
        lerp = lambda a, b: a + frac * (b - a)  # noqa: E731
        quat = lerp(s.quat, s_new.quat)
        cand = dict(
            t_frac=frac,
            tip=lerp(tip_old, tip_new),
            quat=quat / jnp.linalg.norm(quat),
            vel=lerp(s.vel, s_new.vel),
        )
        cand["step"] = hit["count"]
        cand["count"] = hit["count"]
        hit = jax.tree.map(lambda h, c: jnp.where(cross_now, c, h), hit, cand)
        hit["count"] = hit["count"] + 1
        # Once crossed, hold the state: later steps would only waste accuracy (and can overflow).
        s_keep = jax.tree.map(lambda a, b: jnp.where(done | cross_now, a, b), s, s_new)
        return (s_keep, jnp.where(done | cross_now, dist, dist_new), done | cross_now, hit), (
            s_new.pos if record_path else None
        )

    hit0 = dict(
        t_frac=jnp.zeros((), dtype),
        tip=tip_position(body, state),
        quat=state.quat,
        vel=state.vel,
        step=jnp.zeros((), jnp.int32),
        count=jnp.zeros((), jnp.int32),
    )
    carry0 = (state, s0, jnp.zeros((), bool), hit0)
    if stop_at_crossing:
        _, (_, _, crossed, hit) = jax.lax.while_loop(lambda kc: (kc[0] < n) & ~kc[1][2],
                                                     lambda kc: (kc[0] + 1, step(kc[1], None)[0]),
                                                     (jnp.zeros((), jnp.int32), carry0))  # fmt: skip
        path = None
    else:
        (_, _, crossed, hit), path = jax.lax.scan(step, carry0, None, length=n)
    time = jnp.where(crossed, (hit["step"] + hit["t_frac"]) * dt, n * dt)
    hit_b = board_mod.to_board(board, hit["tip"])[:2]
    path = jnp.concatenate([state.pos[None], path]) if record_path else jnp.zeros((0, 3), dtype)
    return FlightResult(
        crossed=crossed,
        time=time.astype(dtype),
        hit_world=hit["tip"],
        hit_board=hit_b,
        quat=hit["quat"],
        vel=hit["vel"],
        angle_of_attack=_angle_of_attack(drag, hit["quat"], hit["vel"]),
        path=path,
    )


def vacuum_hit(body: DartBody, board: board_mod.BoardPose, state: DartState) -> FlightResult:
    """Closed-form vacuum flight with the attitude frozen at release (the seed paper's point model).

    The tip moves as p(t) = tip_0 + v t + g t^2 / 2; the crossing solves n.(p(t) - c) = 0, a quadratic
    (linear for a vertical board), taking the first positive root. `crossed` is False where the
    trajectory never reaches the plane (then time = +inf is replaced by 0 and the hit by the tip).
    """
    n = board.normal
    tip0 = tip_position(body, state)
    g = jnp.asarray(GRAVITY, state.vel.dtype)
    a = 0.5 * jnp.dot(n, g)
    b = jnp.dot(n, state.vel)
    c = jnp.dot(n, tip0 - board.centre)
    # a t^2 + b t + c = 0; use the stable root form; |a| tiny -> linear.
    disc = b * b - 4 * a * c
    sq = jnp.sqrt(jnp.maximum(disc, 0.0))
    q = -0.5 * (b + jnp.where(b >= 0, sq, -sq))
    linear = jnp.abs(a) < 1e-9
    safe_b = jnp.where(jnp.abs(b) > 1e-12, b, -1e-12)
    t_lin = -c / safe_b
    r1 = q / jnp.where(linear, 1.0, a)
    r2 = c / jnp.where(jnp.abs(q) > 1e-12, q, 1e-12)
    roots = jnp.where(linear, jnp.array([t_lin, t_lin]), jnp.array([r1, r2]))
    roots = jnp.where(roots > 0, roots, jnp.inf)
    t = jnp.min(roots)
    crossed = jnp.logical_and(jnp.isfinite(t), jnp.logical_or(linear, disc >= 0))
    t = jnp.where(crossed, t, 0.0)
    hit = tip0 + state.vel * t + 0.5 * g * t**2
    vel = state.vel + g * t
    return FlightResult(
        crossed=crossed,
        time=t,
        hit_world=hit,
        hit_board=board_mod.to_board(board, hit)[:2],
        quat=state.quat,
        vel=vel,
        angle_of_attack=_angle_of_attack(drag_mod.no_drag(), state.quat, vel),
        path=jnp.zeros((0, 3), state.pos.dtype),
    )


def flight_series(body: DartBody, drag: drag_mod.DragModel, state: DartState, dt: float, steps: int) -> DartState:
    """The dart's free flight (no board) sampled every dt: a DartState with leading axis steps + 1."""

    def step(s, _):
        s_new = rk4_step(body, drag, s, dt)
        return s_new, s_new

    _, states = jax.lax.scan(step, state, None, length=steps)
    return jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), state, states)


def state_from_tip_velocity(body: DartBody, tip: jax.Array, axis: jax.Array, vel: jax.Array, omega=None) -> DartState:
    """A DartState with its tip at `tip` (3,), its axis along `axis` (3,), COM velocity `vel` (3,)."""
    z = axis / jnp.linalg.norm(axis)
    ref = jnp.where(jnp.abs(z[2]) < 0.9, jnp.array([0.0, 0.0, 1.0]), jnp.array([1.0, 0.0, 0.0]))
    x = jnp.cross(ref, z)
    x = x / jnp.linalg.norm(x)
    y = jnp.cross(z, x)
    R = jnp.stack([x, y, z], axis=1)
    quat = mat_to_quat(R)
    omega = jnp.zeros(3, vel.dtype) if omega is None else omega
    return DartState(pos=tip - z * body.tip_offset, quat=quat, vel=vel, omega=omega)


def mat_to_quat(R: jax.Array) -> jax.Array:
    """(4,) w x y z unit quaternion of a rotation matrix (branch-free, Shepperd's method)."""
    m00, m11, m22 = R[0, 0], R[1, 1], R[2, 2]
    tr = m00 + m11 + m22
    cands = jnp.stack(
        [
            jnp.array([1 + tr, R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]),
            jnp.array([R[2, 1] - R[1, 2], 1 + m00 - m11 - m22, R[0, 1] + R[1, 0], R[0, 2] + R[2, 0]]),
            jnp.array([R[0, 2] - R[2, 0], R[0, 1] + R[1, 0], 1 - m00 + m11 - m22, R[1, 2] + R[2, 1]]),
            jnp.array([R[1, 0] - R[0, 1], R[0, 2] + R[2, 0], R[1, 2] + R[2, 1], 1 - m00 - m11 + m22]),
        ]
    )
    k = jnp.argmax(jnp.array([tr, m00, m11, m22]))
    q = cands[k]
    q = q / jnp.linalg.norm(q)
    return q * jnp.where(q[0] < 0, -1.0, 1.0)
