"""JAX kinematics against C MuJoCo on the welded-dart arm model, and Jacobians against finite differences."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mjxdart.physics import kinematics


@pytest.mark.parametrize("unroll", [1, 7], ids=["scan (CPU)", "unrolled (accelerators)"])
def test_forward_matches_mujoco(scene, monkeypatch, unroll):
    monkeypatch.setattr(kinematics, "_link_unroll", lambda: unroll)  # both of the backends' link loops
    chain = kinematics.chain_from_scene(scene)
    m = scene.arm_model
    d = mujoco.MjData(m)
    rng = np.random.default_rng(3)
    fk = jax.jit(lambda q: kinematics.forward(chain, q))
    with jax.enable_x64(True):
        for _ in range(10):
            q = rng.uniform(-2, 2, 7)
            d.qpos[:7] = q
            mujoco.mj_kinematics(m, d)
            pose = fk(jnp.asarray(q))
            np.testing.assert_allclose(pose.tool_pos, d.site_xpos[scene.arm_tool_site], atol=1e-12)
            np.testing.assert_allclose(pose.dart_pos, d.xpos[scene.arm_dart_body], atol=1e-12)
            np.testing.assert_allclose(pose.dart_rot, d.xmat[scene.arm_dart_body].reshape(3, 3), atol=1e-12)


def test_jacobian_matches_mujoco_mj_jac(scene):
    chain = kinematics.chain_from_scene(scene)
    m = scene.arm_model
    d = mujoco.MjData(m)
    rng = np.random.default_rng(4)
    with jax.enable_x64(True):
        for _ in range(5):
            q = rng.uniform(-2, 2, 7)
            d.qpos[:7] = q
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
            mujoco.mj_jacSite(m, d, jp, jr, scene.arm_tool_site)
            pose = kinematics.forward(chain, jnp.asarray(q))
            J_p, J_r = kinematics.point_jacobian(pose, pose.tool_pos)
            np.testing.assert_allclose(J_p, jp[:, :7], atol=1e-12)
            np.testing.assert_allclose(J_r, jr[:, :7], atol=1e-12)


def test_release_state_velocity_is_fk_derivative(scene):
    chain = kinematics.chain_from_scene(scene)
    with jax.enable_x64(True):
        q = jnp.array([0.2, 0.4, -0.3, -1.1, 0.5, 0.9, -0.2])
        v = jnp.array([1.0, -0.5, 0.3, 2.0, -1.0, 0.4, 0.7])
        s = kinematics.dart_release_state(chain, q, v)
        h = 1e-6
        fd = (kinematics.forward(chain, q + h * v).dart_pos - kinematics.forward(chain, q - h * v).dart_pos) / (2 * h)
        np.testing.assert_allclose(s.vel, fd, atol=1e-8)


def test_chain_dart_pose_equals_the_settled_grasp(scene):
    """The welded dart of the kinematic chain (all rigid-release predictions) sits where the contact
    grasp of the full scene holds it: 0.1 mm, 0.1 deg (the settled squeeze moves it by microns)."""
    from mjxdart.physics import scene as scene_mod

    chain = kinematics.chain_from_scene(scene)
    rel_pos, rel_rot, _ = scene_mod.grasp_reference(scene)
    np.testing.assert_allclose(chain.dart_pos, rel_pos, atol=1e-4)
    angle = np.arccos(np.clip(0.5 * (np.trace(chain.dart_rot.T @ rel_rot) - 1.0), -1.0, 1.0))
    assert angle < np.deg2rad(0.1)


def test_gravity_torque_matches_mujoco_bias_at_rest(scene):
    """kinematics.gravity_torque (lumped link masses, gripper and dart in link 7) against C MuJoCo's
    qfrc_bias at zero velocity, fingers at the grasp."""
    chain = kinematics.chain_from_scene(scene)
    m = scene.arm_model
    d = mujoco.MjData(m)
    rng = np.random.default_rng(5)
    grav = jax.jit(lambda q: kinematics.gravity_torque(chain, q))
    with jax.enable_x64(True):
        for _ in range(8):
            q = rng.uniform(-2, 2, 7)
            d.qpos[:7] = q
            d.qpos[7:9] = scene.index.finger_contact_q
            d.qvel[:] = 0.0
            mujoco.mj_forward(m, d)
            np.testing.assert_allclose(grav(jnp.asarray(q)), d.qfrc_bias[:7], atol=1e-9)
    assert np.all(chain.link_mass > 0) and abs(chain.link_mass.sum() - m.body_subtreemass[m.body('iiwa_link_1').id]) < 1e-9
