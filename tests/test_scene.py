"""The scene against independent numbers: URDF kinematics, datasheet limits, C MuJoCo."""

import jax
import mujoco
import numpy as np
import pytest

from mjxdart.physics import scene as scene_mod
from mjxdart.planning.limits import PRESETS, get_limits

# Drake iiwa14 URDF joint table: (xyz, rpy) of each joint origin in its parent link frame.
URDF_JOINTS = [
    ((0, 0, 0.1575), (0, 0, 0)),
    ((0, 0, 0.2025), (np.pi / 2, 0, np.pi)),
    ((0, 0.2045, 0), (np.pi / 2, 0, np.pi)),
    ((0, 0, 0.2155), (np.pi / 2, 0, 0)),
    ((0, 0.1845, 0), (-np.pi / 2, np.pi, 0)),
    ((0, 0, 0.2155), (np.pi / 2, 0, 0)),
    ((0, 0.081, 0), (-np.pi / 2, np.pi, 0)),
]
URDF_LINKS = {  # mass, com, diag inertia
    1: (5.76, (0, -0.03, 0.12), (0.033, 0.0333, 0.0123)),
    2: (6.35, (0.0003, 0.059, 0.042), (0.0305, 0.011, 0.0304)),
    3: (3.5, (0, 0.03, 0.13), (0.025, 0.0238, 0.0076)),
    4: (3.5, (0, 0.067, 0.034), (0.017, 0.006, 0.0164)),
    5: (3.5, (0.0001, 0.021, 0.076), (0.01, 0.0087, 0.00449)),
    6: (1.8, (0, 0.0006, 0.0004), (0.0049, 0.0047, 0.0036)),
    7: (1.2, (0, 0, 0.02), (0.001, 0.001, 0.001)),
}


def _rpy(r, p, y):
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def _urdf_flange(q):
    R, p = np.eye(3), np.zeros(3)
    for (xyz, rpy), qi in zip(URDF_JOINTS, q, strict=True):
        p = p + R @ np.array(xyz, float)
        c, s = np.cos(qi), np.sin(qi)
        R = R @ _rpy(*rpy) @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    return p + R @ np.array([0, 0, 0.045]), R


def _fk(scene, q):
    m = scene.mj_model
    d = mujoco.MjData(m)
    d.qpos[scene.index.arm_qpos] = q
    mujoco.mj_kinematics(m, d)
    i = scene.index.flange_site
    return d.site_xpos[i].copy(), d.site_xmat[i].reshape(3, 3).copy()


def test_flange_at_zero(scene):
    p, _ = _fk(scene, np.zeros(7))
    np.testing.assert_allclose(p, [0, 0, 1.306], atol=1e-9)


def test_flange_matches_urdf_chain(scene):
    rng = np.random.default_rng(0)
    lim = get_limits("iiwa14").position
    for _ in range(20):
        q = rng.uniform(-lim, lim)
        p, R = _fk(scene, q)
        p_ref, R_ref = _urdf_flange(q)
        assert np.linalg.norm(p - p_ref) <= 1e-6
        angle = np.arccos(np.clip((np.trace(R.T @ R_ref) - 1) / 2, -1, 1))
        assert angle <= 1e-6


def test_joint_ranges_equal_iiwa14_preset(scene):
    m, ix = scene.mj_model, scene.index
    jnt = [m.dof_jntid[a] for a in ix.arm_dof]
    np.testing.assert_allclose(m.jnt_range[jnt, 1], PRESETS["iiwa14"].position, atol=1e-9)
    np.testing.assert_allclose(m.jnt_range[jnt, 0], -PRESETS["iiwa14"].position, atol=1e-9)
    np.testing.assert_allclose(ix.arm_torque_limit, PRESETS["iiwa14"].torque)
    # the paper preset sits inside the hardware range
    assert np.all(PRESETS["paper"].position < PRESETS["iiwa14"].position)


def test_link_masses_and_inertias(scene):
    m = scene.mj_model
    total = 0.0
    for i, (mass, com, inertia) in URDF_LINKS.items():
        b = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"iiwa_link_{i}")
        assert m.body_mass[b] == pytest.approx(mass)
        np.testing.assert_allclose(m.body_ipos[b], com, atol=1e-12)
        # body_inertia is in the principal frame: compare the full tensor in the link frame
        R = np.zeros(9)
        mujoco.mju_quat2Mat(R, m.body_iquat[b])
        R = R.reshape(3, 3)
        np.testing.assert_allclose(R @ np.diag(m.body_inertia[b]) @ R.T, np.diag(inertia), atol=1e-9)
        total += m.body_mass[b]
    assert total == pytest.approx(25.61)


