"""Forward kinematics, Jacobians and inverse dynamics of the arm in plain JAX, built once from the model.

The release NLP and the trajectory planner evaluate kinematics millions of times; a 7-link product of
transforms is far cheaper than `mjx.kinematics` of the whole scene and is exactly the same chain: the
link offsets, joint axes, the tool site and the held dart's COM frame are read from
`scene.arm_model` (the welded-dart model), and tests compare against `mujoco.mj_kinematics`.
`inverse_dynamics` is recursive Newton-Euler over the same chain with each link's lumped inertia
(gripper, fingers at the grasp and the held dart on link 7), the rotor armature and the joint
damping: MuJoCo's `mj_inverse` of the welded-dart model for the arm rows (tests compare against it),
at a fraction of `mjx.inverse`'s cost (every throw's command series is one evaluation per step).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from mjxdart.physics.scene import ARM_JOINTS, Scene


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ArmChain:
    """Kinematic chain of the 7 arm joints (all host numpy arrays; static data).

    Attributes:
      link_pos: (7, 3) joint-body origin in the parent body frame, m.
      link_rot: (7, 3, 3) joint-body orientation in the parent body frame.
      axis: (7, 3) joint axis in its body frame.
      base_pos: (3,) link 0 origin in the world, m; base_rot: (3, 3).
      tool_pos, tool_rot: tool site pose in the link 7 frame (m; 3x3). The tool frame is the gripper
        body frame: x finger travel, y approach (= dart axis), z = x cross y.
      dart_pos, dart_rot: held dart's COM frame in the link 7 frame (m; 3x3); dart z = its axis.
      flange_pos: (3,) flange site in the link 7 frame, m.
      effort_weight: (7,) (M_ii / tau_max_i)^2 at scene.REFERENCE_ARM_Q, normalised to mean 1: the
        cost of a unit joint acceleration in squared fractions of that joint's torque limit (M with
        the armature). Differential IK (mjxdart.planning.task_space) minimises joint motion in this metric, so
        it spares the wrist, whose 40 N m servo carries a 1.16 kg m^2 reflected rotor.
      inertia_diag: (7,) kg m^2, M_ii at scene.REFERENCE_ARM_Q (with the armature) plus
        scene.index.arm_implicit_inertia (the integrator's implicit servo damping, which the clamped
        explicit servo force also drives): the release NLP's ramp-room rows divide torque by it.
      link_mass: (7,) kg, link_com: (7, 3) m in the link frame, link_inertia: (7, 3, 3) kg m^2 about
        that COM in the link frame: each body lumped onto its nearest arm-joint ancestor (fingers at
        the grasp, scene.index.finger_contact_q; the welded dart on link 7).
      armature: (7,) kg m^2 rotor inertia, damping: (7,) N m s/rad joint damping, gravity: (3,) m/s^2.
      torque_limit: (7,) N m, the servos' force range (the `unloaded` coast's torque metric).
    """

    link_pos: np.ndarray
    link_rot: np.ndarray
    axis: np.ndarray
    base_pos: np.ndarray
    base_rot: np.ndarray
    tool_pos: np.ndarray
    tool_rot: np.ndarray
    dart_pos: np.ndarray
    dart_rot: np.ndarray
    flange_pos: np.ndarray
    effort_weight: np.ndarray = dataclasses.field(default_factory=lambda: np.ones(7))
    link_mass: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(7))
    link_com: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((7, 3)))
    inertia_diag: np.ndarray = dataclasses.field(default_factory=lambda: np.ones(7))
    link_inertia: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((7, 3, 3)))
    armature: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(7))
    damping: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(7))
    gravity: np.ndarray = dataclasses.field(default_factory=lambda: np.array([0.0, 0.0, -9.81]))
    torque_limit: np.ndarray = dataclasses.field(default_factory=lambda: np.full(7, np.inf))


def chain_from_scene(scene: Scene) -> ArmChain:
    """Reads the chain from scene.arm_model (one source of truth: the MJCF)."""
    m = scene.arm_model
    bodies = [m.jnt_bodyid[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, j)] for j in ARM_JOINTS]
    rot = lambda q: _np_quat2mat(m.body_quat[q])  # noqa: E731
    for j in ARM_JOINTS:
        jid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, j)
        if np.any(m.jnt_pos[jid] != 0):
            raise ValueError(f"joint {j} is offset from its body origin; ArmChain assumes it is not")
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    b7 = bodies[-1]
    R7, p7 = d.xmat[b7].reshape(3, 3), d.xpos[b7]
    rel = lambda p, R: (R7.T @ (p - p7), R7.T @ R)  # noqa: E731
    tool_pos, _ = rel(d.site_xpos[scene.arm_tool_site], d.site_xmat[scene.arm_tool_site].reshape(3, 3))
    grip = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "wsg_body")
    _, tool_rot = rel(d.xpos[grip], d.xmat[grip].reshape(3, 3))
    dart_pos, dart_rot = rel(d.xpos[scene.arm_dart_body], d.xmat[scene.arm_dart_body].reshape(3, 3))
    from mjxdart.physics.scene import REFERENCE_ARM_Q

    dq = mujoco.MjData(m)
    dq.qpos[:7] = REFERENCE_ARM_Q
    mujoco.mj_forward(m, dq)
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, dq, M)
    tau_max = np.asarray(scene.index.arm_torque_limit, float)
    w = (np.diag(M)[:7] / tau_max) ** 2
    mass, com, inertia = _lumped_links(m, bodies, scene.index.finger_contact_q)
    flange = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "flange")
    base = m.body_parentid[bodies[0]]
    return ArmChain(
        link_pos=np.array([m.body_pos[b] for b in bodies]),
        link_rot=np.array([rot(b) for b in bodies]),
        axis=np.array([m.jnt_axis[m.body_jntadr[b]] for b in bodies]),
        base_pos=d.xpos[base].copy(),
        base_rot=d.xmat[base].reshape(3, 3).copy(),
        tool_pos=tool_pos,
        tool_rot=tool_rot,
        dart_pos=dart_pos,
        dart_rot=dart_rot,
        flange_pos=m.site_pos[flange].copy(),
        effort_weight=w / np.mean(w),
        link_mass=mass,
        link_com=com,
        inertia_diag=np.diag(M)[:7].copy() + scene.index.arm_implicit_inertia,
        link_inertia=inertia,
        armature=np.array([m.dof_armature[m.jnt_dofadr[m.body_jntadr[b]]] for b in bodies]),
        damping=np.array([m.dof_damping[m.jnt_dofadr[m.body_jntadr[b]]] for b in bodies]),
        gravity=m.opt.gravity.copy(),
        torque_limit=tau_max.copy(),
    )


def _lumped_links(m: mujoco.MjModel, bodies: list, finger_q: np.ndarray):
    """(mass (7,), com (7, 3), inertia (7, 3, 3)) of each arm link with every body below it that no arm
    joint separates from it (fingers at finger_q), in the link frame; inertia about the lumped COM."""
    d = mujoco.MjData(m)
    d.qpos[7:9] = finger_q
    mujoco.mj_kinematics(m, d)
    parts = [[] for _ in bodies]  # (mass, com, inertia about the body COM), link frame
    for b in range(1, m.nbody):
        a = b
        while a and a not in bodies:
            a = m.body_parentid[a]
        if a not in bodies:
            continue  # base and world: carried by the floor
        i = bodies.index(a)
        Ri, pi = d.xmat[a].reshape(3, 3), d.xpos[a]
        Rb = Ri.T @ d.ximat[b].reshape(3, 3)
        parts[i].append((m.body_mass[b], Ri.T @ (d.xipos[b] - pi), Rb @ np.diag(m.body_inertia[b]) @ Rb.T))
    mass, com, inertia = np.zeros(7), np.zeros((7, 3)), np.zeros((7, 3, 3))
    for i, link in enumerate(parts):
        mass[i] = sum(p[0] for p in link)
        com[i] = sum(p[0] * p[1] for p in link) / max(mass[i], 1e-12)
        for mb, cb, Ib in link:  # parallel axis theorem onto the lumped COM
            r = cb - com[i]
            inertia[i] += Ib + mb * (np.dot(r, r) * np.eye(3) - np.outer(r, r))
    return mass, com, inertia


def _np_quat2mat(q: np.ndarray) -> np.ndarray:
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, np.asarray(q, dtype=np.float64))
    return R.reshape(3, 3)


def _axis_angle(axis: jax.Array, angle: jax.Array) -> jax.Array:
    """Rodrigues rotation (3, 3) about a unit axis."""
    K = jnp.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]], dtype=angle.dtype)
    return jnp.eye(3, dtype=angle.dtype) + jnp.sin(angle) * K + (1 - jnp.cos(angle)) * _mm(K, K)


def _mv(A: jax.Array, v: jax.Array) -> jax.Array:
    """A @ v for A (3, 3) and v (3,), written out as multiply-adds (no dot, no reduction).

    inverse_dynamics uses these: under the throw setup's vmap each 3x3 matmul was a batched dot of
    its own; written out, the Newton-Euler passes are elementwise work. The setup ran 177 -> 85 ms
    (2-core CPU, 128 throws) and 96 -> 73 ms on an H100 (32768 throws; the whole throw program
    +1.5 %), docs/history-benchmarks-1ms.md. A jnp.sum(A * v) form was 4x slower on the CPU. `forward` keeps
    its matmuls: written out, the release NLP that runs it took 65 s instead of 46 in the main job on
    the same CPU. Only `_axis_angle`'s K @ K, which both use, is `_mm`: against K @ K it moved the
    NLP's feasible starts by float32 rounding alone (149 vs 163 of 4608, 1.6 +- 1.3 a key)."""
    return A[:, 0] * v[0] + A[:, 1] * v[1] + A[:, 2] * v[2]


