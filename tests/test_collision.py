"""Capsule clearances against C MuJoCo's mj_geomDistance, and the planning checks on known poses."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mjxdart.physics import collision
from mjxdart.physics import scene as scene_mod


@pytest.fixture(scope="module")
def checker(scene):
    return collision.build_checker(scene)


def _two_capsules():
    xml = """<mujoco><worldbody>
      <body mocap="true" name="a"><geom name="a" type="capsule" size="0.03 0.1"/></body>
      <body mocap="true" name="b"><geom name="b" type="capsule" size="0.02 0.15"/></body>
    </worldbody></mujoco>"""
    return mujoco.MjModel.from_xml_string(xml)


def test_segment_distance_matches_mj_geom_distance():
    m = _two_capsules()
    d = mujoco.MjData(m)
    rng = np.random.default_rng(0)
    for _ in range(40):
        pa, pb = rng.uniform(-0.3, 0.3, 3), rng.uniform(-0.3, 0.3, 3)
        qa, qb = (q / np.linalg.norm(q) for q in rng.normal(size=(2, 4)))
        if rng.uniform() < 0.2:  # parallel axes, the degenerate case
            qb = qa
        d.mocap_pos[:] = [pa, pb]
        d.mocap_quat[:] = [qa, qb]
        mujoco.mj_kinematics(m, d)
        ref = mujoco.mj_geomDistance(m, d, 0, 1, 1.0, None)
        ends = []
        for g, h in ((0, 0.1), (1, 0.15)):
            ax = d.geom_xmat[g].reshape(3, 3)[:, 2]
            ends.append((d.geom_xpos[g] - h * ax, d.geom_xpos[g] + h * ax))
        with jax.enable_x64(True):
            dist = float(collision.segment_distance(*map(jnp.asarray, (*ends[0], *ends[1])))) - 0.05
        if ref < 1.0:  # mj_geomDistance caps at distmax
            assert dist == pytest.approx(ref, abs=1e-6)


def test_reference_pose_is_free_and_a_folded_pose_collides(checker):
    free = float(collision.self_clearance(checker, jnp.asarray(scene_mod.REFERENCE_ARM_Q, jnp.float32)))
    assert free > 0.0
    folded = jnp.array([0.0, 1.9, 0.0, -2.0, 0.0, -2.0, 0.0], jnp.float32)  # gripper folded back into link 3/4
    assert float(collision.self_clearance(checker, folded)) < 0.0


def test_batched_equals_single(checker):
    rng = np.random.default_rng(1)
    q = jnp.asarray(rng.uniform(-1.5, 1.5, (6, 7)), jnp.float32)
    batch = np.asarray(collision.self_clearance(checker, q))
    single = np.array([float(collision.self_clearance(checker, q[i])) for i in range(6)])
    np.testing.assert_allclose(batch, single, atol=1e-6)


def test_held_dart_touches_the_pads(scene, checker):
    """In the settled grasp the pads touch the barrel: clearance ~0 (the squeeze is microns)."""
    from mjxdart.physics import kinematics

    chain = kinematics.chain_from_scene(scene)
    q = jnp.asarray(scene_mod.REFERENCE_ARM_Q, jnp.float32)
    pose = kinematics.forward(chain, q)
    fingers = jnp.asarray(scene.index.finger_contact_q, jnp.float32)
    c = float(collision.dart_clearance(checker, q, fingers, pose.dart_pos, pose.dart_rot))
    assert abs(c) < 2e-4
    opened = fingers + jnp.array([-0.01, 0.01], jnp.float32)  # 10 mm per finger
    assert float(collision.dart_clearance(checker, q, opened, pose.dart_pos, pose.dart_rot)) > 8e-3