def test_armature_and_dart(scene):
    m, ix = scene.mj_model, scene.index
    np.testing.assert_allclose(m.dof_armature[ix.arm_dof], [3.38, 3.38, 3.38, 3.38, 1.32, 1.16, 1.16])
    assert m.body_mass[ix.dart_body] == pytest.approx(0.022)
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    tip_from_com = d.site_xpos[ix.tip_site] - d.xpos[ix.dart_body]
    assert np.linalg.norm(tip_from_com) == pytest.approx(0.054)
    assert m.geom_type[ix.dart_geom] == mujoco.mjtGeom.mjGEOM_CAPSULE


def test_board_default_pose(scene):
    m, ix = scene.mj_model, scene.index
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    np.testing.assert_allclose(d.xpos[ix.board_body], [2.0, -0.3, 1.5])
    R = d.xmat[ix.board_body].reshape(3, 3)
    np.testing.assert_allclose(R[:, 2], [-1, 0, 0], atol=1e-12)  # face normal toward the robot
    np.testing.assert_allclose(R[:, 1], [0, 0, 1], atol=1e-12)  # board up = world up


def test_only_pad_dart_contacts(scene):
    m = scene.mj_model
    assert np.all(m.geom_contype == 0) and np.all(m.geom_conaffinity == 0)
    assert m.npair == 4
    plan = scene_mod.load_planning_model()
    assert np.any(plan.geom_contype == 1)


def test_mjx_step_matches_c_mujoco(scene):
    """50 MJX steps of a held dart with the arm accelerating, field by field against mj_step (x64).

    The commands stay below the torque limits: saturation is a flagged failure of a throw, not
    something to compare (under implicitfast, the scene's integrator before Euler, MJX kept a clamped
    servo's velocity derivative while C MuJoCo dropped it: 4e-4 rad apart after 20 steps on joint 7).
    """
    from mujoco import mjx

    m, ix = scene.mj_model, scene.index
    q0 = np.array([0.1, 0.5, -0.2, -1.2, 0.3, 0.8, 0.1])
    d = mujoco.MjData(m)
    d.qpos[:] = scene_mod.settled_grasp(scene, q0)
    d.ctrl[ix.arm_actuators] = scene_mod.arm_hold_command(scene, q0) + 0.01  # 20 N m, unclamped
    d.ctrl[ix.finger_actuators] = scene_mod.finger_commands()[0]
    with jax.enable_x64(True):
        mx = mjx.put_model(m)
        dx = mjx.put_data(m, d)
        step = jax.jit(mjx.step)
        for _ in range(50):
            dx = step(mx, dx)
            mujoco.mj_step(m, d)
        tolerances = {"qpos": 1e-6, "qvel": 1e-4, "xpos": 1e-6, "qacc": 1e-1, "actuator_force": 1e-3}
        for field, tol in tolerances.items():
            got, want = np.asarray(getattr(dx, field)), getattr(d, field)
            err = np.max(np.abs(got - want)) if want.size else 0.0
            assert err <= tol, f"mjx vs mujoco: field {field} differs by {err:.3g} > {tol}"


def _relative_dart_pose(scene, d):
    ix = scene.index
    Rg = d.xmat[ix.gripper_body].reshape(3, 3)
    return Rg.T @ (d.xpos[ix.dart_body] - d.xpos[ix.gripper_body]), Rg.T @ d.xmat[ix.dart_body].reshape(3, 3)


def _angle(A, B):
    return np.degrees(np.arccos(np.clip((np.trace(A.T @ B) - 1) / 2, -1, 1)))


@pytest.mark.parametrize("q0", [[0, 0.5, 0, -1.2, 0, 0.8, 0], [0.4, -0.3, 0.5, 1.4, -0.7, -1.0, 1.2]])
def test_grasp_holds_with_arm_still(scene, q0):
    """Held dart moves < 0.5 mm and < 0.5 deg relative to the gripper over 1 s (C MuJoCo)."""
    m, ix = scene.mj_model, scene.index
    d = mujoco.MjData(m)
    d.qpos[:] = scene_mod.settled_grasp(scene, np.array(q0))
    hold = scene_mod.arm_hold_command(scene, np.array(q0))
    closed, _ = scene_mod.finger_commands()
    mujoco.mj_forward(m, d)
    p0, R0 = _relative_dart_pose(scene, d)
    for _ in range(1000):
        d.ctrl[ix.arm_actuators] = hold
        d.ctrl[ix.finger_actuators] = closed
        mujoco.mj_step(m, d)
    p1, R1 = _relative_dart_pose(scene, d)
    assert np.linalg.norm(p1 - p0) < 0.5e-3
    assert _angle(R0, R1) < 0.5


