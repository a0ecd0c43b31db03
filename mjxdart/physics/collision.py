"""Batched self-collision and finger-dart clearance checks for throw plans (kinematic, in JAX).

The planning variant of the scene (`scene.load_planning_model`) carries one collision geom per arm
link and one for the WSG body (group 3). Here every one of them is bounded by a capsule -- capsules
as they are; a cylinder of radius r and half-height h by the capsule (r, h) (conservative by r at the
flat ends); a box by the capsule along its longest axis whose radius is the half-diagonal of the
other two -- so a clearance is one segment-segment distance minus two radii, cheap and exactly
batched. Poses come from `mjx.kinematics` of the planning model.

* `self_clearance(checker, q)` (..., 7) -> (...,) m: smallest surface distance over the capsule
  pairs that are not neighbours in the chain (links two or fewer joints apart always overlap at
  their joint), and of every capsule above the floor. Negative = collision.
* `dart_clearance(checker, q, fingers, dart_pos, dart_rot)` -> (...,) m: smallest distance of the
  four finger pads (spheres) to the dart barrel (capsule) at a given dart pose, e.g. the ideal free
  flight after release.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from mjxdart.physics import scene as scene_mod

NEIGHBOUR_JOINTS = 2  # capsule pairs whose bodies are this many joints apart or fewer are skipped
BARREL = "dart_barrel"


@dataclasses.dataclass(frozen=True)
class Checker:
    """Static capsule data of the planning model (host numpy; closed over by jitted code).

    Attributes:
      model: mjx.Model of the planning scene.
      geom, body: (G,) capsule geom ids and their bodies.
      half: (G,) half-lengths, m (along the geom's local axis `axis`).
      axis: (G,) local axis index 0/1/2 of each capsule segment.
      radius: (G,) m.
      pairs: (P, 2) indices into the capsule list that are checked against each other.
      above_floor: (G,) bool, capsules checked against the floor (all but the base and link 1).
      pad_geoms: (4,) pad sphere geom ids; pad_radius: (4,) m.
      barrel_half, barrel_radius: dart barrel capsule, m (segment along the dart's z).
      barrel_offset: (3,) barrel centre in the dart body frame, m.
      arm_qpos, finger_qpos: qpos addresses.
    """

    model: object
    geom: np.ndarray
    body: np.ndarray
    half: np.ndarray
    axis: np.ndarray
    radius: np.ndarray
    pairs: np.ndarray
    above_floor: np.ndarray
    pad_geoms: np.ndarray
    pad_radius: np.ndarray
    barrel_half: float
    barrel_radius: float
    barrel_offset: np.ndarray
    arm_qpos: np.ndarray
    finger_qpos: np.ndarray
    qpos0: np.ndarray


def _chain_depth(m: mujoco.MjModel, b: int) -> int:
    depth = 0
    while b != 0:
        depth += int(m.body_jntnum[b] > 0)
        b = m.body_parentid[b]
    return depth


def _ancestors(m, b):
    out = []
    while b != 0:
        out.append(b)
        b = m.body_parentid[b]
    return out


def build_checker(scene: scene_mod.Scene) -> Checker:
    m = scene_mod.load_planning_model(str(scene.path))
    ix = scene.index
    geoms = np.nonzero(m.geom_group == 3)[0]
    half, axis, radius = [], [], []
    for g in geoms:
        t, s = int(m.geom_type[g]), m.geom_size[g]
        if t in (int(mujoco.mjtGeom.mjGEOM_CAPSULE), int(mujoco.mjtGeom.mjGEOM_CYLINDER)):
            half.append(s[1]), axis.append(2), radius.append(s[0])
        elif t == int(mujoco.mjtGeom.mjGEOM_BOX):
            k = int(np.argmax(s))
            others = np.delete(s, k)
            half.append(s[k]), axis.append(k), radius.append(float(np.linalg.norm(others)))
        else:
            raise ValueError(f"collision geom {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g)}: unsupported type")
    body = m.geom_bodyid[geoms]
    depth = np.array([_chain_depth(m, b) for b in body])
    pairs = []
    for i in range(len(geoms)):
        for j in range(i + 1, len(geoms)):
            same_chain = body[i] in _ancestors(m, body[j]) or body[j] in _ancestors(m, body[i])
            if same_chain and abs(depth[i] - depth[j]) <= NEIGHBOUR_JOINTS:
                continue
            pairs.append((i, j))
    barrel = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, BARREL)
    qpos0 = np.asarray(m.qpos0, float).copy()
    qpos0[ix.finger_qpos] = ix.finger_contact_q
    # MJX is used for kinematics only (the distances are computed here): no contacts in its copy, which
    # MJX would refuse anyway (no cylinder-box collision function).
    m.geom_contype[:] = 0
    m.geom_conaffinity[:] = 0
    return Checker(
        model=scene_mod.put_model(m),
        geom=geoms,
        body=body,
        half=np.asarray(half, float),
        axis=np.asarray(axis, int),
        radius=np.asarray(radius, float),
        pairs=np.asarray(pairs, int),
        above_floor=depth >= 2,
        pad_geoms=np.asarray(ix.pad_geoms),
        pad_radius=np.asarray(m.geom_size[ix.pad_geoms, 0], float),
        barrel_half=float(m.geom_size[barrel, 1]),
        barrel_radius=float(m.geom_size[barrel, 0]),
        barrel_offset=np.asarray(m.geom_pos[barrel], float),
        arm_qpos=np.asarray(ix.arm_qpos),
        finger_qpos=np.asarray(ix.finger_qpos),
        qpos0=qpos0,
    )


def segment_distance(p0, p1, q0, q1):
    """Distance between segments [p0, p1] and [q0, q1] (3,) each (clamped closed form, safe when
    degenerate or parallel)."""
    d1, d2, r = p1 - p0, q1 - q0, p0 - q0
    a, e, f = jnp.dot(d1, d1), jnp.dot(d2, d2), jnp.dot(d2, r)
    c, b = jnp.dot(d1, r), jnp.dot(d1, d2)
    eps = 1e-12
    denom = a * e - b * b
    s = jnp.where(denom > eps * (a * e + eps), jnp.clip((b * f - c * e) / (denom + eps * eps), 0.0, 1.0), 0.0)
    t = (b * s + f) / (e + eps)
    # clamp t, then recompute s for the clamped t
    t_c = jnp.clip(t, 0.0, 1.0)
    s = jnp.where(t < 0.0, jnp.clip(-c / (a + eps), 0.0, 1.0), jnp.where(t > 1.0, jnp.clip((b - c) / (a + eps), 0.0, 1.0), s))
    cp = p0 + d1 * s
    cq = q0 + d2 * t_c
    return jnp.linalg.norm(cp - cq)


def _poses(checker: Checker, q: jax.Array, fingers: jax.Array | None = None):
    qpos = jnp.asarray(checker.qpos0, q.dtype).at[checker.arm_qpos].set(q)
    if fingers is not None:
        qpos = qpos.at[checker.finger_qpos].set(fingers)
    d = mjx.make_data(checker.model).replace(qpos=qpos.astype(jnp.float32) if q.dtype == jnp.float32 else qpos)
    return mjx.kinematics(checker.model, d)


def _segments(checker: Checker, d):
    pos = d.geom_xpos[checker.geom]
    mat = d.geom_xmat[checker.geom]
    ax = jnp.take_along_axis(mat, jnp.asarray(checker.axis)[:, None, None].repeat(3, 1), axis=2)[:, :, 0]
    h = jnp.asarray(checker.half, pos.dtype)[:, None]
    return pos - h * ax, pos + h * ax


def self_clearance(checker: Checker, q: jax.Array) -> jax.Array:
    """Smallest surface distance (m) between non-neighbour capsules and of all capsules above the floor,
    for joint angles q (..., 7). Negative: collision."""

    def one(qi):
        d = _poses(checker, qi)
        a, b = _segments(checker, d)
        i, j = checker.pairs[:, 0], checker.pairs[:, 1]
        dist = jax.vmap(segment_distance)(a[i], b[i], a[j], b[j])
        rad = jnp.asarray(checker.radius, dist.dtype)
        pair = jnp.min(dist - rad[i] - rad[j])
        floor = jnp.min(jnp.where(jnp.asarray(checker.above_floor), jnp.minimum(a[:, 2], b[:, 2]) - rad, jnp.inf))
        return jnp.minimum(pair, floor)

    flat = q.reshape(-1, 7)
    return jax.vmap(one)(flat).reshape(q.shape[:-1])


def dart_clearance(checker: Checker, q, fingers, dart_pos, dart_rot) -> jax.Array:
    """Smallest distance (m) from the four pads to the dart barrel at the given dart pose.

    Args: q (..., 7) rad; fingers (..., 2) finger joint positions, m; dart_pos (..., 3) COM, m;
    dart_rot (..., 3, 3). Returns (...,).
    """

    def one(qi, fi, pi, Ri):
        d = _poses(checker, qi, fi)
        pads = d.geom_xpos[checker.pad_geoms]
        centre = pi + Ri @ jnp.asarray(checker.barrel_offset, pi.dtype)
        a = centre - checker.barrel_half * Ri[:, 2]
        b = centre + checker.barrel_half * Ri[:, 2]
        dist = jax.vmap(lambda p: segment_distance(p, p, a, b))(pads)
        return jnp.min(dist - jnp.asarray(checker.pad_radius, dist.dtype) - checker.barrel_radius)

    batch = q.shape[:-1]
    out = jax.vmap(one)(q.reshape(-1, 7), fingers.reshape(-1, 2), dart_pos.reshape(-1, 3), dart_rot.reshape(-1, 3, 3))
    return out.reshape(batch)
