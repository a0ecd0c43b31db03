"""The pad load of a release, and what it costs the arm to take it off.

While the WSG 50 opens (each finger at 2.5 m/s^2 at most), the pads hold the dart until they let go.
If the gripper then accelerates the dart point differently from a free dart (b = a - g != 0), the
pads must push it: it follows a retreating pad or bounces between them as they part, and that
contact sequence is what the physics step does not resolve (mjxdart.reference.convergence). A release with
b = 0 while they open leaves on the same flight whenever they part.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from mjxdart.physics import kinematics


def pad_load(chain: kinematics.ArmChain, q: jax.Array, v: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(b (3,) m/s^2, alpha (3,) rad/s^2): the held dart's acceleration relative to a free dart, a - g,
    and the gripper's angular acceleration, on a constant joint-velocity coast through (q, v): what
    the pads must carry while they open (zero: the dart leaves on its own, whenever they part)."""

    def twist(qq):
        pose = kinematics.forward(chain, qq)
        J_p, J_r = kinematics.point_jacobian(pose, pose.dart_pos)
        return jnp.concatenate([J_p @ v, J_r @ v])

    acc = jax.jvp(twist, (q,), (v,))[1]
    return acc[:3] - jnp.asarray(chain.gravity, q.dtype), acc[3:]


def unloading_torque(chain: kinematics.ArmChain, q: jax.Array, v: jax.Array, tau_max: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(tau (7,) N m, qdd (7,) rad/s^2): the joint accelerations that make the held dart's point move as
    a free dart would at the release state (q, v) (J_p qdd = g - Jdot_p v: pad_load's b = 0; the
    gripper's orientation left free), chosen to minimise |tau / tau_max|^2, and the torques they take
    (kinematics.inverse_dynamics). Its |tau| / tau_max is what an unloaded release costs the arm at the
    release instant: above 1 no servo can hold the pads unloaded there."""
    pose = kinematics.forward(chain, q)
    J_p, _ = kinematics.point_jacobian(pose, pose.dart_pos)
    b, _ = pad_load(chain, q, v)
    h = kinematics.inverse_dynamics(chain, q, v, jnp.zeros_like(v))
    M = jax.vmap(lambda e: kinematics.inverse_dynamics(chain, q, v, e) - h)(jnp.eye(7, dtype=q.dtype)).T
    D = 1.0 / jnp.asarray(tau_max, q.dtype)
    DM = D[:, None] * M
    H, f = DM.T @ DM, DM.T @ (D * h)
    K = jnp.block([[H, J_p.T], [J_p, jnp.zeros((3, 3), q.dtype)]])
    qdd = jnp.linalg.solve(K, jnp.concatenate([-f, -b]))[:7]
    return M @ qdd + h, qdd


def coast_nodes(chain: kinematics.ArmChain, q_r: jax.Array, v_r: jax.Array, half: jax.Array, tau_max, nodes: int):
    """(tau (2 nodes + 1,), q, qd, qdd (2 nodes + 1, 7)): the unloaded coast through the release state
    (q_r, v_r) at tau = 0, over tau in [-half, half] s: the joint motion whose accelerations are
    unloading_torque's at every instant (the dart point on the free dart's parabola, the pads carrying
    nothing), integrated by RK4 in (q, qd) with `nodes` steps each way from the release."""
    tau_max = jnp.asarray(tau_max, q_r.dtype)

    def deriv(y):
        q, v = y
        return v, unloading_torque(chain, q, v, tau_max)[1]

    def rk4(y, h):
        k1 = deriv(y)
        k2 = deriv(jax.tree.map(lambda a, b: a + 0.5 * h * b, y, k1))
        k3 = deriv(jax.tree.map(lambda a, b: a + 0.5 * h * b, y, k2))
        k4 = deriv(jax.tree.map(lambda a, b: a + h * b, y, k3))
        return jax.tree.map(lambda a, b1, b2, b3, b4: a + h / 6.0 * (b1 + 2 * b2 + 2 * b3 + b4), y, k1, k2, k3, k4)

    def side(h):
        def step(y, _):
            y1 = rk4(y, h)
            return y1, y1

        _, (q, v) = jax.lax.scan(step, (q_r, v_r), None, length=nodes)
        return q, v

    h = jnp.asarray(half, q_r.dtype) / nodes
    (qf, vf), (qb, vb) = side(h), side(-h)
    q = jnp.concatenate([qb[::-1], q_r[None], qf])
    v = jnp.concatenate([vb[::-1], v_r[None], vf])
    tau = jnp.arange(-nodes, nodes + 1, dtype=q_r.dtype) * h
    a = jax.vmap(lambda qq, vv: deriv((qq, vv))[1])(q, v)
    return tau, q, v, a