def test_mismatched_mujoco_and_mjx_get_a_clear_error(monkeypatch):
    """mujoco-mjx 3.17 under mujoco 4.1 fails with a bare AttributeError (geom_solmix); CI met it."""
    from mujoco import mjx

    def stale_put_model(m, device=None):
        raise AttributeError("'mujoco._structs.MjModel' object has no attribute 'geom_solmix'")

    monkeypatch.setattr(mjx, "put_model", stale_put_model)
    m = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom size='0.1'/></worldbody></mujoco>")
    with pytest.raises(RuntimeError, match=r"mujoco .* and mujoco-mjx .* do not match .*geom_solmix"):
        scene_mod.put_model(m)


def test_solver_options_copy_changes_both_models_and_refuses_bad_fields(scene):
    before = (scene.mj_model.opt.ls_iterations, scene.mj_model.opt.iterations)
    capped = scene_mod.with_solver_options(scene, ls_iterations=5, iterations=4)
    assert (capped.mj_model.opt.ls_iterations, capped.mj_model.opt.iterations) == (5, 4) != before
    assert (int(capped.mjx_model.opt.ls_iterations), int(capped.mjx_model.opt.iterations)) == (5, 4)
    assert (scene.mj_model.opt.ls_iterations, scene.mj_model.opt.iterations) == before  # the scene as it was
    assert capped.arm_model is scene.arm_model and capped.index is scene.index
    loose = scene_mod.with_solver_options(scene, tolerance=1e-3)
    assert float(loose.mjx_model.opt.tolerance) == pytest.approx(1e-3) != scene.mj_model.opt.tolerance
    with pytest.raises(ValueError, match="solver option 'timestep': allowed iterations, ls_iterations, tolerance"):
        scene_mod.with_solver_options(scene, timestep=0.002)
    for bad in (0, 1001, 2.5, True):
        with pytest.raises(ValueError, match=r"ls_iterations: .*allowed an integer 1 \.\. 1000"):
            scene_mod.with_solver_options(scene, ls_iterations=bad)
    for bad in (-1e-3, 2.0, "1e-4"):
        with pytest.raises(ValueError, match=r"tolerance: .*allowed a number 0 \.\. 1"):
            scene_mod.with_solver_options(scene, tolerance=bad)


def test_integrator_copy_rebuilds_the_implicit_inertia_and_refuses_bad_names(scene):
    """with_integrator switches the C and MJX models alike and rebuilds the index: the servo
    feed-forward's implicit inertia is dt (kv + damping) under implicitfast and nothing under Euler
    (the scene disables Euler's implicit damping, eulerdamp="disable")."""
    from mujoco import mjx

    own = scene.mj_model.opt.integrator
    fast = scene_mod.with_integrator(scene, "implicitfast")
    euler = scene_mod.with_integrator(scene, "euler")
    assert fast.mj_model.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert fast.mjx_model.opt.integrator == mjx.IntegratorType.IMPLICITFAST
    assert euler.mj_model.opt.integrator == mujoco.mjtIntegrator.mjINT_EULER
    assert euler.mjx_model.opt.integrator == mjx.IntegratorType.EULER
    assert scene.mj_model.opt.integrator == own  # the scene as it was
    dofs = scene.index.arm_dof
    expected = scene.timestep * (scene.index.arm_kv + scene.mj_model.dof_damping[dofs])
    np.testing.assert_allclose(fast.index.arm_implicit_inertia, expected, rtol=1e-12)
    assert np.all(expected > 0)
    assert scene.mj_model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_EULERDAMP
    np.testing.assert_array_equal(euler.index.arm_implicit_inertia, np.zeros(7))
    np.testing.assert_array_equal(fast.index.arm_qpos, scene.index.arm_qpos)
    with pytest.raises(ValueError, match="integrator: 'verlet', allowed euler, rk4, implicitfast"):
        scene_mod.with_integrator(scene, "verlet")


def test_scene_variants_do_not_evict_the_searchs_scene(tmp_path):
    """The converged check writes scene variants (other steps, contact options) on the fly: reading
    them must leave load_scene's object in place, or every sweep board after a check compiled its
    throw program again and a 24-board CPU sweep ran out of memory maps in LLVM (2026-12-24)."""
    from mjxdart.reference import c_reference

    main = scene_mod.load_scene()
    for i in range(6):
        v = c_reference.scene_variant(tmp_path, 0.001 / (i + 1))
        scene_mod.grasp_reference(v)
    assert scene_mod.load_scene() is main
