"""Joint paths that make the held dart follow a prescribed rigid motion in task space (differential IK).

The dart point c (the dart's centre of mass, held rigidly in the grasp) and the gripper's orientation
R follow

    c(tau) = c_r + v_c sigma(tau) + g_on * g tau^2 / 2,     R(tau) = exp([omega] sigma(tau)) R_r,

around the release state (q_r, v_r) at tau = 0, where (c_r, R_r, v_c, omega) are the rigid release
state of the dart, and sigma(tau) is a scalar "arc" profile with sigma(0) = 0, sigma'(0) = 1:

* `ballistic` (sigma = tau, g_on = 1): the gripper moves exactly as the free dart would -- its COM on
  the gravity parabola, its orientation turning at the release angular velocity. While the WSG opens
  there is then no relative motion between pads and dart, so the loss of grip can happen at any
  instant of this segment and the dart leaves with the same flight (timing-tolerant release), and
  the pads move straight away from the barrel instead of sweeping into it.
* `line` (sigma' = 1 + tau/T_up before release, 1 - tau/T_down after, g_on = 0): the seed paper's
  first method, a straight task-space line with constant acceleration up to the release speed and
  constant deceleration after it.

The orientation task leaves the roll about the dart axis free (5 rows). The joint velocity field is
closed-loop differential IK with the weighted minimum-norm pseudo-inverse
J^+ = W^-1 J^T (J W^-1 J^T)^-1 (W = diag(chain.effort_weight): joint motion costed in fractions of
each joint's torque limit) plus the release velocity's null-space part, scaled by sigma':

    qd = f(q, tau) = J^+(q) [c'(tau) + K e_p(q, tau); omega sigma'(tau) + K e_R(q, tau)]
                     + sigma'(tau) (I - J^+ J)(q) v_r,

so f(q_r, 0) = v_r exactly. q is integrated by RK4 on a node grid; qdd at the nodes is the total
derivative df/dtau = (df/dq) qd + df/dtau (one jvp), and `hermite` interpolates (q, qd, qdd) between
nodes with quintics, so every path is a pure, differentiable JAX function of (q_r, v_r, durations).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from mjxdart.physics import flight, kinematics

CLIK_GAIN = 50.0  # 1/s, pose-error feedback of the differential IK (integration drift only)
DAMPING = 1e-8  # Tikhonov term of J J^T (m^2), keeps J^+ finite at singular poses


def _skew(w):
    return jnp.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]], dtype=w.dtype)


def _expm_so3(w):
    """exp([w]) for a rotation vector w (3,), safe at w = 0."""
    th2 = jnp.dot(w, w)
    th = jnp.sqrt(th2 + 1e-30)
    small = th2 < 1e-12
    a = jnp.where(small, 1.0 - th2 / 6.0, jnp.sin(th) / th)
    b = jnp.where(small, 0.5 - th2 / 24.0, (1.0 - jnp.cos(th)) / (th2 + 1e-30))
    K = _skew(w)
    return jnp.eye(3, dtype=w.dtype) + a * K + b * (K @ K)


def _rot_error(R_des, R):
    """Small rotation vector taking R to R_des (world frame), rad."""
    E = R_des @ R.T
    return 0.5 * jnp.array([E[2, 1] - E[1, 2], E[0, 2] - E[2, 0], E[1, 0] - E[0, 1]])


def release_frame(chain: kinematics.ArmChain, q_r: jax.Array, v_r: jax.Array):
    """(c_r (3,), R_r (3,3), v_c (3,), omega (3,)): the dart point's pose and rigid twist at release."""
    pose = kinematics.forward(chain, q_r)
    J_p, J_r = kinematics.point_jacobian(pose, pose.dart_pos)
    return pose.dart_pos, pose.dart_rot, J_p @ v_r, J_r @ v_r