def _mm(A: jax.Array, B: jax.Array) -> jax.Array:
    """A @ B for (3, 3) matrices, as _mv."""
    return A[:, 0:1] * B[0] + A[:, 1:2] * B[1] + A[:, 2:3] * B[2]


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ArmPose:
    """Forward kinematics of one configuration (world frame).

    Attributes:
      joint_pos: (7, 3) joint origins, m.  joint_axis: (7, 3) unit joint axes.
      link7_pos: (3,), link7_rot: (3, 3).
      tool_pos: (3,) tool point, m; tool_rot: (3, 3) gripper frame (column 1 = approach = dart axis).
      dart_pos: (3,) held dart COM, m; dart_rot: (3, 3) dart frame (column 2 = dart axis).
      link_com: (7, 3) centre of mass of each lumped link (ArmChain.link_mass), m.
    """

    joint_pos: jax.Array
    joint_axis: jax.Array
    link7_pos: jax.Array
    link7_rot: jax.Array
    tool_pos: jax.Array
    tool_rot: jax.Array
    dart_pos: jax.Array
    dart_rot: jax.Array
    link_com: jax.Array


def _link_unroll() -> int:
    """How many links a scan over the chain unrolls: 1 on a CPU, where XLA's compile time dominates
    (the body compiles once), all 7 on an accelerator, where each loop trip costs kernel launches
    and the unrolled chain fuses (the code those GPU timings in benchmarks/ measured)."""
    return 1 if jax.default_backend() == "cpu" else 7


