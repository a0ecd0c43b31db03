"""Release-state optimisation, the seed paper's Eq. (2), batched over thousands of starts.

Decision variables z = (q, v): joint angles (7,) rad and joint velocities (7,) rad/s at release.

    min |v|^2
    s.t. |q| <= q_max, |v| <= v_max                      (box: kept by projection)
         |J_r(q) v| <= omega_max                         (gripper angular speed)
         u = J_t(q) v parallel to the dart axis a(q)     (the paper's two det(.) = 0 conditions)
         a . u > 0                                       (the paper's det(.) > 0: tip first)
         bb_min <= p_tool(q) <= bb_max                   (release-position box)
         err = |hit - aim| <= err_max, t > 0             (dart_flight)

Why not the paper's det(.) form: det(f_x, J_t v) = 0 of 2-vectors vanishes with |v| and mixes the
world axes with the gripper's, so its gradient is tiny exactly where the optimiser wants to go
(low speed) and it is singular for some gripper attitudes. mjxdart uses the equivalent
h_par = (u - (a.u) a) / |u| = 0, the sine of the angle between velocity and dart axis as a vector
(3 rows, rank 2), and a.u >= u_min > 0; it is scale-free and its Jacobian is well conditioned for
any attitude.

Axis convention (the paper's is self-contradictory: "board 2 m away, offset -0.3 m in y" vs
"infinite plane at y = 2 m"): mjxdart throws along world +x; the board face is the plane x = 2 m
facing -x with its centre at (2.0, -0.3, 1.5). The paper's bounding box [0.125, -1.5, 0.4] ..
[0.5, 0, 0.875] is read in these axes unchanged: x (toward the board) 0.125-0.5 m in front of the
base, y 0 to -1.5 m (the board's side), z 0.4-0.875 m.

Solver: augmented Lagrangian with L-BFGS (optax, backtracking line search) on the inner problem and
the box kept by a smooth sine map, vmapped over starts (and over targets by the caller), then a short
descent along the active-constraint manifold and a Gauss-Newton feasibility polish on the equality and
active inequality rows. The flight model is the vacuum closed form (the paper's), and
with `flight='drag'` the aim point is corrected by a few fixed-point "aim-off" rounds against the
drag-integrated predictor, so the DRAGGED dart lands on the target (the paper's main mismatch).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from mjxdart.physics import board as board_mod
from mjxdart.physics import drag as drag_mod
from mjxdart.physics import flight, kinematics, unloading
from mjxdart.planning.limits import JointLimits
from mjxdart.runtime import cpu_cores

PAPER_BB_MIN = (0.125, -1.5, 0.4)
PAPER_BB_MAX = (0.5, 0.0, 0.875)

# Constraint groups, in the order of `constraint_rows`; each row is scaled to O(1) at violation 1.
INEQ_GROUPS = ("omega", "forward", "box", "time", "ramp_room")
EQ_GROUPS = ("parallel", "hit")
_HIT_SCALE = 0.01  # m: a 1 cm miss is a unit violation
_BOX_SCALE = 0.01  # m


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ReleaseProblem:
    """Numbers of Eq. (2), a pytree: a jitted solver takes it as an argument, so changing a limit or
    the box never recompiles (and a batch of problems vmaps).

    Attributes:
      q_max: (7,) joint position bound, rad.   v_max: (7,) joint speed bound, rad/s.
      omega_max: gripper angular-speed bound, rad/s.
      bb_min, bb_max: (3,) release-position box for the tool point, m.
      err_max: allowed predicted miss distance, m.
      min_speed: smallest tool speed along the dart axis, m/s (the strict a.u > 0).
      min_time: smallest time of flight, s (the strict t > 0).
      a_max: (7,) joint accelerations a ramp may use, rad/s^2 (mjxdart's addition; None: no ramp
        room rows). With them the NLP only returns release states that a smooth ramp can reach from
        rest and leave to rest INSIDE the joint range: the ramp takes t_up = max_i ramp_factor |v_i| / a_i
        (1.5: peak acceleration of the quintic), a coast t_coast, and moves each joint 0.5 v_i (t_up +
        t_coast) before and after the release configuration. The paper's endpoint search found ramps
        that left the range or had no room (section III-E); here that is a constraint.
      t_coast: the smooth ramp's constant-velocity segment, s.
      ramp_factor: ramp time from rest to v_i at acceleration a_i is ramp_factor |v_i| / a_i: 1.5 for
        the quintic (`smooth`), 1.25 for the trapezoid (mjxdart.planning.trajectory.RAMP_TIME_FACTOR). Its
        travel is always v (t_up + t_coast) / 2, so a smaller factor leaves more ramp room.
      coast_accel: (7,) rad/s^2 or None. With it, 7 more rows bound the joint accelerations that the
        ballistic coast (mjxdart.planning.task_space: the gripper moving as the free dart) needs AT the
        release: qdd = J^+ (g - Jdot v) per joint <= coast_accel. Without them the minimum-speed
        optimum is a whip-like state whose tool path is strongly curved, and keeping the gripper on
        the dart's parabola there needs 1e5 rad/s^2 (measured on the default board).
      coast_load: m/s^2 or None. With it, the 7 coast rows instead bound the pad load of a constant
        joint-velocity coast through the release (unloading.pad_load's b in the gripper frame): |b_x| (finger
        travel) and |b_z| at most coast_load, and b_y <= 0 (the pads pull the dart back along its axis:
        once they part it slides forward out of the jaws). The release the WSG can let go of cleanly.
        On the default board no start of 256 meets it at 2 m/s^2 (experiments/release_unloading.py).
      coast_unload: a share of the torque limits, or None. With it, the 7 coast rows instead bound,
        per joint, the larger of two ratios of the unloaded coast (unloading.unloading_torque: the
        `unloaded` kind's coast, the gripper's orientation free): the torque that takes the pad load
        off at the release instant over that share of chain.torque_limit, and the joint speed at the
        coast's ends, |v| + t_coast / 2 |qdd| to first order, over v_max. The release speed alone is
        not enough: on a board 1.8 m out the coast's own acceleration carried joint 6 from 5.0 to
        5.8 rad/s at its end (v_max 5.2).
    """

    q_max: jax.Array
    v_max: jax.Array
    omega_max: jax.Array | float = 0.5
    bb_min: jax.Array = dataclasses.field(default_factory=lambda: np.array(PAPER_BB_MIN))
    bb_max: jax.Array = dataclasses.field(default_factory=lambda: np.array(PAPER_BB_MAX))
    err_max: jax.Array | float = 1e-3
    min_speed: jax.Array | float = 0.5
    min_time: jax.Array | float = 0.02
    a_max: jax.Array | None = None
    t_coast: jax.Array | float = 0.08
    ramp_factor: jax.Array | float = 1.5
    coast_accel: jax.Array | None = None
    ramp_torque: jax.Array | None = None
    coast_load: jax.Array | float | None = None
    coast_unload: jax.Array | float | None = None

    @staticmethod
    def from_limits(limits: JointLimits, **overrides) -> ReleaseProblem:
        """The problem for a limits preset (omega_max from the preset); keyword overrides any field."""
        fields = dict(
            q_max=np.asarray(limits.position, float),
            v_max=np.asarray(limits.velocity, float),
            omega_max=float(limits.omega_max),
        )
        fields.update(overrides)
        return ReleaseProblem(**fields)

    def replace(self, **changes) -> ReleaseProblem:
        return dataclasses.replace(self, **changes)


@dataclasses.dataclass(frozen=True)
class SolverOptions:
    """Augmented-Lagrangian settings (static)."""

    inner: str = "lbfgs"  # or "adam"
    # L-BFGS line search: "backtracking" (Armijo) or "zoom" (strong Wolfe). Measured on the default
    # problem's 256 starts, keys 0-3 (2-core CPU, descent 30, benchmarks/release_nlp.csv): backtracking
    # 11/8/8/7 feasible starts against zoom's 2/3/3/1, the best |v|^2 lower on every key, solve
    # 39-45 s instead of 64-70 s.
    linesearch: str = "backtracking"
    outer_iterations: int = 10
    inner_iterations: int = 40
    learning_rate: float = 0.02  # Adam only
    penalty_init: float = 10.0
    penalty_growth: float = 2.0
    penalty_max: float = 1e5
    polish_iterations: int = 8
    feasibility_tol: float = 1e-5
    phase1_iterations: int = 60  # steps on the violation alone, before the cost enters
    # Projected-gradient steps along the constraint manifold. The adaptive step has collapsed by ~30:
    # 30, 100 and 500 gave the same solutions on the default problem's 256 starts (keys 0 and 1), 500
    # cost ~55 s more of a 2-core CPU solve.
    descent_iterations: int = 30

    def __post_init__(self):
        if self.inner not in ("lbfgs", "adam"):
            raise ValueError(f"SolverOptions.inner={self.inner!r}: allowed 'lbfgs', 'adam'")
        if self.linesearch not in ("backtracking", "zoom"):
            raise ValueError(f"SolverOptions.linesearch={self.linesearch!r}: allowed 'backtracking', 'zoom'")


class ReleaseTarget(NamedTuple):
    """Per-target inputs (batchable): the board pose and the aim point in board coordinates (2,) m."""

    board: board_mod.BoardPose
    aim: jax.Array


def _split(z: jax.Array) -> tuple[jax.Array, jax.Array]:
    return z[:7], z[7:]


def predict(chain: kinematics.ArmChain, body: flight.DartBody, target: ReleaseTarget, z: jax.Array):
    """Vacuum flight of the dart released rigidly at z: (FlightResult, ArmPose, tool lin vel, ang vel)."""
    q, v = _split(z)
    pose = kinematics.forward(chain, q)
    J_p, J_r = kinematics.point_jacobian(pose, pose.tool_pos)
    u, w = J_p @ v, J_r @ v
    state = kinematics.dart_release_state(chain, q, v)
    return flight.vacuum_hit(body, target.board, state), pose, u, w


def constraint_rows(
    problem: ReleaseProblem, chain: kinematics.ArmChain, body: flight.DartBody, target: ReleaseTarget, z: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """(g (N_G,) <= 0, h (N_H,) == 0), scaled rows of Eq. (2) at z (14,).

    g: [omega (1), forward (1), box (6), time (1), ramp room (14, rad), ballistic coast (7)];
    h: [parallel (3), hit (2)].
    """
    hit, pose, u, w = predict(chain, body, target, z)
    q, v = _split(z)
    excursion = ramp_excursion(problem, v, ramp_accel(problem, chain, q, v))
    a = pose.tool_rot[:, 1]
    au = jnp.dot(a, u)
    speed = jnp.sqrt(jnp.sum(u**2) + 1e-12)
    omega2 = jnp.sum(w**2)
    g = jnp.concatenate(
        [
            jnp.array([(omega2 - problem.omega_max**2) / problem.omega_max**2]),
            jnp.array([(problem.min_speed - au) / problem.min_speed]),
            (pose.tool_pos - jnp.asarray(problem.bb_max, z.dtype)) / _BOX_SCALE,
            (jnp.asarray(problem.bb_min, z.dtype) - pose.tool_pos) / _BOX_SCALE,
            jnp.array([(problem.min_time - jnp.where(hit.crossed, hit.time, -1.0)) / problem.min_time]),
            jnp.abs(q - excursion) - problem.q_max,
            jnp.abs(q + excursion) - problem.q_max,
            coast_rows(problem, chain, q, v),
        ]
    )
    h = jnp.concatenate(
        [(u - au * a) / jnp.maximum(speed, problem.min_speed), (hit.hit_board - target.aim) / _HIT_SCALE]
    )
    return g, h


N_G, N_H = 30, 5  # rows of constraint_rows


def coast_rows(problem: ReleaseProblem, chain: kinematics.ArmChain, q: jax.Array, v: jax.Array) -> jax.Array:
    """(7,) |qdd_i| / coast_accel_i - 1 of the ballistic coast at the release, or with coast_load the pad
    load rows (ReleaseProblem.coast_load; the last 4 then -1); all -1 without either."""
    if problem.coast_unload is not None:
        return unload_rows(problem, chain, q, v)
    if problem.coast_load is not None:
        b, _ = unloading.pad_load(chain, q, v)
        R = kinematics.forward(chain, q).tool_rot  # gripper frame: x finger travel, y approach (dart axis)
        bg = R.T @ b
        lim = jnp.asarray(problem.coast_load, q.dtype)
        return jnp.concatenate([jnp.abs(bg[0::2]) / lim - 1.0, jnp.array([bg[1] / lim]), -jnp.ones(4, q.dtype)])
    if problem.coast_accel is None:
        return -jnp.ones(7, q.dtype)
    from mjxdart.planning import task_space

    qdd = task_space.release_acceleration(chain, q, v)
    return jnp.sqrt(qdd**2 + 1e-12) / jnp.asarray(problem.coast_accel, q.dtype) - 1.0


def unload_rows(problem: ReleaseProblem, chain: kinematics.ArmChain, q: jax.Array, v: jax.Array) -> jax.Array:
    """(7,) the coast_unload rows (ReleaseProblem.coast_unload): per joint the larger of the unloading
    torque's share of the limit at the release and the coast-end speed's share of v_max."""
    tau_max = jnp.asarray(chain.torque_limit, q.dtype)
    h = 0.5 * jnp.asarray(problem.t_coast, q.dtype)
    tau, a = unloading.unloading_torque(chain, q, v, tau_max)
    torque = jnp.abs(tau) / (jnp.asarray(problem.coast_unload, q.dtype) * tau_max)
    speed = (jnp.abs(v) + h * jnp.sqrt(a**2 + 1e-12)) / jnp.asarray(problem.v_max, q.dtype)
    return jnp.maximum(torque, speed) - 1.0


def ramp_accel(problem: ReleaseProblem, chain: kinematics.ArmChain, q: jax.Array, v: jax.Array):
    """(7,) joint accelerations, rad/s^2, the ramp-room rows assume (see ReleaseProblem.a_max, ramp_torque)."""
    if problem.ramp_torque is None:
        return None if problem.a_max is None else jnp.asarray(problem.a_max, v.dtype)
    tau = jnp.asarray(problem.ramp_torque, v.dtype)
    M = jnp.asarray(chain.inertia_diag, v.dtype)

    def accel(grav):
        return jnp.maximum(tau - grav, 0.05 * tau) / M

    g_r = jnp.abs(kinematics.gravity_torque(chain, q))
    exc = 0.5 * v * (_soft_ramp_time(v, accel(g_r), problem.ramp_factor) + problem.t_coast)
    # Both ramp ends in one vmapped call: one traced copy of the arm recursion instead of two (the rows
    # sit inside every solver loop; their StableHLO 3480 -> 3041 lines), the same arithmetic.
    ends = jax.vmap(lambda qq: kinematics.gravity_torque(chain, qq))(jnp.stack([q - exc, q + exc]))
    grav = jnp.maximum(g_r, jnp.max(jnp.abs(ends), axis=0))
    return accel(grav)


def _soft_ramp_time(v, a, factor):
    r = factor * jnp.abs(v) / a
    return jnp.sum(r**8 + 1e-24) ** 0.125


def ramp_time(problem: ReleaseProblem, v: jax.Array, a=None) -> jax.Array:
    """Ramp duration (s) from rest to v: a soft max (8-norm) over joints of ramp_factor |v_i| / a_i
    (a: ramp_accel's, default the constant a_max)."""
    a = problem.a_max if a is None else a
    if a is None:
        return jnp.zeros((), v.dtype)
    return _soft_ramp_time(v, jnp.asarray(a, v.dtype), jnp.asarray(problem.ramp_factor, v.dtype))


def ramp_excursion(problem: ReleaseProblem, v: jax.Array, a=None) -> jax.Array:
    """(7,) joint travel, rad, of the ramp up to (and down from) the release configuration."""
    a = problem.a_max if a is None else a
    if a is None:
        return jnp.zeros_like(v)
    return 0.5 * v * (ramp_time(problem, v, a) + problem.t_coast)


def _box(problem: ReleaseProblem, dtype) -> tuple[jax.Array, jax.Array]:
    hi = jnp.concatenate([jnp.asarray(problem.q_max, dtype), jnp.asarray(problem.v_max, dtype)])
    return -hi, hi


def cost(problem: ReleaseProblem, z: jax.Array) -> jax.Array:
    """|v|^2 scaled by the velocity limits (dimensionless)."""
    _, v = _split(z)
    return jnp.sum(v**2) / jnp.sum(jnp.asarray(problem.v_max, z.dtype) ** 2)


def raw_cost(z: jax.Array) -> jax.Array:
    """The paper's cost |v|^2, (rad/s)^2."""
    return jnp.sum(z[7:] ** 2)


def violation(problem, chain, body, target, z) -> dict[str, jax.Array]:
    """Largest violation per constraint group, in physical units (rad/s, m/s, m, s, rad, m)."""
    g, h = constraint_rows(problem, chain, body, target, z)
    lo, hi = _box(problem, z.dtype)
    q_over = jnp.max(jnp.maximum(jnp.abs(z[:7]) - hi[:7], 0.0))
    v_over = jnp.max(jnp.maximum(jnp.abs(z[7:]) - hi[7:], 0.0))
    pos = lambda x: jnp.maximum(x, 0.0)  # noqa: E731
    return {
        "joint_position": q_over,
        "joint_velocity": v_over,
        "omega": pos(g[0]) * problem.omega_max**2 / (2 * problem.omega_max),  # ~ |w| - omega_max
        "forward": pos(g[1]) * problem.min_speed,
        "box": jnp.max(pos(g[2:8])) * _BOX_SCALE,
        "time": pos(g[8]) * problem.min_time,
        "ramp_room": jnp.max(pos(g[9:23])),  # rad beyond the joint range
        "coast_accel": jnp.max(pos(g[23:30])),  # fraction beyond the coast's acceleration bound
        "parallel": jnp.max(jnp.abs(h[:3])),
        "hit": pos(jnp.linalg.norm(h[3:5]) * _HIT_SCALE - problem.err_max),
    }


def _minimise(fun, y0, aux, aux_axes, iterations, method: str, learning_rate: float, linesearch: str):
    """Unconstrained minimisation of fun(y, a) from every row of y0 (n, d) at once, by L-BFGS (Armijo
    backtracking or strong-Wolfe zoom line search) or Adam; `aux` holds the per-row arguments a
    (vmapped with `aux_axes`); `iterations` may be traced (one compiled loop serves every call site
    that differs only in its iteration count). Returns (n, d).

    The loop runs outside the vmap over rows (each iteration one vmapped step): jax batches a vmapped
    loop by re-tracing its body to a fixed point of which carries are batched, at every level of
    nesting, and for the solver's scan > L-BFGS loop > line-search loop that made tracing the NLP
    5x slower than tracing one start (2-core CPU: 24.6 s against 4.6 s)."""
    if method == "adam":
        opt = optax.adam(learning_rate)

        def step(y, st, a):
            g = jax.grad(fun)(y, a)
            upd, st = opt.update(jnp.where(jnp.isfinite(g), g, 0.0), st, y)
            return optax.apply_updates(y, upd), st
    else:
        ls = (optax.scale_by_backtracking_linesearch(max_backtracking_steps=12, store_grad=True)
              if linesearch == "backtracking" else optax.scale_by_zoom_linesearch(max_linesearch_steps=12))  # fmt: skip
        opt = optax.lbfgs(linesearch=ls)

        def step(y, st, a):
            f = lambda y: fun(y, a)  # noqa: E731
            value, g = optax.value_and_grad_from_state(f)(y, state=st)
            upd, st_new = opt.update(g, st, y, value=value, grad=g, value_fn=f)
            y_new = optax.apply_updates(y, upd)
            ok = jnp.all(jnp.isfinite(y_new)) & jnp.isfinite(value)
            return jnp.where(ok, y_new, y), jax.tree.map(lambda a, b: jnp.where(ok, a, b), st_new, st)

    batched_step = jax.vmap(step, in_axes=(0, 0, aux_axes))
    state = (y0, jax.vmap(opt.init)(y0))
    y, _ = jax.lax.fori_loop(0, iterations, lambda i, c: batched_step(*c, aux), state)
    return y


def _al_solve(problem, options, chain, body, target, Z, target_axes=None):
    """Augmented Lagrangian from every start of Z (n, 14) -> (n, 14); the box is kept by the smooth map
    z = hi sin(y). `target_axes`: vmap axes of `target` (None: one target for all starts)."""
    lo, hi = _box(problem, Z.dtype)
    to_z = lambda y: hi * jnp.sin(y)  # noqa: E731
    Y0 = jnp.arcsin(jnp.clip(Z / hi, -0.999, 0.999))
    n = Z.shape[0]
    batched_rows = jax.vmap(lambda y, t: constraint_rows(problem, chain, body, t, to_z(y)), in_axes=(0, target_axes))

    # Phase 1 (steps on the violation alone) is the augmented Lagrangian with no cost, no multipliers
    # and rho = 2, i.e. exactly sum(max(g, 0)^2) + sum(h^2): it runs as the first outer step of one
    # scan, so the L-BFGS loop is traced and compiled once (CPU: ~50 s less compile, see git log).
    def outer(carry, phase1):
        Y, MU, LAM, rho = carry
        rho_l = jnp.where(phase1, 2.0, rho)
        weight = jnp.where(phase1, 0.0, 1.0)

        def lagrangian(y, a):
            mu, lam, t = a
            mu_l, lam_l = jnp.where(phase1, 0.0, mu), jnp.where(phase1, 0.0, lam)
            g, h = constraint_rows(problem, chain, body, t, to_z(y))
            al_g = (jnp.sum(jnp.maximum(mu_l + rho_l * g, 0.0) ** 2) - jnp.sum(mu_l**2)) / (2 * rho_l)
            return weight * cost(problem, to_z(y)) + al_g + jnp.dot(lam_l, h) + 0.5 * rho_l * jnp.sum(h**2)

        iterations = jnp.where(phase1, options.phase1_iterations, options.inner_iterations)
        Y = _minimise(lagrangian, Y, (MU, LAM, target), (0, 0, target_axes), iterations, options.inner,
                      options.learning_rate, options.linesearch)  # fmt: skip
        G, H = batched_rows(Y, target)
        MU = jnp.where(phase1, MU, jnp.maximum(MU + rho * G, 0.0))
        LAM = jnp.where(phase1, LAM, LAM + rho * H)
        rho = jnp.where(phase1, rho, jnp.minimum(rho * options.penalty_growth, options.penalty_max))
        return (Y, MU, LAM, rho), None

    init = (Y0, jnp.zeros((n, N_G), Z.dtype), jnp.zeros((n, N_H), Z.dtype), jnp.asarray(options.penalty_init, Z.dtype))
    phases = jnp.array([True] * bool(options.phase1_iterations) + [False] * options.outer_iterations)
    (Y, _, _, _), _ = jax.lax.scan(outer, init, phases)
    return _polish(problem, options, chain, body, target, jnp.clip(to_z(Y), lo, hi), target_axes)


def _active_jacobian(problem, chain, body, target, z, lo, hi):
    """(rows (N_G + N_H,), J (N_G + N_H, 14), infeasibility ()) at z: the equality and near-active
    inequality rows and their Jacobian, bound-active columns zeroed; the infeasibility is
    `_infeasibility` of all rows, from the same evaluation."""

    def rows(z):
        g, h = constraint_rows(problem, chain, body, target, z)
        c = jnp.concatenate([g, h])
        return c, c

    J, c = jax.jacfwd(rows, has_aux=True)(z)
    active = jnp.concatenate([c[:N_G] > -1e-3, jnp.ones(N_H, bool)])
    free = jnp.logical_and(z > lo + 1e-7, z < hi - 1e-7)
    return jnp.where(active, c, 0.0), J * active[:, None] * free[None, :], _squared_violation(c[:N_G], c[N_G:])


def _polish(problem, options, chain, body, target, Z, target_axes=None):
    """Reduces the cost along the active-constraint manifold (projected gradient + Gauss-Newton
    restoration, Rosen's method), then Gauss-Newton steps onto {h = 0, active g = 0}; every start of
    Z (n, 14) at once -> (n, 14). `target_axes`: vmap axes of `target` (None: one for all starts).

    One scan runs all of it: a Gauss-Newton step, `descent_iterations` descent steps, then
    `polish_iterations` Gauss-Newton steps. A descent step is three linearisations of the rows in a
    loop (the first projects the cost gradient onto the active rows' null space and steps along it,
    the next two are Gauss-Newton restoration steps), kept only if the cost fell and the
    infeasibility did not grow; a Gauss-Newton step is one linearisation, always kept. So the rows'
    Jacobian is traced once, not at every site (the descent with its own Gauss-Newton copies was half
    the NLP's StableHLO and ~50 s of its CPU compile). The scan runs outside the vmap over starts
    (see `_minimise`)."""
    lo, hi = _box(problem, Z.dtype)
    gcost = jax.grad(lambda z: cost(problem, z))
    eye = jnp.eye(N_G + N_H, dtype=Z.dtype)

    def linearised_step(k, carry, descending, step, t):
        p, inf0 = carry
        r, J, inf = _active_jacobian(problem, chain, body, t, p, lo, hi)
        free = jnp.logical_and(p > lo + 1e-7, p < hi - 1e-7)
        g = gcost(p) * free
        w = jnp.linalg.solve(J @ J.T + 1e-9 * eye, jnp.stack([r, J @ g], axis=1))
        newton = jnp.clip(p - J.T @ w[:, 0], lo, hi)
        newton = jnp.where(jnp.all(jnp.isfinite(newton)), newton, p)
        P_g = g - J.T @ w[:, 1]
        tangent = jnp.clip(p - step * P_g / (jnp.linalg.norm(P_g) + 1e-12), lo, hi)
        first = jnp.logical_and(descending, k == 0)
        return jnp.where(first, tangent, newton), jnp.where(k == 0, inf, inf0)

    def polish_step(z, step, descending, t):
        n = jnp.where(descending, 3, 1)
        trial, inf_z = jax.lax.fori_loop(0, n, lambda k, c: linearised_step(k, c, descending, step, t),
                                         (z, jnp.zeros((), z.dtype)))
        better = jnp.logical_and(
            cost(problem, trial) < cost(problem, z),
            _infeasibility(problem, chain, body, t, trial) <= jnp.maximum(inf_z, 1e-10),
        )
        keep = jnp.logical_or(jnp.logical_not(descending), better)
        step = jnp.where(descending, jnp.where(better, step * 1.5, step * 0.5), step)
        return jnp.where(keep, trial, z), step

    batched_step = jax.vmap(polish_step, in_axes=(0, 0, None, target_axes))
    d = options.descent_iterations
    modes = jnp.array([True] * d + [False] * options.polish_iterations)
    if d:
        modes = jnp.concatenate([jnp.array([False]), modes])
    init = (Z, jnp.full(Z.shape[:1], 0.05, Z.dtype))
    (Z, _), _ = jax.lax.scan(lambda c, m: (batched_step(*c, m, target), None), init, modes)
    return Z


def _squared_violation(g: jax.Array, h: jax.Array) -> jax.Array:
    """sum(max(g, 0)^2) + sum(h^2) of inequality rows g <= 0 and equality rows h = 0."""
    return jnp.sum(jnp.maximum(g, 0.0) ** 2) + jnp.sum(h**2)


def _infeasibility(problem, chain, body, target, z):
    return _squared_violation(*constraint_rows(problem, chain, body, target, z))


def random_starts(key: jax.Array, problem: ReleaseProblem, n: int, dtype=jnp.float32) -> jax.Array:
    """(n, 14) starts: q uniform in 0.9 of the position range, v uniform in 0.5 of the velocity range."""
    kq, kv = jax.random.split(key)
    qmax = jnp.asarray(problem.q_max, dtype) * 0.9
    vmax = jnp.asarray(problem.v_max, dtype) * 0.5
    q = jax.random.uniform(kq, (n, 7), dtype, -1.0, 1.0) * qmax
    v = jax.random.uniform(kv, (n, 7), dtype, -1.0, 1.0) * vmax
    return jnp.concatenate([q, v], axis=1)


def informed_start(problem: ReleaseProblem, chain: kinematics.ArmChain, target: ReleaseTarget, q: jax.Array):
    """(14,) start for joint angles q: v = J^+ [s a; 0], a pure translation along the dart axis a.

    The speed s is the vacuum ballistic speed that carries a throw along a from the tool point to
    the board centre's height at the board plane (6 m/s where that direction cannot reach it).
    """
    pose = kinematics.forward(chain, q)
    J_p, J_r = kinematics.point_jacobian(pose, pose.tool_pos)
    a = pose.tool_rot[:, 1]
    n = target.board.normal
    D = jnp.dot(n, pose.tool_pos - target.board.centre)  # distance in front of the plane
    along = -jnp.dot(n, a)  # share of a toward the plane
    rise = D * a[2] / jnp.maximum(along, 1e-3) - (target.board.centre[2] - pose.tool_pos[2])
    s2 = 9.81 * D**2 / (2 * jnp.maximum(along, 1e-3) ** 2 * jnp.maximum(rise, 1e-6))
    reachable = jnp.logical_and(along > 0.05, rise > 1e-3)
    s = jnp.clip(jnp.where(reachable, jnp.sqrt(s2), 6.0), 1.0, 12.0)
    J = jnp.concatenate([J_p, J_r])
    twist = jnp.concatenate([s * a, jnp.zeros(3, q.dtype)])
    v = J.T @ jnp.linalg.solve(J @ J.T + 1e-6 * jnp.eye(6, dtype=q.dtype), twist)
    vmax = jnp.asarray(problem.v_max, q.dtype)
    return jnp.concatenate([q, jnp.clip(v, -vmax, vmax)])


def starts(
    key: jax.Array,
    problem: ReleaseProblem,
    chain: kinematics.ArmChain,
    target: ReleaseTarget,
    n: int,
    informed_share: float = 0.75,
    pool_factor: int = 16,
    dtype=jnp.float32,
) -> jax.Array:
    """(n, 14) multi-starts.

    `informed_share` of them: from a pool of pool_factor x n random configurations, those whose tool
    point is closest to the release box and whose dart axis points most toward the board, each with
    the pure-translation velocity of `informed_start`. The rest are uniformly random (q, v).
    """
    k_rand, k_q = jax.random.split(key)
    z = random_starts(k_rand, problem, n, dtype)
    n_inf = int(round(n * informed_share))
    if n_inf == 0:
        return z
    qmax = jnp.asarray(problem.q_max, dtype) * 0.95
    pool = jax.random.uniform(k_q, (n_inf * pool_factor, 7), dtype, -1.0, 1.0) * qmax
    lo, hi = jnp.asarray(problem.bb_min, dtype), jnp.asarray(problem.bb_max, dtype)

    def score(q):
        pose = kinematics.forward(chain, q)
        out = jnp.sum(jnp.maximum(pose.tool_pos - hi, 0) + jnp.maximum(lo - pose.tool_pos, 0))
        to_board = target.board.centre - pose.tool_pos
        facing = jnp.dot(pose.tool_rot[:, 1], to_board / jnp.linalg.norm(to_board))
        return out + 0.2 * (1.0 - facing)

    best = jnp.argsort(jax.vmap(score)(pool))[:n_inf]
    zi = jax.vmap(lambda qq: informed_start(problem, chain, target, qq))(pool[best])
    return z.at[:n_inf].set(zi)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class StartResults:
    """Results of every start (leading axis = starts).

    Attributes:
      z: (n, 14) [q rad; v rad/s].  cost: (n,) |v|^2 (rad/s)^2.
      max_violation: (n,) largest violation over every group (units of that group, see `violation`).
      violations: dict group -> (n,).  hit_board: (n, 2) predicted hit, m.  time: (n,) s.
    """

    z: jax.Array
    cost: jax.Array
    max_violation: jax.Array
    violations: dict
    hit_board: jax.Array
    time: jax.Array


def evaluate(problem, chain, body, target, z) -> StartResults:
    """Cost, violations and the (vacuum) prediction of one solution z (vmap for many)."""
    viol = violation(problem, chain, body, target, z)
    hit, _, _, _ = predict(chain, body, target, z)
    mv = jnp.max(jnp.stack(list(viol.values())))
    mv = jnp.where(jnp.all(jnp.isfinite(z)), mv, jnp.inf)
    return StartResults(
        z=z, cost=raw_cost(z), max_violation=mv, violations=viol, hit_board=hit.hit_board, time=hit.time
    )


def make_solver(chain: kinematics.ArmChain, body: flight.DartBody, options: SolverOptions = SolverOptions()):
    """jit(vmap) solver: (problem, target, starts (n, 14)) -> StartResults for every start."""

    def solve_all(problem: ReleaseProblem, target: ReleaseTarget, starts: jax.Array) -> StartResults:
        z = _al_solve(problem, options, chain, body, target, starts)
        return jax.vmap(lambda zz: evaluate(problem, chain, body, target, zz))(z)

    return jax.jit(solve_all)


def cpu_parts(n: int, cores: int | None = None) -> int:
    """How many processes mjxdart.planning.nlp_processes.solve_in_processes should split n starts over: on the
    CPU backend one per core (cores: default cpu_cores.available_cores(), a sweep worker's share), at most 4, that
    divides n, since one call of the vmapped solver keeps only ~1.2 of 2 cores busy
    (docs/history-benchmarks-1ms.md); 1 on an accelerator, where one call fills the device."""
    if jax.default_backend() != "cpu":
        return 1
    if cores is None:
        cores = cpu_cores.available_cores()
    p = max(1, min(4, cores))
    while n % p:
        p -= 1
    return p


def make_retargeter(chain: kinematics.ArmChain, body: flight.DartBody, iterations: int = 12, batched: bool = False):
    """jit: (problem, target, z (14,)) -> StartResults of the minimal-norm Gauss-Newton move of z onto
    the constraints for a new aim point (batched: target.aim (k, 2) and z (k, 14), one board). It is
    used by the aim-off loops: a full re-solve could jump to another local minimum whose drag offset
    differs, so the fixed point would not converge."""
    opts = SolverOptions(polish_iterations=iterations, descent_iterations=0)

    if batched:

        def run_batch(problem, board, aim, Z):
            target, axes = ReleaseTarget(board, aim), ReleaseTarget(None, 0)
            Z = _polish(problem, opts, chain, body, target, Z, axes)
            return jax.vmap(lambda t, z: evaluate(problem, chain, body, t, z), in_axes=(axes, 0))(target, Z)

        return jax.jit(run_batch)

    def run(problem, target, z):
        z = _polish(problem, opts, chain, body, target, z[None])[0]
        return evaluate(problem, chain, body, target, z)

    return jax.jit(run)


@dataclasses.dataclass(frozen=True)
class ReleaseSolution:
    """The best start of a multi-start solve (host numpy values).

    Attributes:
      status: 'feasible' or 'infeasible'.
      q: (7,) rad.  v: (7,) rad/s.  cost: |v|^2, (rad/s)^2.
      violations: group -> largest violation (physical units); binding: groups violated (infeasible).
      hit_board: (2,) predicted hit of the vacuum model, m; time: flight time, s.
      drag_hit_board: (2,) hit predicted with drag (None for flight='vacuum'), m.
      aim: (2,) the aim point finally used, m (differs from the target under aim-off).
      feasible_fraction: share of starts that converged feasible.
      n_starts: number of starts.
      message: human-readable summary.
    """

    status: str
    q: np.ndarray
    v: np.ndarray
    cost: float
    violations: dict
    binding: tuple
    hit_board: np.ndarray
    time: float
    drag_hit_board: np.ndarray | None
    aim: np.ndarray
    feasible_fraction: float
    n_starts: int
    message: str


def pick_best(results: StartResults, tol: float) -> tuple[int, bool, float]:
    """(index of the best start, feasible?, feasible fraction): cheapest feasible, else least violation."""
    mv = np.asarray(results.max_violation)
    c = np.asarray(results.cost)
    feas = np.isfinite(mv) & (mv <= tol)
    if feas.any():
        i = int(np.argmin(np.where(feas, c, np.inf)))
        return i, True, float(feas.mean())
    return int(np.nanargmin(np.where(np.isfinite(mv), mv, np.inf))), False, 0.0


def solve_release(
    key: jax.Array,
    problem: ReleaseProblem,
    chain: kinematics.ArmChain,
    body: flight.DartBody,
    board: board_mod.BoardPose,
    n_starts: int = 1024,
    options: SolverOptions = SolverOptions(),
    flight_model: str = "vacuum",
    drag: drag_mod.DragModel | None = None,
    aim_off_rounds: int = 8,
    solver=None,
    progress=None,
) -> ReleaseSolution:
    """Multi-start Eq. (2) for one board; returns the best feasible solution or an infeasibility report.

    Args:
      key: PRNG key for the random starts.
      flight_model: 'vacuum' (the paper's) or 'drag' (aim-off against `drag`, default weathervane).
      solver: a `make_solver(...)` result to reuse its compilation.
      progress: optional callable(str) for progress lines.
    """
    if flight_model not in ("vacuum", "drag"):
        raise ValueError(f"flight_model {flight_model!r}: allowed 'vacuum' or 'drag'")
    if n_starts < 1:
        raise ValueError(f"n_starts={n_starts}: must be >= 1")
    solver = solver or make_solver(chain, body, options)
    problem = jax.tree.map(jnp.asarray, problem)
    board = board_mod.as_device(board)
    aim = jnp.zeros(2)
    z0 = starts(key, problem, chain, ReleaseTarget(board, aim), n_starts)
    res = solver(problem, ReleaseTarget(board, aim), z0)
    i, ok, frac = pick_best(res, options.feasibility_tol)
    if progress:
        progress(f"release NLP: {n_starts} starts, {frac:.1%} feasible, best |v|^2 {float(res.cost[i]):.3f}")
    drag_hit = None
    if flight_model == "drag" and ok:
        model = drag if drag is not None else drag_mod.WeathervaneDrag()
        dragged = jax.jit(
            lambda z, b: flight.simulate_flight(body, model, b, kinematics.dart_release_state(chain, z[:7], z[7:]))
        )
        # Aim-off: move the best solution alone (Gauss-Newton, minimal change), so the drag offset
        # is that of the solution being corrected.
        retarget = make_retargeter(chain, body)
        evaluate_jit = jax.jit(lambda p, t, z: evaluate(p, chain, body, t, z))
        z = res.z[i]
        for r in range(aim_off_rounds):
            d = dragged(z, board)
            if progress:
                progress(f"aim-off round {r + 1}: drag miss {float(jnp.linalg.norm(d.hit_board)) * 1e3:.2f} mm")
            if float(jnp.linalg.norm(d.hit_board)) < 0.25 * float(problem.err_max):
                break
            aim = aim - d.hit_board
            one = retarget(problem, ReleaseTarget(board, aim), z)
            z = one.z
        res = jax.tree.map(lambda x: x[None], evaluate_jit(problem, ReleaseTarget(board, aim), z))
        i = 0
        ok = bool(res.max_violation[0] <= options.feasibility_tol)
        drag_hit = np.asarray(dragged(res.z[i], board).hit_board)
    viol = {k: float(v[i]) for k, v in res.violations.items()}
    tol = options.feasibility_tol
    binding = tuple(k for k, v in viol.items() if v > tol)
    if ok and drag_hit is not None and np.linalg.norm(drag_hit) > float(problem.err_max) + tol:
        ok, binding = False, ("hit_with_drag",)
    z = np.asarray(res.z[i], dtype=np.float64)
    status = "feasible" if ok else "infeasible"
    msg = (
        f"{status}: |v|^2 = {float(res.cost[i]):.4f} (rad/s)^2, max joint speed {np.max(np.abs(z[7:])):.3f} rad/s"
        if ok
        else f"infeasible: no start met every constraint; smallest violation {float(res.max_violation[i]):.3g}, "
        f"binding: {', '.join(binding) or 'none'}"
    )
    return ReleaseSolution(
        status=status,
        q=z[:7],
        v=z[7:],
        cost=float(res.cost[i]),
        violations=viol,
        binding=binding,
        hit_board=np.asarray(res.hit_board[i]),
        time=float(res.time[i]),
        drag_hit_board=drag_hit,
        aim=np.asarray(aim),
        feasible_fraction=frac,
        n_starts=n_starts,
        message=msg,
    )


def make_cmaes_solver(
    chain: kinematics.ArmChain,
    body: flight.DartBody,
    popsize: int = 32,
    generations: int = 300,
    penalty: float = 1e3,
    options: SolverOptions = SolverOptions(),
):
    """Eq. (2) by CMA-ES, the second method: jit(vmap over restarts) of (problem, target, starts (r, 14),
    key) -> StartResults.

    Each restart is an independent CMA-ES run from one start on the penalty function
    cost + penalty * (sum max(g, 0)^2 + sum h^2 + |x - clip(x)|^2), evaluated at the clipped point; its best point is
    then polished (manifold descent + Gauss-Newton) exactly like the gradient solver's, so both report
    the same constraint tolerance. vmap over targets by vmapping the returned function.
    """
    from mjxdart.optim import cmaes

    cfg = cmaes.CMAConfig.default(14, popsize)

    def one(problem, target, z0, key):
        lo, hi = _box(problem, z0.dtype)

        def penalised(x):
            z = jnp.clip(x, lo, hi)
            g, h = constraint_rows(problem, chain, body, target, z)
            outside = jnp.sum((x - z) ** 2)  # no flat plateau outside the box for the mean to drift on
            val = cost(problem, z) + penalty * (jnp.sum(jnp.maximum(g, 0.0) ** 2) + jnp.sum(h**2) + outside)
            return jnp.where(jnp.isfinite(val), val, jnp.inf)

        return jnp.clip(cmaes.minimize(cfg, jax.vmap(penalised), key, z0, 0.1, generations).best_x, lo, hi)

    def run(problem, target, starts, key):
        keys = jax.random.split(key, starts.shape[0])
        Z = jax.vmap(one, in_axes=(None, None, 0, 0))(problem, target, starts, keys)
        Z = _polish(problem, options, chain, body, target, Z)
        return jax.vmap(lambda z: evaluate(problem, chain, body, target, z))(Z)

    return jax.jit(run)