def velocity_field(chain, q_r, v_r, arc, gravity_on: float):
    """f(q, tau) -> qd (7,): see the module docstring. `arc(tau) -> (sigma, sigma')`."""
    c_r, R_r, v_c, omega = release_frame(chain, q_r, v_r)
    g = jnp.asarray(flight.GRAVITY, q_r.dtype) * gravity_on
    w_inv = 1.0 / jnp.asarray(chain.effort_weight, q_r.dtype)

    def f(q, tau):
        s, ds = arc(tau)
        c_des = c_r + v_c * s + 0.5 * g * tau**2
        R_des = _expm_so3(omega * s) @ R_r
        pose = kinematics.forward(chain, q)
        J_p, J_r = kinematics.point_jacobian(pose, pose.dart_pos)
        # Roll about the dart's own axis is left free (5 task rows): the barrel is round, so turning the
        # pads around it changes nothing, and freeing it spares the wrist (J7) most of the work.
        E = pose.dart_rot[:, :2].T  # (2, 3): the dart's x, y axes
        J = jnp.concatenate([J_p, E @ J_r])
        w_task = omega * ds + CLIK_GAIN * _rot_error(R_des, pose.dart_rot)
        twist = jnp.concatenate([v_c * ds + g * tau + CLIK_GAIN * (c_des - pose.dart_pos), E @ w_task])
        JWJt = (J * w_inv) @ J.T + DAMPING * jnp.eye(5, dtype=q.dtype)
        y = jnp.linalg.solve(JWJt, twist - ds * (J @ v_r))
        return ds * v_r + w_inv * (J.T @ y)

    return f


def release_acceleration(chain: kinematics.ArmChain, q_r: jax.Array, v_r: jax.Array) -> jax.Array:
    """(7,) rad/s^2: the joint accelerations of the ballistic coast at its release state,
    J^+ (g - Jdot v) with the weighted pseudo-inverse and the free roll (one jvp of the field)."""
    f = velocity_field(chain, q_r, v_r, lambda tau: (tau, jnp.ones_like(tau)), 1.0)
    tau0 = jnp.zeros((), q_r.dtype)
    return jax.jvp(f, (q_r, tau0), (v_r, jnp.ones_like(tau0)))[1]


RK4_NODES = np.array([0.0, 0.5, 0.5, 1.0])  # classic RK4: stage offsets (fractions of the step)
RK4_WEIGHTS = np.array([1.0, 2.0, 2.0, 1.0])  # and weights (over 6)


def _rk4_step(f, q, tau, h):
    """One classic RK4 step of qd = f(q, tau) from (q, tau) by h. The four stages are one loop over
    their coefficients, so f is traced and compiled once instead of four times (f is a whole forward
    kinematics, Jacobian and 5x5 solve: the ballistic plan's compile was mostly its copies). Same
    arithmetic and summation order as q + h / 6 (k1 + 2 k2 + 2 k3 + k4)."""

    def stage(carry, c):
        k_prev, acc = carry
        a, w = c[0], c[1]
        k = f(q + (a * h) * k_prev, tau + a * h)
        return (k, acc + w * k), None

    zero = jnp.zeros_like(q)
    coeffs = jnp.asarray(np.stack([RK4_NODES, RK4_WEIGHTS], axis=1), q.dtype)
    (_, acc), _ = jax.lax.scan(stage, (zero, zero), coeffs)
    return q + h / 6.0 * acc


def integrate_pieces(f, q_r: jax.Array, pieces, nodes: int):
    """RK4 of qd = f(q, tau) over consecutive pieces, `nodes` steps each, all in one scan.

    pieces: ((tau_start, tau_end, restart), ...) with traced or float ends; a piece with restart True
    starts again from (q_r, tau_start), else from where the previous piece ended. Returns, per piece,
    (tau (nodes+1,), q (nodes+1, 7)) with tau[0] = tau_start and q[0] its start state."""
    dt = q_r.dtype
    steps = jnp.arange(nodes, dtype=dt)
    taus, hs, restarts = [], [], []
    for t0, t1, restart in pieces:
        t0, t1 = jnp.asarray(t0, dt), jnp.asarray(t1, dt)
        h = (t1 - t0) / nodes
        taus.append(t0 + steps * h)
        hs.append(jnp.broadcast_to(h, (nodes,)))
        restarts.append(jnp.zeros(nodes, bool).at[0].set(restart))

    def step(q, x):
        tau, h, restart = x
        q = jnp.where(restart, q_r, q)
        q1 = _rk4_step(f, q, tau, h)
        return q1, (q, q1)

    _, (starts, ends) = jax.lax.scan(step, q_r, (jnp.concatenate(taus), jnp.concatenate(hs), jnp.concatenate(restarts)))
    out = []
    for j, (t0, t1, _) in enumerate(pieces):
        t0, t1 = jnp.asarray(t0, dt), jnp.asarray(t1, dt)
        h = (t1 - t0) / nodes
        sl = slice(j * nodes, (j + 1) * nodes)
        out.append((t0 + jnp.arange(nodes + 1, dtype=dt) * h, jnp.concatenate([starts[sl][:1], ends[sl]])))
    return out