def forward(chain: ArmChain, q: jax.Array) -> ArmPose:
    """Forward kinematics for joint angles q (7,) rad.

    A scan over the links on a CPU, so its body compiles once rather than seven times (as in
    inverse_dynamics; accelerators unroll it, _link_unroll): the release NLP, whose every row and
    derivative runs it, traced in 9.8 s instead of 22.1 and compiled in 17.9 s instead of 44.3
    (256 starts, 2-core CPU, docs/history-benchmarks-1ms.md)."""
    dt = q.dtype
    links = tuple(jnp.asarray(x, dt) for x in (chain.link_pos, chain.link_rot, chain.axis, chain.link_com))

    def link(carry, x):
        R, p = carry
        link_pos, link_rot, axis, link_com, qi = x
        p = p + R @ link_pos
        R = R @ link_rot
        z = R @ axis
        R = R @ _axis_angle(axis, qi)
        return (R, p), (p, z, p + R @ link_com)

    (R, p), (origins, axes, coms) = jax.lax.scan(
        link, (jnp.asarray(chain.base_rot, dt), jnp.asarray(chain.base_pos, dt)), (*links, q), unroll=_link_unroll()
    )
    return ArmPose(
        joint_pos=origins,
        joint_axis=axes,
        link7_pos=p,
        link7_rot=R,
        tool_pos=p + R @ jnp.asarray(chain.tool_pos, dt),
        tool_rot=R @ jnp.asarray(chain.tool_rot, dt),
        dart_pos=p + R @ jnp.asarray(chain.dart_pos, dt),
        dart_rot=R @ jnp.asarray(chain.dart_rot, dt),
        link_com=coms,
    )


def gravity_torque(chain: ArmChain, q: jax.Array, g: float = 9.81) -> jax.Array:
    """(7,) joint torques, N m, that hold the arm (with gripper and held dart) still against gravity at q:
    tau_i = -axis_i . sum_{k >= i} (c_k - p_i) x (m_k g_vec). Equals MuJoCo's qfrc_bias at rest."""
    dt = q.dtype
    pose = forward(chain, q)
    coms, origins, axes = pose.link_com, pose.joint_pos, pose.joint_axis
    weight = jnp.asarray(chain.link_mass, dt)[:, None] * jnp.array([0.0, 0.0, -g], dt)  # (7, 3) N
    below = jnp.asarray(np.triu(np.ones((7, 7))), dt)  # below[i, k] = 1 for k >= i
    # sum_k (c_k - p_i) x F_k = (sum_k c_k x F_k) - p_i x (sum_k F_k), over k >= i
    moment = below @ jnp.cross(coms, weight) - jnp.cross(origins, below @ weight)
    return -jnp.sum(axes * moment, axis=1)