def node_derivatives(f, q: jax.Array, tau: jax.Array):
    """(qd, qdd) each (M, 7) at nodes (q (M, 7), tau (M,)): qd = f and its total derivative along the
    flow (one jvp of f per node, all nodes in one vmap)."""

    def derivs(qi, ti):
        return jax.jvp(f, (qi, ti), (f(qi, ti), jnp.ones_like(ti)))

    return jax.vmap(derivs)(q, tau)


def two_sided(f, q_r, tau_before, tau_after, nodes: int, tau_breaks=()):
    """Nodes from -tau_before to +tau_after (increasing tau), `nodes` RK4 steps per piece:
    (tau (M,), q, qd, qdd (M, 7)).

    `tau_breaks` (increasing, in (0, tau_after)) split the forward side into pieces, so that a kink of
    the arc profile (an acceleration step) falls on a node, where the Hermite interpolation keeps it.
    Both sides and every piece are one scan, the derivatives one vmap (integrate_pieces,
    node_derivatives): f is compiled twice (once in the RK4 loop, once in the jvp) whatever the pieces.
    """
    ends = (*tau_breaks, tau_after)
    pieces = [(0.0, -tau_before, True)] + [(t0, t1, j == 0) for j, (t0, t1) in enumerate(zip((0.0, *ends[:-1]), ends, strict=True))]
    runs = integrate_pieces(f, q_r, pieces, nodes)
    (tb, qb), fwd = runs[0], runs[1:]
    tau = jnp.concatenate([tb[::-1]] + [t[1:] for t, _ in fwd])
    q = jnp.concatenate([qb[::-1]] + [x[1:] for _, x in fwd])
    qd, qdd = node_derivatives(f, q, tau)
    return tau, q, qd, qdd


def quintic(p0, v0, a0, p1, v1, a1, T, s):
    """Quintic through (p0, v0, a0) at s = 0 and (p1, v1, a1) at s = T, evaluated at s: (p, v, a)."""
    d = p1 - p0
    c3 = (20 * d - (8 * v1 + 12 * v0) * T - (3 * a0 - a1) * T**2) / (2 * T**3)
    c4 = (-30 * d + (14 * v1 + 16 * v0) * T + (3 * a0 - 2 * a1) * T**2) / (2 * T**4)
    c5 = (12 * d - 6 * (v1 + v0) * T + (a1 - a0) * T**2) / (2 * T**5)
    p = p0 + v0 * s + 0.5 * a0 * s**2 + c3 * s**3 + c4 * s**4 + c5 * s**5
    v = v0 + a0 * s + 3 * c3 * s**2 + 4 * c4 * s**3 + 5 * c5 * s**4
    a = a0 + 6 * c3 * s + 12 * c4 * s**2 + 20 * c5 * s**3
    return p, v, a


def hermite(tau_nodes, q, qd, qdd, tau):
    """Quintic Hermite interpolation of node data (increasing tau_nodes) at query times tau (N,):
    (q, qd, qdd) each (N, 7). Queries outside the node range are clamped to it."""
    n = tau_nodes.shape[0] - 1
    x = jnp.clip(tau, tau_nodes[0], tau_nodes[-1])
    i = jnp.clip(jnp.searchsorted(tau_nodes, x, side="right") - 1, 0, n - 1)
    h = (tau_nodes[i + 1] - tau_nodes[i])[:, None]
    s = (x - tau_nodes[i])[:, None]
    return quintic(q[i], qd[i], qdd[i], q[i + 1], qd[i + 1], qdd[i + 1], h, s)