def inverse_dynamics(chain: ArmChain, q: jax.Array, qd: jax.Array, qdd: jax.Array) -> jax.Array:
    """(7,) joint torques, N m, that give the arm (carrying gripper and held dart, fingers still) the
    joint accelerations qdd (7,) rad/s^2 at q (7,) rad, qd (7,) rad/s: recursive Newton-Euler over the
    lumped links, plus armature * qdd and damping * qd (MuJoCo's qfrc_inverse of the welded-dart
    model, whose constraints are off). World-frame quantities; the base is still and gravity enters
    as the base's upward acceleration.

    Each pass is a scan over the links, so its body compiles once rather than seven times: a 1000-state
    vmap of it compiled in 1 s instead of 5 s on the 2-core CPU (and ran in 6 ms instead of 10), the
    same torques to 1e-13 N m in float64. Every throw's command derivation contains it."""
    dt = q.dtype
    links = tuple(jnp.asarray(x, dt) for x in (chain.link_pos, chain.link_rot, chain.axis, chain.link_com,
                                               chain.link_inertia, chain.link_mass))  # fmt: skip

    def outward(carry, x):  # base to tip: each link's origin, axis, force and moment about its origin
        R, p, w, dw, a = carry  # previous link's frame, origin, angular velocity and acceleration, origin accel
        link_pos, link_rot, axis, link_com, link_inertia, link_mass, qi, qdi, qddi = x
        r = _mv(R, link_pos)  # previous origin -> this origin
        a = a + jnp.cross(dw, r) + jnp.cross(w, jnp.cross(w, r))
        p = p + r
        R = _mm(R, link_rot)
        z = _mv(R, axis)
        R = _mm(R, _axis_angle(axis, qi))
        dw = dw + z * qddi + jnp.cross(w, z * qdi)
        w = w + z * qdi
        c = _mv(R, link_com)  # origin -> COM
        a_c = a + jnp.cross(dw, c) + jnp.cross(w, jnp.cross(w, c))
        Iw, Idw = (_mv(R, _mv(link_inertia, _mv(R.T, v))) for v in (w, dw))  # world inertia R I R^T times w, dw
        F = link_mass * a_c
        return (R, p, w, dw, a), (p, z, F, Idw + jnp.cross(w, Iw) + jnp.cross(c, F))

    zero = jnp.zeros(3, dt)
    start = (jnp.asarray(chain.base_rot, dt), jnp.asarray(chain.base_pos, dt), zero, zero, -jnp.asarray(chain.gravity, dt))
    _, (origins, axes, forces, moments) = jax.lax.scan(outward, start, (*links, q, qd, qdd), unroll=_link_unroll())

    def inward(carry, x):  # tip to base: the force and moment the link carries, its joint torque
        f, n, p_child = carry
        p, z, F, M = x
        n = n + jnp.cross(p_child - p, f)  # the child's force, moved to this origin (zero at the tip)
        f = f + F
        n = n + M
        return (f, n, p), n[0] * z[0] + n[1] * z[1] + n[2] * z[2]

    _, tau = jax.lax.scan(
        inward, (zero, zero, origins[-1]), (origins, axes, forces, moments), reverse=True, unroll=_link_unroll()
    )
    return tau + jnp.asarray(chain.armature, dt) * qdd + jnp.asarray(chain.damping, dt) * qd


def point_jacobian(pose: ArmPose, point: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(J_p (3, 7), J_r (3, 7)): linear velocity of a world point fixed to link 7, and angular velocity."""
    J_r = pose.joint_axis.T
    J_p = jnp.cross(pose.joint_axis, point[None, :] - pose.joint_pos).T
    return J_p, J_r


def tool_velocity(chain: ArmChain, q: jax.Array, v: jax.Array) -> tuple[jax.Array, jax.Array, ArmPose]:
    """(linear (3,) m/s of the tool point, angular (3,) rad/s, pose) for joint velocities v (7,)."""
    pose = forward(chain, q)
    J_p, J_r = point_jacobian(pose, pose.tool_pos)
    return J_p @ v, J_r @ v, pose


def dart_release_state(chain: ArmChain, q: jax.Array, v: jax.Array):
    """The held dart's free-flight state (mjxdart.physics.flight.DartState) if released rigidly at (q, v)."""
    from mjxdart.physics.flight import DartState, mat_to_quat

    pose = forward(chain, q)
    J_p, J_r = point_jacobian(pose, pose.dart_pos)
    omega_world = J_r @ v
    return DartState(
        pos=pose.dart_pos,
        quat=mat_to_quat(pose.dart_rot),
        vel=J_p @ v,
        omega=pose.dart_rot.T @ omega_world,
    )
